"""The shared input checks: each accepts what it should, refuses the rest, names the argument."""

from __future__ import annotations

import doctest
import math
import re
from datetime import UTC, datetime, timedelta, timezone

import numpy as np
import pytest

import ilp._validate as v
from ilp.errors import InputError

NAN, INF = math.nan, math.inf


def _refused(check, *args, **kwargs) -> str:
    with pytest.raises(InputError) as info:
        check("arg", *args, **kwargs)
    message = str(info.value)
    assert message.startswith("arg "), message
    return message


def test_doctest_examples_run() -> None:
    result = doctest.testmod(v)
    assert result.attempted > 0 and result.failed == 0


# ------------------------------------------------------------------------------ scalars


@pytest.mark.parametrize(
    ("value", "expected"),
    [(3, 3.0), (2.5, 2.5), (np.float32(0.5), 0.5), (np.int64(7), 7.0), (np.array(1.5), 1.5)],
)
def test_number_takes_python_and_numpy_reals(value, expected) -> None:
    got = v.number("arg", value)
    assert got == expected and type(got) is float


@pytest.mark.parametrize(
    "value", [True, False, np.bool_(True), "1.5", b"1", None, 1 + 2j, {1.0}, object()]
)
def test_number_refuses_bools_and_strings(value) -> None:
    assert "arg must be a number, got" in _refused(v.number, value)


@pytest.mark.parametrize(
    ("value", "shape"),
    [([1.0], (1,)), ((1.0, 2.0), (2,)), (np.zeros((2, 3)), (2, 3)), ([[1], [1, 2]], (2,))],
)
def test_number_refuses_arrays(value, shape) -> None:
    assert _refused(v.number, value) == f"arg must be a scalar, got an array of shape {shape}"


def test_number_keeps_nan_and_inf() -> None:
    assert math.isnan(v.number("arg", NAN)) and v.number("arg", -INF) == -INF


def test_finite() -> None:
    assert v.finite("arg", -2) == -2.0 and v.finite("arg", np.float64(0.0)) == 0.0
    assert _refused(v.finite, NAN) == "arg must be finite, got nan"
    assert _refused(v.finite, np.float64(-INF)) == "arg must be finite, got -inf"
    assert "must be a number" in _refused(v.finite, True)


def test_positive() -> None:
    assert v.positive("arg", 1e-300) == 1e-300 and v.positive("arg", np.int32(2)) == 2.0
    for bad in (0, 0.0, -1.0, NAN, INF, -INF):
        assert "arg must be finite and > 0, got" in _refused(v.positive, bad)
    assert _refused(v.positive, -1.5) == "arg must be finite and > 0, got -1.5"
    assert _refused(v.positive, np.float64(0.25) - 1) == "arg must be finite and > 0, got -0.75"
    assert "must be a number" in _refused(v.positive, True)


def test_positive_with_inf_allowed() -> None:
    assert v.positive("arg", INF, allow_inf=True) == INF
    assert v.positive("arg", 3, allow_inf=True) == 3.0
    for bad in (0.0, -INF, NAN):
        assert "arg must be > 0, got" in _refused(v.positive, bad, allow_inf=True)


def test_non_negative() -> None:
    assert v.non_negative("arg", 0) == 0.0 and v.non_negative("arg", -0.0) == 0.0
    assert _refused(v.non_negative, -1.0) == "arg must be finite and >= 0, got -1.0"
    for bad in (NAN, INF):
        assert "arg must be finite and >= 0" in _refused(v.non_negative, bad)
    assert "must be a number" in _refused(v.non_negative, False)


def test_in_range_ends() -> None:
    assert v.in_range("arg", 0, 0, 1) == 0.0 and v.in_range("arg", 1, 0, 1) == 1.0
    assert v.in_range("arg", 0.5, 0, 1, low_open=True, high_open=True) == 0.5
    assert _refused(v.in_range, 0.0, 0, 1, low_open=True) == "arg must be in (0, 1], got 0.0"
    assert _refused(v.in_range, 1.0, 0, 1, high_open=True) == "arg must be in [0, 1), got 1.0"
    assert _refused(v.in_range, 4.5, 0, 4) == "arg must be in [0, 4], got 4.5"
    for bad in (NAN, INF, -INF):
        assert "arg must be in [0, 1]" in _refused(v.in_range, bad, 0, 1)
    assert "must be a number" in _refused(v.in_range, True, 0, 1)


def test_integer() -> None:
    assert v.integer("arg", -3) == -3 and v.integer("arg", np.uint16(9)) == 9
    assert type(v.integer("arg", np.int64(4))) is int
    for bad in (True, np.bool_(False), 3.0, np.float64(2.0), "3", None):
        assert "arg must be an integer, got" in _refused(v.integer, bad)
    assert _refused(v.integer, np.float64(2.0)) == "arg must be an integer, got 2.0"


def test_count() -> None:
    assert v.count("arg", 0) == 0 and v.count("arg", np.int8(5)) == 5
    assert type(v.count("arg", np.int64(4))) is int
    for bad in (-1, np.int64(-2), 1.0, True, "1", None):
        assert "arg must be an integer >= 0, got" in _refused(v.count, bad)
    assert _refused(v.count, -1) == "arg must be an integer >= 0, got -1"


def test_positive_int() -> None:
    assert v.positive_int("arg", 1) == 1 and v.positive_int("arg", np.uint64(640)) == 640
    for bad in (0, -1, 2.0, True, np.bool_(True), "2"):
        assert "arg must be an integer >= 1, got" in _refused(v.positive_int, bad)
    assert _refused(v.positive_int, 0) == "arg must be an integer >= 1, got 0"


# ------------------------------------------------------------------------------ arrays


def test_array_takes_any_values_and_checks_the_shape() -> None:
    a = v.array("arg", [[1, NAN, INF]], (None, 3))
    assert a.dtype == np.float64 and a.shape == (1, 3)
    assert v.array("arg", 2.0).shape == () and v.array("arg", np.zeros((2, 0)), (2, None)).size == 0
    assert _refused(v.array, [1.0, 2.0], (None, 3)) == "arg must have shape (N, 3), got (2,)"
    assert _refused(v.array, np.zeros((3, 3)), (3,)) == "arg must have shape (3,), got (3, 3)"
    assert "must have shape (N,)" in _refused(v.array, np.zeros((2, 2)), (None,))
    assert "arg must be an array of numbers" in _refused(v.array, [["a", "b"]], (None, 2))
    assert "arg must be a number or an array of numbers" in _refused(v.array, "x")


def test_finite_array() -> None:
    a = v.finite_array("arg", np.arange(6, dtype=np.int32).reshape(2, 3), (2, 3))
    assert a.dtype == np.float64 and a.tolist() == [[0, 1, 2], [3, 4, 5]]
    assert v.finite_array("arg", np.float32(1.5)).shape == ()
    assert _refused(v.finite_array, [0.0, 1.0, NAN, INF]) == "arg must be finite, got nan"
    assert _refused(v.finite_array, [[0.0, -INF]], (1, 2)) == "arg must be finite, got -inf"
    assert "must have shape (3,)" in _refused(v.finite_array, [NAN, 1.0], (3,))


def test_points() -> None:
    p = v.points("arg", [(0, 1), (2, 3)], 2)
    assert p.shape == (2, 2) and p.dtype == np.float64
    assert v.points("arg", np.zeros((0, 3)), 3).shape == (0, 3)
    assert _refused(v.points, [0.0, 1.0, 2.0], 3) == "arg must have shape (N, 3), got (3,)"
    assert _refused(v.points, np.zeros((4, 2)), 3) == "arg must have shape (N, 3), got (4, 2)"
    assert _refused(v.points, [[0.0, NAN]], 2) == "arg must be finite, got nan"


def test_bounds() -> None:
    assert v.bounds("arg", np.array([-1, -2, 3, 4])) == (-1.0, -2.0, 3.0, 4.0)
    assert v.bounds("arg", [[0, 0], [1, 1]]) == (0.0, 0.0, 1.0, 1.0)
    assert "arg must be 4 numbers" in _refused(v.bounds, ("a", 0, 1, 1))
    for bad in ((0, 0, 1), (0, 0, 1, 1, 2), (0, NAN, 1, 1), (0, 0, INF, 1)):
        assert "arg must be 4 finite numbers (x_min, y_min, x_max, y_max)" in _refused(
            v.bounds, bad
        )
    for bad in ((1, 0, 1, 1), (0, 2, 1, 1), (2, 0, 1, 1)):
        assert "arg must have x_max > x_min and y_max > y_min" in _refused(v.bounds, bad)


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_rotation_takes_rotations_to_the_tolerance() -> None:
    r = v.rotation("arg", _rot_z(0.3).tolist())
    assert r.dtype == np.float64 and np.allclose(r, _rot_z(0.3))
    near = _rot_z(1.0) * (1 + 4e-7)  # |RᵀR - I| = 8e-7
    assert v.rotation("arg", near) is not None
    assert "arg must be a rotation" in _refused(v.rotation, _rot_z(1.0) * (1 + 1e-6))
    assert v.rotation("arg", _rot_z(1.0) * (1 + 1e-4), tol=1e-3) is not None


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.diag([1.0, 1.0, -1.0]), "must be a rotation (orthonormal, det +1)"),
        (np.eye(3) * 2, "|RᵀR - I| = 3"),
        (np.zeros((3, 3)), "must be a rotation"),
        (np.eye(2), "must have shape (3, 3), got (2, 2)"),
        (np.eye(3).ravel(), "must have shape (3, 3), got (9,)"),
        (np.full((3, 3), NAN), "must be finite, got nan"),
    ],
)
def test_rotation_refuses_other_matrices(value, message) -> None:
    assert message in _refused(v.rotation, value)


# ------------------------------------------------------------------------------ times


def test_aware_datetime() -> None:
    t = datetime(2030, 1, 2, 3, tzinfo=timezone(timedelta(hours=-5)))
    assert v.aware_datetime("arg", t) is t  # kept in its own zone
    assert v.aware_datetime("arg", datetime(2030, 1, 1, tzinfo=UTC)).tzinfo is UTC
    naive = _refused(v.aware_datetime, datetime(2030, 1, 1))
    assert re.fullmatch(r"arg must be timezone-aware .* got naive 2030-01-01T00:00:00", naive)
    text = _refused(v.aware_datetime, "2030-01-01")
    assert text == "arg must be a datetime, got str '2030-01-01'"
    assert "must be a datetime, got float" in _refused(v.aware_datetime, 0.0)
