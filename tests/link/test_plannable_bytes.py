"""The bytes a pass's planner shares: the prediction less the margin."""

from __future__ import annotations

import pytest

from ilp.errors import InputError
from ilp.link import plannable_bytes
from ilp.onboard.downlink.planner import PlanConfig, plan_pass


def test_the_margin_is_held_back_rounding_down() -> None:
    assert plannable_bytes(1_000_000, 0.15) == 850_000
    assert plannable_bytes(999, 0.1) == 899  # 899.1 rounded down
    assert plannable_bytes(0, 0.5) == 0
    assert plannable_bytes(12345, 0.0) == 12345


def test_the_planner_shares_what_plannable_bytes_gives() -> None:
    for budget, margin in [(1_486_833, 0.15), (999, 0.1), (7, 0.5)]:
        plan = plan_pass([], budget, 0.0, config=PlanConfig(margin=margin))
        assert plan.budget_bytes == plannable_bytes(budget, margin)


@pytest.mark.parametrize(
    ("predicted", "margin", "named"),
    [(-1, 0.1, "predicted_bytes"), (10, 1.0, "margin"), (10, -0.1, "margin")],
)
def test_bad_input_is_named(predicted: int, margin: float, named: str) -> None:
    with pytest.raises(InputError, match=named):
        plannable_bytes(predicted, margin)
