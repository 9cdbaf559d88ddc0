"""The checks library functions run on their arguments: one of each, shared by every module.

Each check takes the name of what it checks first and the value second, returns the value in
the form the caller computes with (a float, an int, a float64 array, a UTC-aware datetime) and
raises :class:`ilp.errors.InputError` with a message that names the argument and shows the bad
value. A module keeps its own check only for what is particular to it (a latitude within ±90°,
a codestream's layer ladder) and builds it on these.

Numbers are real numbers: Python or numpy integers and floats, not bools (``True`` is no
focal length) and not strings. A pure module: numpy, the standard library and ``ilp.errors``.
"""

from __future__ import annotations

import math
import operator
from datetime import datetime
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ilp.errors import InputError

__all__ = [
    "array",
    "aware_datetime",
    "bounds",
    "count",
    "finite",
    "finite_array",
    "in_range",
    "integer",
    "non_negative",
    "number",
    "points",
    "positive",
    "positive_int",
    "rotation",
]


def _shown(value: object) -> str:
    """``value`` as a message shows it: a numpy scalar as the number it holds (``0.5``)."""
    if isinstance(value, np.number | np.bool_):
        return str(value)
    return repr(value)


# --------------------------------------------------------------------------------------------
# Scalars


def number(name: str, value: Any) -> float:
    """``value`` as a float: a real number (Python or numpy), not a bool, a string or an array.

    >>> number("fx", 800)
    800.0
    >>> number("lat0_deg", [1.0, 2.0])
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: lat0_deg must be a scalar, got an array of shape (2,)
    >>> number("fx", True)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: fx must be a number, got True
    """
    if isinstance(value, bool | np.bool_ | str | bytes):
        raise InputError(f"{name} must be a number, got {_shown(value)}")
    if isinstance(value, np.ndarray | list | tuple) and np.ndim(np.asarray(value, object)) != 0:
        shape = np.asarray(value, object).shape
        raise InputError(f"{name} must be a scalar, got an array of shape {shape}")
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{name} must be a number, got {_shown(value)}") from None


def finite(name: str, value: Any) -> float:
    """``value`` as a float: a finite real number.

    >>> finite("cx", float("nan"))
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: cx must be finite, got nan
    """
    x = number(name, value)
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite, got {_shown(value)}")
    return x


def positive(name: str, value: Any, *, allow_inf: bool = False) -> float:
    """``value`` as a float: a finite real number > 0 (or ``inf`` too, with ``allow_inf``).

    >>> positive("height_m", 0)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: height_m must be finite and > 0, got 0
    >>> positive("max_distance_m", float("inf"), allow_inf=True)
    inf
    """
    x = number(name, value)
    if allow_inf:
        if not x > 0.0:  # NaN fails too
            raise InputError(f"{name} must be > 0, got {_shown(value)}")
    elif not (math.isfinite(x) and x > 0.0):
        raise InputError(f"{name} must be finite and > 0, got {_shown(value)}")
    return x


def non_negative(name: str, value: Any) -> float:
    """``value`` as a float: a finite real number >= 0.

    >>> non_negative("slope_tolerance", -1.0)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: slope_tolerance must be finite and >= 0, got -1.0
    """
    x = number(name, value)
    if not (math.isfinite(x) and x >= 0.0):
        raise InputError(f"{name} must be finite and >= 0, got {_shown(value)}")
    return x


def in_range(
    name: str,
    value: Any,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """``value`` as a float within ``[low, high]``; ``low_open``/``high_open`` leave an end out.

    NaN is never within a range.

    >>> in_range("overlap", 1.0, 0, 1, high_open=True)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: overlap must be in [0, 1), got 1.0
    """
    x = number(name, value)
    above = x > low if low_open else x >= low
    below = x < high if high_open else x <= high
    if not (above and below):
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise InputError(f"{name} must be in {interval}, got {_shown(value)}")
    return x


def integer(name: str, value: Any) -> int:
    """``value`` as an int: a Python or numpy integer, not a bool and not a float (``3.0``).

    >>> integer("levels", np.int64(5))
    5
    >>> integer("levels", 5.0)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: levels must be an integer, got 5.0
    """
    if isinstance(value, bool | np.bool_):
        raise InputError(f"{name} must be an integer, got {_shown(value)}")
    try:
        return int(operator.index(value))
    except TypeError:
        raise InputError(f"{name} must be an integer, got {_shown(value)}") from None


def count(name: str, value: Any) -> int:
    """``value`` as an int: an integer (Python or numpy, not a bool) >= 0.

    >>> count("capacity_bytes", -1)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: capacity_bytes must be an integer >= 0, got -1
    """
    try:
        n = integer(name, value)
    except InputError:
        n = -1
    if n < 0:
        raise InputError(f"{name} must be an integer >= 0, got {_shown(value)}")
    return n


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int: an integer (Python or numpy, not a bool) >= 1.

    >>> positive_int("width", 0)
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: width must be an integer >= 1, got 0
    """
    try:
        n = integer(name, value)
    except InputError:
        n = 0
    if n < 1:
        raise InputError(f"{name} must be an integer >= 1, got {_shown(value)}")
    return n


# --------------------------------------------------------------------------------------------
# Arrays


def _shape_text(shape: tuple[int | None, ...]) -> str:
    if len(shape) == 1:
        return f"({'N' if shape[0] is None else shape[0]},)"
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def array(
    name: str, value: ArrayLike, shape: tuple[int | None, ...] | None = None
) -> NDArray[np.float64]:
    """``value`` as a float64 array, of ``shape`` if given (``None`` there: any length).

    Its values may be NaN or infinite (:func:`finite_array` refuses them).

    >>> array("points", [[0, 1, 2]], (None, 3)).shape
    (1, 3)
    >>> array("points", [0, 1, 2], (None, 3))
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: points must have shape (N, 3), got (3,)
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        what = "a number or an array of numbers" if not shape else "an array of numbers"
        raise InputError(f"{name} must be {what}, got {value!r}") from None
    if shape is not None and not (
        arr.ndim == len(shape)
        and all(want is None or have == want for have, want in zip(arr.shape, shape, strict=True))
    ):
        raise InputError(f"{name} must have shape {_shape_text(shape)}, got {arr.shape}")
    return arr


def finite_array(
    name: str, value: ArrayLike, shape: tuple[int | None, ...] | None = None
) -> NDArray[np.float64]:
    """``value`` as a float64 array of finite numbers, of ``shape`` if given (see :func:`array`).

    The message shows the first value that is not finite.

    >>> finite_array("height_m", [0.0, float("nan")])
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: height_m must be finite, got nan
    """
    arr = array(name, value, shape)
    bad = ~np.isfinite(arr)
    if np.any(bad):
        raise InputError(f"{name} must be finite, got {float(arr[bad].flat[0])!r}")
    return arr


def points(name: str, value: ArrayLike, dim: int) -> NDArray[np.float64]:
    """``value`` as a float64 array of shape (N, ``dim``): N finite points of ``dim`` coordinates.

    >>> points("uv", [(1.0, 2.0)], 2)
    array([[1., 2.]])
    """
    return finite_array(name, value, (None, dim))


def bounds(name: str, value: ArrayLike) -> tuple[float, float, float, float]:
    """``value`` as ``(x_min, y_min, x_max, y_max)``: four finite numbers, each max above its min.

    >>> bounds("bounds", (0, 0, 10, 5))
    (0.0, 0.0, 10.0, 5.0)
    >>> bounds("b", (0, 0, -1, 5))
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: b must have x_max > x_min and y_max > y_min, got [0.0, 0.0, -1.0, 5.0]
    """
    try:
        b = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be 4 numbers, got {value!r}") from None
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise InputError(
            f"{name} must be 4 finite numbers (x_min, y_min, x_max, y_max), got {value!r}"
        )
    if not (b[2] > b[0] and b[3] > b[1]):
        raise InputError(f"{name} must have x_max > x_min and y_max > y_min, got {b.tolist()}")
    return float(b[0]), float(b[1]), float(b[2]), float(b[3])


def rotation(name: str, value: ArrayLike, *, tol: float = 1e-6) -> NDArray[np.float64]:
    """``value`` as a float64 rotation matrix: finite, 3×3, orthonormal to ``tol``, det +1.

    ``tol`` bounds the largest entry of ``|RᵀR - I|``.

    >>> rotation("R_world_from_cam", np.eye(3)).shape
    (3, 3)
    >>> rotation("R", np.diag([1.0, 1.0, -1.0]))
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: R must be a rotation (orthonormal, det +1), got |RᵀR - I| = 0, det = -1
    """
    r = finite_array(name, value, (3, 3))
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if err > tol or det <= 0.0:
        raise InputError(
            f"{name} must be a rotation (orthonormal, det +1), got |RᵀR - I| = {err:.3g}, "
            f"det = {det:.3g}"
        )
    return r


# --------------------------------------------------------------------------------------------
# Times


def aware_datetime(name: str, value: Any) -> datetime:
    """``value`` itself: a timezone-aware :class:`datetime.datetime` (a naive one is refused).

    >>> aware_datetime("t", datetime(2030, 1, 1))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ilp.errors.InputError: t must be timezone-aware (...), got naive 2030-01-01T00:00:00
    """
    if not isinstance(value, datetime):
        raise InputError(f"{name} must be a datetime, got {type(value).__name__} {value!r}")
    if value.tzinfo is None or value.tzinfo.utcoffset(value) is None:
        raise InputError(
            f"{name} must be timezone-aware (e.g. tzinfo=datetime.UTC), "
            f"got naive {value.isoformat()}"
        )
    return value
