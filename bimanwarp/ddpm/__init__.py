"""BimanGrasp-DDPM: object-conditioned diffusion over 62-D bimanual grasp vectors (torch).

pointnet (object encoder) -> base (encoder + grasp normalization, shared) -> denoiser (residual
MLP predicting the noise) -> diffusion (schedule, loss, DDPM/DDIM samplers) -> cvae (the paper's
CVAE baseline on the same encoder) -> train (dataset shards -> checkpoints, either model) ->
sample (grasps for a new object + the Warp energy post-process).
"""
