"""The one config module: overrides parsed from the tools' KEY=VALUE text."""

import pytest

from bimanwarp.config import EnergyWeights, LiftProtocol, MalaConfig, parse_overrides


def test_parse_overrides_types_and_classes():
    lift, = parse_overrides("solver=cg,tolerance=1e-6,substeps=4", LiftProtocol)
    assert lift == {"solver": "cg", "tolerance": 1e-6, "substeps": 4}
    assert isinstance(lift["substeps"], int) and isinstance(lift["tolerance"], float)
    mala, w = parse_overrides("step_size=2e-3,pen=1250,clamp_joints=false", MalaConfig, EnergyWeights)
    assert mala == {"step_size": 2e-3, "clamp_joints": False} and w == {"pen": 1250.0}
    assert parse_overrides("base", MalaConfig, EnergyWeights) == ({}, {})
    assert parse_overrides(" ", LiftProtocol) == ({},)


@pytest.mark.parametrize("text, words", [("nope=1", "is not KEY=VALUE"), ("substeps=", "is not KEY=VALUE"),
                                         ("substeps=4.5", "of type int"), ("clamp_joints=maybe", "true or false")])
def test_parse_overrides_errors_name_the_item(text, words):
    with pytest.raises(ValueError, match=words):
        parse_overrides(text, LiftProtocol, MalaConfig)


def test_parse_overrides_refuses_a_field_of_two_classes():
    """A key two of the classes share cannot be told apart: an error, never the first class's field
    silently (bench_validate's threshold= once set the lift test's 2 cm success limit, not CoACD's);
    ``Class.field`` names one."""
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class A:
        threshold: float = 0.02

    @dataclass(frozen=True)
    class B:
        threshold: float = 0.05
        seed: int = 0

    with pytest.raises(ValueError, match="field of A and B; write A.threshold or B.threshold"):
        parse_overrides("threshold=0.1", A, B)
    assert parse_overrides("seed=3", A, B) == ({}, {"seed": 3})
    assert parse_overrides("B.threshold=0.1,A.threshold=0.03", A, B) == ({"threshold": 0.03}, {"threshold": 0.1})
    for bad in ("C.threshold=1", "A.seed=1", "B.seed="):
        with pytest.raises(ValueError, match="is not KEY=VALUE"):
            parse_overrides(bad, A, B)


def test_parse_overrides_optional_and_unsupported_fields():
    mala, = parse_overrides("select_step=2", MalaConfig)
    assert mala == {"select_step": 2} and isinstance(mala["select_step"], int)
    assert parse_overrides("select_step=none", MalaConfig) == ({"select_step": None},)
    with pytest.raises(ValueError, match="cannot be set from KEY=VALUE"):
        parse_overrides("hard_terms=selfpen", MalaConfig)
    with pytest.raises(ValueError, match="or none"):
        parse_overrides("select_step=x", MalaConfig)


def test_screen_auto_resolves_per_device_and_hashes_as_no_screen():
    """``LiftProtocol.screen_substeps`` -1 ("auto", the paper protocol's default): the screen at SCREEN_AUTO_CUDA on
    CUDA for lift tests of SCREEN_AUTO_MIN_GRASPS grasps or more; off on the CPU, for fewer grasps, under the strict
    protocol, under MuJoCo C and where it does not divide into collide_every; an explicit value is kept. "auto" hashes
    as the validator without a screen (datasets made before it resume)."""
    from dataclasses import replace

    from bimanwarp.config import (DEFAULT_VALIDATION, SCREEN_AUTO, SCREEN_AUTO_CUDA, SCREEN_AUTO_MIN_GRASPS, STRICT_VALIDATION,
                                  hashed_config)
    from bimanwarp.errors import BimanwarpError
    from bimanwarp.validate import check_contact_settings

    lift, n = DEFAULT_VALIDATION.lift, SCREEN_AUTO_MIN_GRASPS
    assert lift.screen_substeps == SCREEN_AUTO and (SCREEN_AUTO_CUDA, n) == (5, 1000)
    assert DEFAULT_VALIDATION.on_device(True, n).lift.screen_substeps == SCREEN_AUTO_CUDA
    assert DEFAULT_VALIDATION.on_device(True, 8000).lift == replace(lift, screen_substeps=5)  # nothing else changes
    assert DEFAULT_VALIDATION.on_device(True, n - 1).lift.screen_substeps == 0  # a small batch: launch-bound, unscreened
    assert DEFAULT_VALIDATION.on_device(False, 8000).lift.screen_substeps == 0
    assert STRICT_VALIDATION.on_device(True, 8000) is STRICT_VALIDATION and STRICT_VALIDATION.lift.screen_substeps == 0
    for over in ({"collide_every": 2}, {"engine": "mujoco_c"}, {"substeps": 4}):
        assert replace(lift, **over).on_device(True, 8000).screen_substeps == 0, over
    assert replace(lift, collide_every=1).on_device(True, 8000).screen_substeps == 5
    assert replace(lift, screen_substeps=6).on_device(True, 2).screen_substeps == 6  # an explicit screen: any batch, any device
    assert replace(lift, screen_substeps=6).on_device(False, 2).screen_substeps == 6
    before = replace(lift, screen_substeps=0, screen_capacity=0.15)  # the default until 2026-12-24
    assert hashed_config(lift) == hashed_config(before) == hashed_config(lift.on_device(False, 8000))
    assert hashed_config(lift.on_device(True, 8000)) != hashed_config(before)  # an explicit screen is another validator
    check_contact_settings(lift)
    with pytest.raises(BimanwarpError, match="auto"):
        check_contact_settings(replace(lift, screen_substeps=-2))
