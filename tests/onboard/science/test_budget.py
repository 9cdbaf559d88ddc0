"""The science time budget: the deepest level that fits, learnt from measured costs."""

from __future__ import annotations

import numpy as np
import pytest

from ilp.errors import InputError
from ilp.onboard.science.budget import TimeModel

LEVELS = ("coarse", "ridges", "segments")


def test_the_deepest_level_that_fits_is_chosen() -> None:
    model = TimeModel(LEVELS, (0.01, 0.1, 0.3), margin=1.0)
    assert model.choose(1.0).levels == LEVELS
    assert model.choose(0.2).levels == ("coarse", "ridges")
    assert model.choose(0.05).levels == ("coarse",)
    assert model.choose(0.009).levels == ()  # not even the coarse level: the frame waits
    assert model.choose(0.0).levels == ()


def test_measured_costs_replace_the_priors_and_the_slowdown_scales_them() -> None:
    model = TimeModel(LEVELS, (0.01, 0.1, 0.3), slowdown=20.0, quantile=1.0, margin=1.0)
    for c in (0.02, 0.03, 0.025):
        model.record("ridges", c)
    assert model.predict_s("ridges") == pytest.approx(20 * 0.03)
    assert model.predict_s("segments") == pytest.approx(20 * 0.3)


def test_with_a_slow_processor_the_chosen_levels_never_overrun() -> None:
    """Costs vary from frame to frame (lognormal, 30 % spread); the cycle leaves 4–12 s."""
    rng = np.random.default_rng(3)
    slowdown = 20.0
    mean = {"coarse": 0.012, "ridges": 0.08, "segments": 0.25}
    model = TimeModel(LEVELS, (0.02, 0.1, 0.3), slowdown=slowdown, quantile=1.0, margin=1.5)
    overruns, depth = 0, []
    for _ in range(500):
        left = rng.uniform(4.0, 12.0)
        choice = model.choose(left)
        spent = 0.0
        for name in choice.levels:
            cost = mean[name] * rng.lognormal(0.0, 0.3)
            model.record(name, cost)
            spent += cost * slowdown
        overruns += spent > left
        depth.append(len(choice.levels))
    assert overruns == 0
    assert 1 < np.mean(depth) < 3  # deeper levels run when the cycle allows


def test_bad_settings_are_named() -> None:
    with pytest.raises(InputError, match="one prior per level"):
        TimeModel(LEVELS, (0.1,))
    with pytest.raises(InputError, match="slowdown"):
        TimeModel(LEVELS, (0.1, 0.1, 0.1), slowdown=0.5)
    model = TimeModel(LEVELS, (0.1, 0.1, 0.1))
    with pytest.raises(InputError, match="unknown level"):
        model.record("deep", 0.1)
    with pytest.raises(InputError, match="finite"):
        model.record("coarse", float("nan"))
