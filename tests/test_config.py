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
