"""The downlink planner: which products, and how many of their quality layers, go in a pass.

Before each relay pass the planner shares the pass's predicted bytes among the products in
the store. Every product is a progressive codestream whose quality layers end at known byte
offsets (``layer_ends``), so sending a product at some quality means sending a prefix of it;
a product already partly on the ground only needs the bytes past what was confirmed.

The allocation, in three tiers:

1. **Essentials** (``metadata`` and ``pose`` products, small and needed to use the rest)
   whole, oldest first.
2. **Base layers**: the first layer of every image and DEM tile not yet on the ground, most
   valuable first. No refinement of any product is planned while a base layer that fits is
   still waiting, so a short pass loses detail, never an area of the surface.
3. **Refinements**: the remaining bytes go to the layer increments with the highest value
   gained per byte. The gain of a layer follows the rate–distortion law of transform coding,
   D(R) = 2^(-2R) with R in bits per pixel, scaled by the product's value; since D is convex
   the gain per byte falls layer after layer, and a greedy choice over all increments sorted
   by it is the optimal share of a divisible budget (up to the one increment that does not
   fit), which the tests check against an exact integer programme.

A product's value combines its scientific richness, its age (older data wait longer: the
value grows by ``1 / age_scale_s`` per second waited, so latency stays bounded) and the
surface it covers that the ground does not have yet (``cells`` against the covered cells).

:func:`reduce_quality` is the same law run backwards: under memory pressure it picks the
stored layers whose loss costs the least value per byte freed, never a base layer, so the
store lowers quality instead of dropping frames.

Hand-written because the problem (a multiple-choice knapsack with a precedence rule) is
small and structured: one sort of all increments solves it within 50 ms for 10,000 products,
where a general MILP solver takes seconds.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ilp import _validate as check
from ilp.errors import InputError
from ilp.link.budget import plannable_bytes

__all__ = [
    "ESSENTIAL_KINDS",
    "LAYERED_KINDS",
    "Candidate",
    "Plan",
    "PlanConfig",
    "PlanItem",
    "layer_gains",
    "plan_pass",
    "reduce_quality",
    "values",
]

#: Kinds sent whole and first: without them the rest cannot be used.
ESSENTIAL_KINDS = ("metadata", "pose")
#: Kinds sent layer by layer.
LAYERED_KINDS = ("image", "dem_tile")


@dataclass(frozen=True)
class Candidate:
    """One product as the planner sees it (no payload).

    Parameters
    ----------
    product_id : str
        The store's id of the product.
    kind : str
        ``"image"``, ``"dem_tile"``, ``"metadata"`` or ``"pose"``.
    created_s : float
        When the product was made, in seconds on the planner's clock.
    layer_ends : sequence of int
        Byte offset where each quality layer of the stored codestream ends, increasing; the
        last is the stored size. Essentials have one "layer": the whole product.
    confirmed_bytes : int
        Bytes of the product the ground has confirmed (a prefix).
    richness : float
        Scientific richness in [0, 1].
    pixels : int
        Samples coded (rows × columns at full resolution); sets the rate of each layer.
    cells : sequence of int
        Coarse ground cells the product covers (any hashable-as-int ids); empty if unknown.
    """

    product_id: str
    kind: str
    created_s: float
    layer_ends: Sequence[int]
    confirmed_bytes: int = 0
    richness: float = 0.5
    pixels: int = 0
    cells: Sequence[int] = ()


@dataclass(frozen=True)
class PlanConfig:
    """Weights of the planner's value and the pass's margin.

    Parameters
    ----------
    margin : float
        Fraction of the predicted bytes held back for retransmissions and a pass cut short.
    age_scale_s : float
        Age that doubles a product's value (a sol by default).
    richness_floor : float
        Value of a product of richness 0 relative to one of richness 1 (``floor / (1+floor)``).
    coverage_floor : float
        Value of a product whose ground is all covered already, relative to an unseen one.
    """

    margin: float = 0.1
    age_scale_s: float = 88775.0
    richness_floor: float = 0.25
    coverage_floor: float = 0.25

    def __post_init__(self) -> None:
        check.in_range("PlanConfig.margin", self.margin, 0, 1, high_open=True)
        for name in ("age_scale_s", "richness_floor", "coverage_floor"):
            check.positive(f"PlanConfig.{name}", getattr(self, name), allow_inf=True)


@dataclass(frozen=True)
class PlanItem:
    """Send bytes ``[start, end)`` of a product; ``layers`` is the quality reached."""

    product_id: str
    start: int
    end: int
    layers: int
    tier: str


@dataclass
class Plan:
    """What a pass will carry, in the order it should be sent.

    ``items`` may name a product twice: its base layer among the bases, then the rest of its
    planned layers among the refinements. ``waiting_bases`` counts base layers that did not
    fit; ``planned_bytes`` is never more than ``budget_bytes``.
    """

    budget_bytes: int
    items: list[PlanItem] = field(default_factory=list)
    planned_bytes: int = 0
    waiting_bases: int = 0

    def layers(self) -> dict[str, int]:
        """Quality layers each planned product will have on the ground after the pass."""
        out: dict[str, int] = {}
        for item in self.items:
            out[item.product_id] = max(out.get(item.product_id, 0), item.layers)
        return out


@dataclass
class _Table:
    """The candidates as arrays: one row each, layer ends padded with the last end."""

    candidates: Sequence[Candidate]
    ends: NDArray[np.int64]  # (N, L)
    real: NDArray[np.bool_]  # (N, L): which entries are layers, not padding
    depth: NDArray[np.int64]  # (N,)
    confirmed: NDArray[np.int64]
    pixels: NDArray[np.int64]
    layered: NDArray[np.bool_]

    @property
    def size(self) -> NDArray[np.int64]:
        return self.ends[:, -1]


def _table(candidates: Sequence[Candidate]) -> _Table:
    """Validate the candidates and lay them out as arrays (one pass over the Python objects)."""
    n = len(candidates)
    depth = np.fromiter((len(c.layer_ends) for c in candidates), np.int64, n)
    flat = np.fromiter((e for c in candidates for e in c.layer_ends), np.int64, int(depth.sum()))
    confirmed = np.fromiter((c.confirmed_bytes for c in candidates), np.int64, n)
    pixels = np.fromiter((c.pixels for c in candidates), np.int64, n)
    richness = np.fromiter((c.richness for c in candidates), float, n)
    kinds = [c.kind for c in candidates]

    def bad(mask: NDArray[np.bool_], what: str, attr: str) -> None:
        if mask.any():
            c = candidates[int(np.argmax(mask))]
            raise InputError(f"product {c.product_id!r}: {what}, got {attr}={getattr(c, attr)!r}")

    bad(depth == 0, "layer_ends must not be empty", "layer_ends")
    first = np.concatenate([[0], np.cumsum(depth)[:-1]]).astype(np.int64)
    col = np.arange(int(depth.max(initial=1)))[None, :]
    real = col < depth[:, None]
    ends = flat[first[:, None] + np.minimum(col, depth[:, None] - 1)].reshape(n, -1)
    steps = np.diff(np.concatenate([np.zeros((n, 1), np.int64), ends], axis=1), axis=1)
    bad(
        np.asarray(((steps <= 0) & real).any(axis=1)),
        "layer_ends must be positive and increasing",
        "layer_ends",
    )
    bad(
        (confirmed < 0) | (confirmed > ends[:, -1]),
        "confirmed_bytes outside [0, stored size]",
        "confirmed_bytes",
    )
    bad(
        np.asarray(~((richness >= 0.0) & (richness <= 1.0))),
        "richness must be in [0, 1]",
        "richness",
    )
    bad(pixels < 0, "pixels must be >= 0", "pixels")
    known = set(ESSENTIAL_KINDS + LAYERED_KINDS)
    bad(np.fromiter((k not in known for k in kinds), bool, n), "unknown kind", "kind")
    if len({c.product_id for c in candidates}) != n:
        seen: set[str] = set()
        for c in candidates:
            if c.product_id in seen:
                raise InputError(f"product {c.product_id!r} is listed twice")
            seen.add(c.product_id)
    layered = np.fromiter((k in LAYERED_KINDS for k in kinds), bool, n)
    return _Table(candidates, ends, real, depth, confirmed, pixels, layered)


def values(
    candidates: Sequence[Candidate],
    now_s: float,
    covered: Iterable[int] = (),
    config: PlanConfig | None = None,
) -> NDArray[np.float64]:
    """Value of each candidate: richness × age × surface not yet on the ground.

    Parameters
    ----------
    candidates : sequence of Candidate
    now_s : float
        The planning time, on the candidates' clock.
    covered : iterable of int
        Ground cells the ground has already received a base layer of.
    config : PlanConfig, optional

    Returns
    -------
    ndarray of shape (N,)
        Positive values; 1 is a fresh product of richness 1 over unseen ground.
    """
    cfg = config or PlanConfig()
    n = len(candidates)
    richness = np.fromiter((c.richness for c in candidates), float, n)
    created = np.fromiter((c.created_s for c in candidates), float, n)
    age = np.maximum(now_s - created, 0.0)
    novelty = np.ones(n)
    have = np.fromiter(set(covered), np.int64)
    if have.size:
        sizes = np.fromiter((len(c.cells) for c in candidates), np.int64, n)
        if sizes.sum():
            flat = np.fromiter((x for c in candidates for x in c.cells), np.int64, sizes.sum())
            new = ~np.isin(flat, have)
            owner = np.repeat(np.arange(n), sizes)
            fresh = np.bincount(owner, weights=new, minlength=n)
            novelty = np.where(sizes > 0, fresh / np.maximum(sizes, 1), 1.0)
    r = (cfg.richness_floor + richness) / (cfg.richness_floor + 1.0)
    c = (cfg.coverage_floor + novelty) / (cfg.coverage_floor + 1.0)
    return np.asarray(r * c * (1.0 + age / cfg.age_scale_s), dtype=np.float64)


def layer_gains(
    ends: NDArray[np.int64], pixels: NDArray[np.int64], value: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Value gained per byte by each layer increment, non-increasing along each row.

    Parameters
    ----------
    ends : ndarray of shape (N, L)
        Layer end offsets in bytes (rows padded with their last value).
    pixels : ndarray of shape (N,)
        Samples per product; 0 for products without a rate model (taken as 8 bits/byte).
    value : ndarray of shape (N,)
        Value of each product.

    Returns
    -------
    ndarray of shape (N, L)
        Gain per byte of layer k (from ``ends[k-1]`` to ``ends[k]``; layer 0 from 0); 0 for
        padding. Made non-increasing along each row, so taking increments in order of gain
        never takes a layer before the one below it.
    """
    px = np.where(pixels > 0, pixels, np.maximum(ends[:, -1], 1)).astype(float)
    bpp = ends * 8.0 / px[:, None]
    distortion = np.exp2(-2.0 * bpp)
    before = np.concatenate([np.ones((len(ends), 1)), distortion[:, :-1]], axis=1)
    cost = np.diff(np.concatenate([np.zeros((len(ends), 1), np.int64), ends], axis=1), axis=1)
    gain = value[:, None] * (before - distortion)
    ratio = np.where(cost > 0, gain / np.maximum(cost, 1), 0.0)
    out: NDArray[np.float64] = np.minimum.accumulate(ratio, axis=1)
    return out


def _starts(ends: NDArray[np.int64]) -> NDArray[np.int64]:
    """Where each layer starts: 0 for the first, the previous layer's end after."""
    return np.concatenate([np.zeros((len(ends), 1), np.int64), ends[:, :-1]], axis=1)


def plan_pass(
    candidates: Sequence[Candidate],
    budget_bytes: int,
    now_s: float,
    covered: Iterable[int] = (),
    config: PlanConfig | None = None,
) -> Plan:
    """Share a pass's predicted bytes among the products.

    Parameters
    ----------
    candidates : sequence of Candidate
        The products in the store (those fully on the ground already are skipped).
    budget_bytes : int
        Bytes the pass is predicted to carry; ``config.margin`` of it is held back.
    now_s : float
        The planning time, on the candidates' clock.
    covered : iterable of int
        Ground cells already covered by base layers on the ground.
    config : PlanConfig, optional

    Returns
    -------
    Plan
        The items in sending order: essentials, then base layers, then refinements.

    Raises
    ------
    InputError
        On a negative budget or a malformed candidate.
    """
    if budget_bytes < 0:
        raise InputError(f"budget_bytes must be >= 0, got {budget_bytes}")
    cfg = config or PlanConfig()
    budget = plannable_bytes(budget_bytes, cfg.margin)
    plan = Plan(budget_bytes=budget)
    if not candidates:
        return plan
    table = _table(candidates)
    left = budget
    pending = table.confirmed < table.size

    essentials = [i for i in np.flatnonzero(pending & ~table.layered).tolist()]
    essentials.sort(key=lambda i: (candidates[i].created_s, candidates[i].product_id))
    for i in essentials:
        c = candidates[i]
        size = int(table.size[i] - table.confirmed[i])
        if size <= left:
            plan.items.append(
                PlanItem(c.product_id, c.confirmed_bytes, c.layer_ends[-1], 1, "essential")
            )
            left -= size

    rows = np.flatnonzero(pending & table.layered)
    if not rows.size:
        plan.planned_bytes = budget - left
        return plan
    layered = [candidates[i] for i in rows.tolist()]
    value = values(layered, now_s, covered, cfg)
    ends, real = table.ends[rows], table.real[rows]
    confirmed = table.confirmed[rows]
    # Layers whose end the ground has confirmed are done; a partly confirmed layer costs the rest.
    have = ((ends <= confirmed[:, None]) & real).sum(axis=1)

    # Tier 2: base layers, most valuable first; one that does not fit waits, smaller ones go.
    need = np.flatnonzero(have == 0)
    base_cost = ends[need, 0] - confirmed[need]
    rank = np.lexsort((base_cost, -value[need]))
    need, base_cost = need[rank], base_cost[rank]
    spent = np.cumsum(base_cost)
    fit = int(np.searchsorted(spent, left, side="right"))
    chosen = need[:fit].tolist()
    left -= int(spent[fit - 1]) if fit else 0
    rest = need[fit:].tolist()
    rest_cost = base_cost[fit:].tolist()
    cheapest = min(rest_cost, default=0)
    for j, i in enumerate(rest):
        if left < cheapest:  # nothing left fits: the rest all wait
            plan.waiting_bases += len(rest) - j
            break
        cost = rest_cost[j]
        if cost <= left:
            chosen.append(i)
            left -= cost
        else:
            plan.waiting_bases += 1
    planned = have.copy()
    planned[chosen] = 1
    conf, base_end = confirmed.tolist(), ends[:, 0].tolist()
    plan.items += [PlanItem(layered[i].product_id, conf[i], base_end[i], 1, "base") for i in chosen]

    # Tier 3: refinements by value per byte, only once every base layer is planned.
    if plan.waiting_bases == 0 and left > 0:
        ratio = layer_gains(ends, table.pixels[rows], value)
        step_cost = ends - np.maximum(_starts(ends), confirmed[:, None])
        open_ = real & (np.arange(ends.shape[1])[None, :] >= planned[:, None])
        r, k = np.nonzero(open_)
        if r.size:
            rank = np.lexsort((k, -ratio[r, k]))
            r, k = r[rank], k[rank]
            spent = np.cumsum(step_cost[r, k])
            take = int(np.searchsorted(spent, left, side="right"))
            r, k = r[:take], k[:take]
            left -= int(spent[take - 1]) if take else 0
            reach = planned.copy()
            np.maximum.at(reach, r, k + 1)
            order = np.asarray(list(dict.fromkeys(r.tolist())), dtype=np.intp)
            if order.size:
                tops = reach[order]
                begins = np.maximum(confirmed[order], ends[order, planned[order] - 1])
                stops = ends[order, tops - 1]
                plan.items += [
                    PlanItem(layered[i].product_id, b, e, t, "refine")
                    for i, b, e, t in zip(
                        order.tolist(), begins.tolist(), stops.tolist(), tops.tolist(), strict=True
                    )
                ]
    plan.planned_bytes = budget - left
    return plan


def reduce_quality(
    candidates: Sequence[Candidate],
    need_bytes: int,
    now_s: float,
    covered: Iterable[int] = (),
    config: PlanConfig | None = None,
) -> dict[str, int]:
    """Choose stored layers to drop so that at least ``need_bytes`` are freed, at least value.

    Only layers above both the base layer and what the ground has confirmed are dropped (a
    layer the ground already has costs nothing to drop on board and is freed by deletion
    after confirmation instead). A product never loses its base layer, so under pressure
    every frame stays, at a lower quality.

    Returns
    -------
    dict of str to int
        Product id to the number of layers to keep, for the products that lose layers. When
        not enough can be freed, every droppable layer is in it.
    """
    if need_bytes <= 0 or not candidates:
        return {}
    table = _table(candidates)
    rows = np.flatnonzero(table.layered & (table.depth > 1))
    if not rows.size:
        return {}
    layered = [candidates[i] for i in rows.tolist()]
    value = values(layered, now_s, covered, config)
    ends, real = table.ends[rows], table.real[rows]
    confirmed = table.confirmed[rows]
    ratio = layer_gains(ends, table.pixels[rows], value)
    start = _starts(ends)
    col = np.arange(ends.shape[1])[None, :]
    droppable = real & (col >= 1) & (start >= confirmed[:, None])
    r, k = np.nonzero(droppable)
    if not r.size:
        return {}
    # Cheapest value per byte first; within a product the top layer goes first.
    rank = np.lexsort((-k, ratio[r, k]))
    r, k = r[rank], k[rank]
    freed = np.cumsum(ends[r, k] - start[r, k])
    take = min(int(np.searchsorted(freed, need_bytes, side="left")) + 1, r.size)
    keep: dict[str, int] = {}
    for i, layer in zip(r[:take].tolist(), k[:take].tolist(), strict=True):
        pid = layered[i].product_id
        keep[pid] = min(keep.get(pid, len(layered[i].layer_ends)), layer)
    return keep
