"""DDPM training on CUDA (skipped without CUDA): a run cut and resumed on the GPU continues as one
uninterrupted run does -- the timesteps and noise are drawn from the CUDA generator, whose state the
checkpoint keeps. Run on the GPU machine: python -m pytest tests/gpu -q
"""

import pytest
import torch

from bimanwarp.ddpm.train import TrainConfig, train
from tests.test_ddpm import TINY, toy_data

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_resume_on_cuda_continues_the_uninterrupted_run(tmp_path):
    data = toy_data()
    cfg = TrainConfig(steps=20, batch=16, lr=1e-3, n_points=64, test_fraction=0.0, ckpt_every=10, model=TINY)
    full = train(None, tmp_path / "a", cfg, device="cuda", resume=False, data=data)
    part = train(None, tmp_path / "b", TrainConfig(**{**cfg.__dict__, "steps": 10}), device="cuda", resume=False, data=data)
    assert part["step"] == 10
    resumed = train(None, tmp_path / "b", cfg, device="cuda", resume=True, data=data)
    assert resumed["step"] == 20 and len(resumed["losses"]) == 20
    # the same draws: the losses of steps 11-20 agree to rounding (CUDA reductions may differ in the last bits)
    torch.testing.assert_close(torch.tensor(resumed["losses"]), torch.tensor(full["losses"]), rtol=1e-4, atol=1e-6)
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=1e-3, atol=1e-5)
