"""Takagi–Sugeno fuzzy inference: readable rules, vectorised inference, training from data.

A Takagi–Sugeno (TS) system maps a feature vector x to a crisp output through rules whose
premises are fuzzy and whose consequents are functions of the inputs::

    IF relief IS high AND ridge_share IS high THEN 0.1 + 0.8 * ridge_share

Each rule fires with weight w_r, the t-norm (minimum or product) of its premises' memberships,
and the output is the weighted mean of the consequents, y = Σ w_r f_r(x) / Σ w_r (Takagi and
Sugeno 1985). Consequents are affine (first order) or constants (zero order).

Rules are written as text, one per line (or a YAML list of such lines), over inputs whose
terms are membership functions given by name and parameters::

    inputs:
      relief:
        low:  [trapezoid, 0, 0, 20, 60]
        high: [trapezoid, 20, 60, 1000, 1000]
    rules:
      - IF relief IS low THEN 0.1
      - IF relief IS high THEN 0.2 + 0.01 * relief

Training (:meth:`TSSystem.fit`) is the hybrid scheme of ANFIS: with the premises fixed the
output is linear in the consequents' coefficients, solved by least squares over all rules at
once; the membership parameters are then tuned by nonlinear least squares
(:func:`scipy.optimize.least_squares`), the consequents being solved again at each step.

Hand-written because no well-kept Python library offers TS inference with a readable rule
form and this hybrid training (scikit-fuzzy's control system is Mamdani-style).
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from ilp.errors import InputError

__all__ = [
    "MEMBERSHIP_SHAPES",
    "Membership",
    "Rule",
    "TSSystem",
    "load_system",
    "parse_rule",
]

#: Membership shapes and their parameters.
MEMBERSHIP_SHAPES = {
    "triangle": ("a", "b", "c"),  # 0 at a, 1 at b, 0 at c
    "trapezoid": ("a", "b", "c", "d"),  # 0 at a, 1 from b to c, 0 at d
    "gaussian": ("mean", "sigma"),
}


@dataclass(frozen=True)
class Membership:
    """A membership function: a shape of :data:`MEMBERSHIP_SHAPES` and its parameters.

    A triangle or trapezoid whose first two (last two) parameters are equal is a shoulder:
    it stays at 1 below (above) them.
    """

    shape: str
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        names = MEMBERSHIP_SHAPES.get(self.shape)
        if names is None:
            raise InputError(
                f"unknown membership shape {self.shape!r}; use one of {sorted(MEMBERSHIP_SHAPES)}"
            )
        if len(self.params) != len(names):
            raise InputError(
                f"a {self.shape} takes {len(names)} parameters ({', '.join(names)}), "
                f"got {list(self.params)}"
            )
        p = self.params
        if not all(np.isfinite(p)):
            raise InputError(f"{self.shape} parameters must be finite, got {list(p)}")
        if self.shape == "gaussian" and not p[1] > 0:
            raise InputError(f"gaussian sigma must be positive, got {p[1]}")
        if self.shape != "gaussian" and any(b < a for a, b in itertools.pairwise(p)):
            raise InputError(f"{self.shape} parameters must not decrease, got {list(p)}")

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        """Membership degrees in [0, 1] of the values ``x`` (any shape)."""
        v = np.asarray(x, dtype=np.float64)
        p = self.params
        if self.shape == "gaussian":
            out: NDArray[np.float64] = np.exp(-0.5 * ((v - p[0]) / p[1]) ** 2)
            return out
        a, b, c, d = (p[0], p[1], p[1], p[2]) if self.shape == "triangle" else p
        rise = (v - a) / (b - a) if b > a else (v >= b).astype(float)
        fall = (d - v) / (d - c) if d > c else (v <= c).astype(float)
        out = np.clip(np.minimum(rise, fall), 0.0, 1.0)
        return np.asarray(out, dtype=np.float64)


@dataclass(frozen=True)
class Rule:
    """IF the premises hold THEN ``constant + Σ coefficients[name] * x[name]``.

    ``premises`` are (input, term) pairs joined by AND.
    """

    premises: tuple[tuple[str, str], ...]
    constant: float
    coefficients: tuple[tuple[str, float], ...] = ()

    def text(self) -> str:
        """The rule in the text form :func:`parse_rule` reads."""
        ifs = " AND ".join(f"{v} IS {t}" for v, t in self.premises)
        then = repr(float(self.constant))
        for v, c in self.coefficients:
            then += f" {'-' if c < 0 else '+'} {abs(float(c))!r} * {v}"
        return f"IF {ifs} THEN {then}"


_RULE = re.compile(r"^\s*IF\s+(?P<ifs>.+?)\s+THEN\s+(?P<then>.+?)\s*$", re.IGNORECASE)
_PREMISE = re.compile(r"^\s*([A-Za-z_]\w*)\s+IS\s+([A-Za-z_]\w*)\s*$", re.IGNORECASE)
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_TERM = re.compile(rf"^(?P<c>{_NUMBER})(?:\s*\*\s*(?P<v>[A-Za-z_]\w*))?$|^(?P<v2>[A-Za-z_]\w*)$")


def parse_rule(text: str, where: str = "rule") -> Rule:
    """Read ``IF a IS t AND b IS u THEN c0 + c1 * a - c2 * b`` (case-insensitive keywords).

    Raises
    ------
    InputError
        Naming ``where`` and what could not be read.
    """
    m = _RULE.match(text)
    if m is None:
        raise InputError(
            f"{where}: expected 'IF <input> IS <term> [AND ...] THEN <f>', got {text!r}"
        )
    premises = []
    for part in re.split(r"\s+AND\s+", m["ifs"], flags=re.IGNORECASE):
        p = _PREMISE.match(part)
        if p is None:
            raise InputError(f"{where}: cannot read the premise {part.strip()!r} in {text!r}")
        premises.append((p[1], p[2]))
    expr = m["then"].replace(" ", "")
    # Split before each sign that is not an exponent's (1e-3).
    pieces = [q for q in re.split(r"(?<!\d[eE])(?=[+-])", expr) if q] if expr else []
    constant, coefs = 0.0, dict[str, float]()
    for piece in pieces:
        sign = -1.0 if piece.startswith("-") else 1.0
        body = piece.lstrip("+-")
        t = _TERM.match(body)
        if t is None:
            raise InputError(f"{where}: cannot read the consequent term {piece!r} in {text!r}")
        if t["v2"] is not None:
            coefs[t["v2"]] = coefs.get(t["v2"], 0.0) + sign
        elif t["v"] is not None:
            coefs[t["v"]] = coefs.get(t["v"], 0.0) + sign * float(t["c"])
        else:
            constant += sign * float(t["c"])
    if not pieces:
        raise InputError(f"{where}: the rule has no consequent: {text!r}")
    return Rule(tuple(premises), constant, tuple(coefs.items()))


@dataclass
class TSSystem:
    """A Takagi–Sugeno system.

    Parameters
    ----------
    inputs : mapping of str to mapping of str to Membership
        Each input's terms.
    rules : sequence of Rule
    tnorm : {"min", "product"}
        How a rule's premises combine.
    default : float
        The output where no rule fires.
    """

    inputs: dict[str, dict[str, Membership]]
    rules: list[Rule]
    tnorm: Literal["min", "product"] = "min"
    default: float = 0.0
    names: list[str] = field(init=False)

    def __post_init__(self) -> None:
        if self.tnorm not in ("min", "product"):
            raise InputError(f"tnorm must be 'min' or 'product', got {self.tnorm!r}")
        if not self.rules:
            raise InputError("a Takagi–Sugeno system needs at least one rule")
        self.names = list(self.inputs)
        for k, r in enumerate(self.rules, start=1):
            for v, t in r.premises:
                if v not in self.inputs:
                    raise InputError(f"rule {k}: unknown input {v!r} (inputs: {self.names})")
                if t not in self.inputs[v]:
                    raise InputError(
                        f"rule {k}: input {v!r} has no term {t!r} (terms: {list(self.inputs[v])})"
                    )
            for v, _ in r.coefficients:
                if v not in self.inputs:
                    raise InputError(f"rule {k}: the consequent uses unknown input {v!r}")

    # ------------------------------------------------------------------ inference

    def _matrix(self, x: Mapping[str, ArrayLike] | ArrayLike) -> NDArray[np.float64]:
        """The inputs as an (N, n_inputs) array, from a mapping by name or an array."""
        if isinstance(x, Mapping):
            missing = [n for n in self.names if n not in x]
            if missing:
                raise InputError(f"missing inputs {missing} (the system takes {self.names})")
            cols = [np.atleast_1d(np.asarray(x[n], dtype=np.float64)) for n in self.names]
            arr = np.column_stack(cols)
        else:
            arr = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if arr.ndim != 2 or arr.shape[1] != len(self.names):
            raise InputError(
                f"inputs must have {len(self.names)} columns ({self.names}), got shape {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise InputError("inputs must be finite")
        return arr

    def firing(self, x: Mapping[str, ArrayLike] | ArrayLike) -> NDArray[np.float64]:
        """Each rule's firing strength, shape (N, n_rules)."""
        arr = self._matrix(x)
        col = {n: i for i, n in enumerate(self.names)}
        w = np.empty((arr.shape[0], len(self.rules)))
        for r, rule in enumerate(self.rules):
            degs = [self.inputs[v][t](arr[:, col[v]]) for v, t in rule.premises]
            w[:, r] = np.minimum.reduce(degs) if self.tnorm == "min" else np.prod(degs, axis=0)
        return w

    def _design(self, arr: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        """Normalised weights times [1, x]: the output is this matrix times the coefficients."""
        total = w.sum(axis=1, keepdims=True)
        wn = np.divide(w, total, out=np.zeros_like(w), where=total > 0)
        ext = np.column_stack([np.ones(len(arr)), arr])  # (N, 1 + n)
        out: NDArray[np.float64] = (wn[:, :, None] * ext[:, None, :]).reshape(len(arr), -1)
        return out

    def _coefficients(self) -> NDArray[np.float64]:
        col = {n: i for i, n in enumerate(self.names)}
        c = np.zeros((len(self.rules), 1 + len(self.names)))
        for r, rule in enumerate(self.rules):
            c[r, 0] = rule.constant
            for v, a in rule.coefficients:
                c[r, 1 + col[v]] += a
        return c

    def __call__(self, x: Mapping[str, ArrayLike] | ArrayLike) -> NDArray[np.float64]:
        """The output for each input row, shape (N,); ``default`` where no rule fires."""
        arr = self._matrix(x)
        w = self.firing(arr)
        y = self._design(arr, w) @ self._coefficients().ravel()
        out: NDArray[np.float64] = np.where(w.sum(axis=1) > 0, y, self.default)
        return out

    # ------------------------------------------------------------------ training

    def _with_coefficients(self, c: NDArray[np.float64]) -> list[Rule]:
        return [
            replace(
                rule,
                constant=float(c[r, 0]),
                coefficients=tuple(
                    (n, float(c[r, 1 + i])) for i, n in enumerate(self.names) if c[r, 1 + i] != 0
                ),
            )
            for r, rule in enumerate(self.rules)
        ]

    def fit_consequents(
        self,
        x: Mapping[str, ArrayLike] | ArrayLike,
        y: ArrayLike,
        *,
        order: Literal[0, 1] = 1,
        ridge: float = 1e-9,
        groups: ArrayLike | None = None,
        within: float = 0.0,
    ) -> float:
        """Least-squares consequents for data (premises fixed); returns the RMS residual.

        ``order`` 0 fits a constant per rule, 1 an affine function of every input. A small
        ``ridge`` keeps rules that the data barely fire well defined. With ``groups`` (a label
        per row, e.g. the flight) and ``within`` > 0, the residuals about each group's mean
        are weighted ``within`` times more besides: the fit then also follows the ordering
        inside each group, not only the differences between groups.
        """
        arr = self._matrix(x)
        target = np.asarray(y, dtype=np.float64).ravel()
        if target.size != arr.shape[0]:
            raise InputError(f"{target.size} outputs for {arr.shape[0]} input rows")
        a = self._design(arr, self.firing(arr))
        width = 1 + len(self.names)
        keep = np.arange(a.shape[1]) if order == 1 else np.arange(0, a.shape[1], width)
        sub, rhs = _within_rows(a[:, keep], target, groups, within)
        lhs = sub.T @ sub + ridge * np.eye(sub.shape[1])
        coef = np.linalg.solve(lhs, sub.T @ rhs)
        full = np.zeros(a.shape[1])
        full[keep] = coef
        self.rules = self._with_coefficients(full.reshape(len(self.rules), width))
        return float(np.sqrt(np.mean((a @ full - target) ** 2)))

    def fit(
        self,
        x: Mapping[str, ArrayLike] | ArrayLike,
        y: ArrayLike,
        *,
        order: Literal[0, 1] = 1,
        tune_memberships: bool = True,
        max_evaluations: int = 200,
        groups: ArrayLike | None = None,
        within: float = 0.0,
    ) -> float:
        """Train on input/output pairs: consequents by least squares, then memberships.

        Returns the RMS residual after training. The membership parameters are tuned by
        nonlinear least squares with the consequents solved again at every evaluation;
        a tuning that would make a membership invalid (parameters out of order) is refused
        for that step. ``groups`` and ``within`` weigh the ordering inside groups too
        (:meth:`fit_consequents`).
        """
        arr = self._matrix(x)
        target = np.asarray(y, dtype=np.float64).ravel()
        opts: dict[str, Any] = {"order": order, "groups": groups, "within": within}
        rms = self.fit_consequents(arr, target, **opts)
        if not tune_memberships:
            return rms
        # Tuned in a form that keeps every membership valid: a triangle or trapezoid by its
        # first point and the non-negative gaps between its points, a gaussian by its mean
        # and its sigma (positive); bounds keep them so.
        slots = [(v, t) for v in self.names for t in self.inputs[v]]
        starts, lows = [], []
        for v, t in slots:
            m = self.inputs[v][t]
            q = np.asarray(m.params, dtype=np.float64)
            if m.shape == "gaussian":
                starts.append(q)
                lows.append([-np.inf, 1e-6 * max(abs(q[1]), 1.0)])
            else:
                starts.append(np.concatenate([q[:1], np.diff(q)]))
                lows.append([-np.inf] + [0.0] * (q.size - 1))
        start = np.concatenate(starts)
        low = np.concatenate([np.asarray(b, dtype=np.float64) for b in lows])
        sizes = [s.size for s in starts]
        scale = max(float(np.ptp(arr)), 1.0)

        def unpack(p: NDArray[np.float64]) -> dict[str, dict[str, Membership]] | None:
            out: dict[str, dict[str, Membership]] = {v: {} for v in self.names}
            k = 0
            for (v, t), n in zip(slots, sizes, strict=True):
                shape = self.inputs[v][t].shape
                chunk = p[k : k + n]
                k += n
                values = chunk if shape == "gaussian" else np.cumsum(chunk)
                try:
                    out[v][t] = Membership(shape, tuple(float(q) for q in values))
                except InputError:
                    return None
            return out

        def residual(p: NDArray[np.float64]) -> NDArray[np.float64]:
            inputs = unpack(p)
            if inputs is None:
                return np.full(target.size, scale)
            trial = TSSystem(inputs, list(self.rules), self.tnorm, self.default)
            trial.fit_consequents(arr, target, **opts)
            r = trial(arr) - target
            return _within_rows(r[:, None], r, groups, within)[1]

        res = least_squares(
            residual, np.maximum(start, low), bounds=(low, np.inf), max_nfev=max_evaluations
        )
        best = unpack(res.x)
        if best is not None:
            tuned = TSSystem(best, list(self.rules), self.tnorm, self.default)
            tuned_rms = tuned.fit_consequents(arr, target, **opts)
            if tuned_rms <= rms:
                self.inputs, self.rules, rms = tuned.inputs, tuned.rules, tuned_rms
        return rms

    # ------------------------------------------------------------------ text form

    def to_dict(self) -> dict[str, Any]:
        """The system as the mapping :func:`load_system` reads (YAML-ready)."""
        return {
            "tnorm": self.tnorm,
            "default": self.default,
            "inputs": {
                v: {t: [m.shape, *m.params] for t, m in terms.items()}
                for v, terms in self.inputs.items()
            },
            "rules": [r.text() for r in self.rules],
        }


def _within_rows(
    a: NDArray[np.float64], y: NDArray[np.float64], groups: ArrayLike | None, within: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The least-squares rows and targets, with each group's rows about its mean appended
    (weight ``within``) when there are groups."""
    if groups is None or within <= 0.0:
        return a, y
    labels = np.asarray(groups).ravel()
    if labels.size != y.size:
        raise InputError(f"{labels.size} group labels for {y.size} rows")
    w = math.sqrt(within)
    rows, rhs = [a], [y]
    for g in np.unique(labels):
        sel = labels == g
        rows.append(w * (a[sel] - a[sel].mean(axis=0)))
        rhs.append(w * (y[sel] - y[sel].mean()))
    return np.vstack(rows), np.concatenate(rhs)


def load_system(source: str | Path | Mapping[str, Any]) -> TSSystem:
    """A system from a YAML file, YAML text or a mapping (``inputs``, ``rules``, options).

    Raises
    ------
    InputError
        Naming the file (or ``<text>``), the input, term or rule that is wrong.
    """
    where = "<mapping>"
    if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source):
        path = Path(source)
        where = str(path)
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(f"{where}: cannot read the fuzzy system: {exc}") from None
        except yaml.YAMLError as exc:
            raise InputError(f"{where}: not YAML: {exc}") from None
    elif isinstance(source, str):
        where = "<text>"
        try:
            data = yaml.safe_load(source)
        except yaml.YAMLError as exc:
            raise InputError(f"{where}: not YAML: {exc}") from None
    else:
        data = dict(source)
    if not isinstance(data, Mapping) or "inputs" not in data or "rules" not in data:
        raise InputError(f"{where}: a fuzzy system needs 'inputs' and 'rules'")
    inputs: dict[str, dict[str, Membership]] = {}
    for v, terms in dict(data["inputs"]).items():
        if not isinstance(terms, Mapping) or not terms:
            raise InputError(f"{where}: input {v!r} needs terms (name: [shape, params...])")
        inputs[str(v)] = {}
        for t, spec in terms.items():
            if not isinstance(spec, Sequence) or isinstance(spec, str) or not spec:
                raise InputError(f"{where}: {v}.{t}: expected [shape, parameters...], got {spec!r}")
            try:
                inputs[str(v)][str(t)] = Membership(str(spec[0]), tuple(float(q) for q in spec[1:]))
            except (InputError, TypeError, ValueError) as exc:
                raise InputError(f"{where}: {v}.{t}: {exc}") from None
    rules_text = data["rules"]
    if isinstance(rules_text, str):
        rules_text = [line for line in rules_text.splitlines() if line.strip()]
    rules = [parse_rule(str(r), f"{where}: rule {k}") for k, r in enumerate(rules_text, start=1)]
    try:
        tnorm = str(data.get("tnorm", "min"))
        return TSSystem(inputs, rules, tnorm, float(data.get("default", 0.0)))  # type: ignore[arg-type]
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
