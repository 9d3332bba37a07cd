"""Arms: what ``--arm`` reads, what is refused, how model references resolve per card."""

from __future__ import annotations

import pytest

from plant.errors import ExperimentError
from plant.workflows.experiment import DEFAULT_ARMS, Arm
from plant.workflows.experiment._arms import check_arms


def test_the_default_arms_are_the_papers_two() -> None:
    assert [a.spec() for a in DEFAULT_ARMS] == [
        "vs: servo(CARD@deployed) > spiral",
        "no vs: spiral",
    ]
    vs, plain = DEFAULT_ARMS
    assert vs.positioning == ("servo",) and vs.search == "spiral" and not vs.spiral_only
    assert plain.spiral_only and plain.positioning == () and plain.models == {}


def test_parse_reads_what_spec_writes() -> None:
    arm = Arm.parse("  vs plain :servo( CARD@plain )>  spiral ")
    assert arm == Arm("vs plain", ("servo", "spiral"), {"servo": "CARD@plain"})
    assert Arm.parse(arm.spec()) == arm
    for a in DEFAULT_ARMS:
        assert Arm.parse(a.spec()) == a


def test_model_references_resolve_per_card() -> None:
    arm = Arm("v", ("servo", "spiral"), {"servo": "CARD@deployed"})
    assert arm.model_ref("servo", "C1") == "C1@deployed"
    assert Arm("v", ("servo", "spiral"), {"servo": "CARD/3"}).model_ref("servo", "PH") == "PH/3"
    # a reference naming a component stays as it is (the loader checks it fits the card)
    assert Arm("v", ("servo", "spiral"), {"servo": "LED/2"}).model_ref("servo", "C1") == "LED/2"
    assert Arm("v", ("servo", "spiral"), {"servo": "CARDX@a"}).model_ref("servo", "C1") == "CARDX@a"


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("vs servo > spiral", "write NAME: STAGE"),
        (": spiral", "must be non-empty"),
        ("vs: ", "cannot read the stage"),
        ("vs: servo(CARD@deployed)", "must end with a search"),
        ("vs: pose(CARD@pose) > spiral", "unknown positioning stage 'pose'"),
        ("vs: spiral > spiral", "unknown positioning stage 'spiral'"),
        ("vs: servo > spiral", "needs a model, e.g. servo(CARD@deployed)"),
        ("vs: servo(A) > servo(B) > spiral", "appears twice"),
        ("vs: servo(CARD@deployed) > spiral(CARD@x)", "takes no model"),
        ("vs: servo(CARD@a b) > spiral", "cannot read the stage"),
    ],
)
def test_bad_arms_are_refused_with_one_line(spec: str, message: str) -> None:
    with pytest.raises(ExperimentError, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
        Arm.parse(spec)
    assert "\n" not in str(e.value)


def test_arm_sets_need_unique_names() -> None:
    with pytest.raises(ExperimentError, match="unique"):
        check_arms([DEFAULT_ARMS[1], Arm("no vs", ("spiral",))])
    with pytest.raises(ExperimentError, match="no arm"):
        check_arms([])
    with pytest.raises(ExperimentError, match="not in the chain"):
        Arm("x", ("spiral",), {"servo": "CARD@deployed"})
