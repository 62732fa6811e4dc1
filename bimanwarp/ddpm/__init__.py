"""BimanGrasp-DDPM: object-conditioned diffusion over 62-D bimanual grasp vectors (torch).

pointnet (object encoder) -> denoiser (residual MLP predicting the noise) -> diffusion
(schedule, loss, DDPM/DDIM samplers) -> train (dataset shards -> checkpoints) -> sample
(grasps for a new object + the Warp energy post-process).
"""
