import os

import numpy as np
import pytest
import warp as wp

os.environ.setdefault("MPLBACKEND", "Agg")
from bimanwarp.device import quiet_warp  # noqa: E402

quiet_warp()
wp.init()


@pytest.fixture(scope="session")
def hand_pair():
    from bimanwarp.hand import HandPair

    return HandPair(device="cpu")


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
