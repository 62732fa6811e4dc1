"""DDPM training on CUDA (skipped without CUDA): a run cut and resumed on the GPU continues as one
uninterrupted run does -- the timesteps and noise are drawn from the CUDA generator, whose state the
checkpoint keeps. Run on the GPU machine: python -m pytest tests/gpu -q
"""

import pytest
import torch

from tests.test_ddpm import cut_and_resume

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


def test_resume_on_cuda_continues_the_uninterrupted_run(tmp_path):
    full, resumed, _, _ = cut_and_resume(tmp_path, "cuda", steps=20, cut=10)
    # the same draws: the losses of steps 11-20 agree to rounding (CUDA reductions may differ in the last bits)
    torch.testing.assert_close(torch.tensor(resumed["losses"]), torch.tensor(full["losses"]), rtol=1e-4, atol=1e-6)
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, rtol=1e-3, atol=1e-5)
