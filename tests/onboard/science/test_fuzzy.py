"""Takagi–Sugeno inference: published examples, the rule text, training from data."""

from __future__ import annotations

import numpy as np
import pytest

from ilp.errors import InputError
from ilp.onboard.science.fuzzy import Membership, Rule, TSSystem, load_system, parse_rule


def test_published_two_rule_example_with_product() -> None:
    """Trillas and Eciolaza, *Fuzzy Logic: An Introductory Course for Engineering Students*
    (Springer 2015), Example 8.2.2.

    μP11(x1) = x1, μP12(x2) = 1 − x2, y1 = 6; μP21(x1) = 1 − x1, μP22(x2) = x2, y2 = 4;
    at x1 = 0.3, x2 = 0.7 the weighted mean with the product is 2.5 / 0.58 = 4.31.
    """
    rising, falling = Membership("trapezoid", (0, 1, 1, 1)), Membership("trapezoid", (0, 0, 0, 1))
    ramp = {"rises": ["trapezoid", 0, 1, 1, 1], "falls": ["trapezoid", 0, 0, 0, 1]}
    system = load_system(
        {
            "tnorm": "product",
            "inputs": {"x1": ramp, "x2": ramp},
            "rules": [
                "IF x1 IS rises AND x2 IS falls THEN 6",
                "IF x1 IS falls AND x2 IS rises THEN 4",
            ],
        }
    )
    assert rising(0.3) == pytest.approx(0.3) and falling(0.3) == pytest.approx(0.7)
    y = system({"x1": 0.3, "x2": 0.7})
    assert y[0] == pytest.approx(2.5 / 0.58)
    assert round(float(y[0]), 2) == 4.31


def test_published_interpolation_of_two_lines() -> None:
    """Nguyen, Prasad, Walker and Walker, *A First Course in Fuzzy and Neural Control* (2003),
    §4.2, Example 4.1.

    Two rules blend y = 3 + 3x (x ≤ −1) and y = −1 + 4x (x ≥ 1) with A1 = (1 − x)/2 and
    A2 = (1 + x)/2 on [−1, 1]: the system is exactly each line outside [−1, 1] and
    A1 (3 + 3x) + A2 (−1 + 4x) inside.
    """
    system = load_system(
        """
inputs:
  x:
    A1: [trapezoid, -1e9, -1e9, -1, 1]
    A2: [trapezoid, -1, 1, 1e9, 1e9]
rules:
  - IF x IS A1 THEN 3 + 3 * x
  - IF x IS A2 THEN -1 + 4*x
"""
    )
    x = np.linspace(-3, 3, 61)
    inside = (1 - x) / 2 * (3 + 3 * x) + (1 + x) / 2 * (-1 + 4 * x)
    expected = np.where(x <= -1, 3 + 3 * x, np.where(x >= 1, -1 + 4 * x, inside))
    np.testing.assert_allclose(system({"x": x}), expected, atol=1e-12)


def test_rule_text_round_trip_and_errors() -> None:
    rule = parse_rule(
        "if relief is HIGH and ridge_share is high then 0.1 + 0.8*ridge_share - 2e-3 * relief"
    )
    assert rule.premises == (("relief", "HIGH"), ("ridge_share", "high"))
    assert rule.constant == pytest.approx(0.1)
    assert dict(rule.coefficients) == pytest.approx({"ridge_share": 0.8, "relief": -2e-3})
    assert parse_rule(rule.text()) == rule
    with pytest.raises(InputError, match="rule 3"):
        parse_rule("relief is high then 1", "rule 3")
    with pytest.raises(InputError, match="premise"):
        parse_rule("IF relief high THEN 1")
    with pytest.raises(InputError, match="consequent term"):
        parse_rule("IF relief IS high THEN 1 + 2 * 3 * relief")


def test_bad_systems_are_named() -> None:
    base = {"inputs": {"a": {"lo": ["triangle", 0, 0, 1]}}, "rules": ["IF a IS lo THEN 1"]}
    assert load_system(base)({"a": 0.5})[0] == 1.0
    with pytest.raises(InputError, match="no term 'hi'"):
        load_system({**base, "rules": ["IF a IS hi THEN 1"]})
    with pytest.raises(InputError, match="unknown input 'b'"):
        load_system({**base, "rules": ["IF b IS lo THEN 1"]})
    with pytest.raises(InputError, match=r"a\.lo"):
        load_system({**base, "inputs": {"a": {"lo": ["triangle", 1, 0, 2]}}})
    with pytest.raises(InputError, match="unknown membership shape"):
        Membership("bell", (1.0, 2.0))
    with pytest.raises(InputError, match="missing inputs"):
        load_system(base)({"b": 1.0})


def _truth(x: np.ndarray) -> np.ndarray:
    return np.sin(2.0 * x[:, 0]) + 0.5 * x[:, 1]


def _grid_system() -> TSSystem:
    terms = {
        "lo": Membership("gaussian", (0.0, 0.6)),
        "mid": Membership("gaussian", (1.2, 0.6)),
        "hi": Membership("gaussian", (2.4, 0.6)),
    }
    flat = {"lo": Membership("trapezoid", (-9, -9, 0.0, 2.0)),
            "hi": Membership("trapezoid", (0.0, 2.0, 9, 9))}  # fmt: skip
    rules = [Rule((("a", t), ("b", u)), 0.0) for t in terms for u in flat]
    return TSSystem({"a": dict(terms), "b": dict(flat)}, rules, tnorm="product")


def test_least_squares_recovers_a_ts_system_from_its_own_outputs() -> None:
    rng = np.random.default_rng(0)
    teacher = _grid_system()
    teacher.rules = [
        Rule(r.premises, float(c0), (("a", float(c1)), ("b", float(c2))))
        for r, (c0, c1, c2) in zip(teacher.rules, rng.normal(size=(6, 3)), strict=True)
    ]
    x = rng.uniform([0, 0], [2.4, 2.0], size=(400, 2))
    student = _grid_system()
    rms = student.fit_consequents(x, teacher(x))
    assert rms < 1e-6
    x_new = rng.uniform([0, 0], [2.4, 2.0], size=(100, 2))
    np.testing.assert_allclose(student(x_new), teacher(x_new), atol=1e-5)


def test_membership_tuning_lowers_the_error() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform([0, 0], [2.4, 2.0], size=(300, 2))
    system = _grid_system()
    before = system.fit(x, _truth(x), order=0, tune_memberships=False)
    after = system.fit(x, _truth(x), order=0, tune_memberships=True, max_evaluations=60)
    assert after < 0.8 * before
    # What was learnt is still a readable system.
    again = load_system(system.to_dict())
    np.testing.assert_allclose(again(x), system(x), atol=1e-9)


def test_no_rule_fires_gives_the_default() -> None:
    system = load_system(
        {
            "default": 0.25,
            "inputs": {"a": {"lo": ["triangle", 0, 1, 2]}},
            "rules": ["IF a IS lo THEN 1"],
        }
    )
    assert system({"a": [1.0, 5.0]}).tolist() == [1.0, 0.25]


def test_weighting_the_order_within_groups() -> None:
    """Two groups whose outputs restart: the pooled fit flattens the slope, weighting the
    residuals about each group's mean recovers the slope inside them."""
    sys = load_system(
        "inputs:\n  x: {all: [trapezoid, -10, -10, 10, 10]}\nrules:\n  - IF x IS all THEN 0.0\n"
    )
    x = np.concatenate([np.linspace(0, 1, 20), np.linspace(1, 2, 20)])
    y = np.concatenate([np.linspace(0, 1, 20), np.linspace(0, 1, 20)])
    groups = np.repeat([0, 1], 20)
    sys.fit_consequents({"x": x}, y)
    pooled = sys.rules[0].coefficients[0][1]
    sys.fit_consequents({"x": x}, y, groups=groups, within=100.0)
    inside = sys.rules[0].coefficients[0][1]
    assert pooled < 0.7 and inside == pytest.approx(1.0, abs=0.05)
    with pytest.raises(InputError, match="group labels"):
        sys.fit_consequents({"x": x}, y, groups=groups[:5], within=1.0)
