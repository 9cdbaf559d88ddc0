"""The comms window function: the windows a rule gives over a track, and their bytes.

The shell's editor of the comms window function (the ``comms_windows`` uplink,
:class:`ilp.messages.CommsWindowsUplink`) asks this module for the timeline of a rule: the
windows it gives over a span of time, each with the bytes the flight would predict for it, as
the flight itself predicts them:

- the windows are ``ilp.orbit.comms_passes`` of the rule's comms section
  (:meth:`~ilp.messages.CommsWindowsUplink.comms_config`), over the balloon's track;
- the track is the **planned** one (a start position drifting at the forecast speed and
  direction: :func:`ilp.orbit.drift_track`, the track the flight predicts its passes over) or
  the **current** one (the points a flight reported, ``(t_s, lat, lon, alt)``, interpolated,
  then drifting on from the last at the forecast, as the flight predicts again from its latest
  estimate; or held at the last point without a forecast);
- a window's predicted bytes are :attr:`ilp.orbit.Pass.bytes` (the rate profile integrated,
  whole bytes), what the flight hands its downlink planner, and the bytes the planner shares
  of them are :func:`ilp.link.plannable_bytes` with the scenario's margin
  (``downlink.margin``), the rest held back; both are given. A window predicted at 0 bytes
  is not flown.

The rule is checked by the message models themselves (the editor's rule is exactly the
uplink's), and a bad body is a 400 naming the field in the words ``ilp.messages.decode`` uses.
The span is at most :data:`MAX_SPAN_S`, a rule gives at most :data:`MAX_WINDOWS` windows over
it, a track at most :data:`MAX_TRACK_POINTS` points, and predicted passes are for the shipped
orbiters only, within :data:`MAX_DAYS_FROM_EPOCH` days of their elements' epoch: no request
makes the server work for more than seconds.

======================================  ============================================================
``POST /api/comms/timeline``            the windows of a rule over a span and a track, their bytes
``GET /api/comms/orbiters``             the shipped orbiters, for the predicted-passes rule
``GET /api/comms/defaults``             the default scenario's start, place, drift, comms, margin
======================================  ============================================================
"""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Annotated, Any, Literal, Self

import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse
from pydantic import Field, ValidationError, model_validator
from starlette.concurrency import run_in_threadpool

from ilp import orbit
from ilp.errors import InputError
from ilp.ground.shell.params import strict_query
from ilp.ground.shell.runs import NotFoundError
from ilp.link import plannable_bytes
from ilp.mars import MARS_EQUATORIAL_RADIUS_M
from ilp.messages import (
    CommsWindowsUplink,
    FixedWindowsRule,
    PeriodicWindowsRule,
    PredictedPassesRule,
)
from ilp.messages.base import MessageModel, UtcDatetime
from ilp.messages.wire import validation_problems
from ilp.scenario import DownlinkSpec, Scenario, load_scenario

__all__ = [
    "MAX_BODY_BYTES",
    "MAX_DAYS_FROM_EPOCH",
    "MAX_SPAN_S",
    "MAX_TRACK_POINTS",
    "MAX_WINDOWS",
    "DriftTrack",
    "PointsTrack",
    "TimelineRequest",
    "comms_routes",
    "default_scenario_path",
    "orbiter_list",
    "scenario_defaults",
    "site_track",
    "timeline",
]

MAX_SPAN_S = 7 * 86400.0
"""Longest span of a timeline (s): a week."""
MAX_WINDOWS = 10000
"""Most windows a rule may give over the span (a fixed list holds at most as many)."""
MAX_TRACK_POINTS = 20000
"""Most points of a current track."""
MAX_DAYS_FROM_EPOCH = 366
"""Predicted passes: the span within this many days of each orbiter's elements' epoch (the
propagation from the epoch takes about 0.05 s a day, once; J2 elements a year old are a rough
forecast anyway)."""
MAX_BODY_BYTES = 4_000_000
"""Largest request body (a track of :data:`MAX_TRACK_POINTS` points fits well within)."""

#: The shipped orbiters' full names, for the editor's list.
_LONG_NAMES = {
    "MRO": "Mars Reconnaissance Orbiter",
    "ODY": "2001 Mars Odyssey",
    "TGO": "ExoMars Trace Gas Orbiter",
}

Latitude = Annotated[float, Field(ge=-90.0, le=90.0)]
Longitude = Annotated[float, Field(ge=-180.0, lt=360.0)]
Altitude = Annotated[float, Field(ge=-10000.0, le=100000.0)]
Speed = Annotated[float, Field(ge=0.0, le=500.0)]
Direction = Annotated[float, Field(ge=0.0, lt=360.0)]
Rule = Annotated[
    FixedWindowsRule | PeriodicWindowsRule | PredictedPassesRule, Field(discriminator="rule")
]


class DriftTrack(MessageModel):
    """The planned track: where the balloon is at a time, and the forecast drift from there.

    Attributes
    ----------
    lat_deg, lon_deg : float
        Areocentric latitude in [-90, 90] and east longitude in [-180, 360), degrees.
    alt_m : float
        Height above the IAU 2015 sphere (the flight's datum), metres.
    speed_mps : float
        Drift speed, m/s (0: the balloon stays there).
    toward_deg : float
        The direction it drifts toward, degrees clockwise from north, in [0, 360).
    at_utc : datetime or None
        When it is at that position; the timeline's start when None.
    """

    kind: Literal["drift"]
    lat_deg: Latitude
    lon_deg: Longitude
    alt_m: Altitude
    speed_mps: Speed
    toward_deg: Direction
    at_utc: UtcDatetime | None = None


class PointsTrack(MessageModel):
    """The current track: the positions a flight reported, then its forecast drift.

    Attributes
    ----------
    epoch_utc : datetime
        The flight's t = 0: each point's ``t_s`` counts from it.
    points : tuple of (t_s, lat_deg, lon_deg, alt_m)
        Flight time (s, strictly increasing), areocentric latitude and east longitude
        (degrees) and height above the IAU 2015 sphere (m); 1 to :data:`MAX_TRACK_POINTS`.
        Between two points the position is interpolated linearly (longitude the short way
        round); before the first, the first holds.
    speed_mps, toward_deg : float or None
        The forecast drift after the last point (both or neither); without it the last
        point holds.
    """

    kind: Literal["points"]
    epoch_utc: UtcDatetime
    points: Annotated[
        tuple[tuple[float, float, float, float], ...],
        Field(min_length=1, max_length=MAX_TRACK_POINTS),
    ]
    speed_mps: Speed | None = None
    toward_deg: Direction | None = None

    @model_validator(mode="after")
    def _points(self) -> Self:
        previous = -math.inf
        for k, (t_s, lat, lon, alt) in enumerate(self.points):
            if not t_s > previous:
                raise ValueError(f"points: point {k}: t_s {t_s} must be after the point before's")
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon < 360.0):
                raise ValueError(
                    f"points: point {k}: latitude {lat} must be in [-90, 90] and longitude "
                    f"{lon} in [-180, 360)"
                )
            if not -10000.0 <= alt <= 100000.0:
                raise ValueError(f"points: point {k}: alt_m {alt} must be in [-10000, 100000]")
            previous = t_s
        if (self.speed_mps is None) != (self.toward_deg is None):
            raise ValueError("speed_mps: give both speed_mps and toward_deg, or neither")
        return self


class TimelineRequest(MessageModel):
    """The body of ``POST /api/comms/timeline``.

    Attributes
    ----------
    function : FixedWindowsRule, PeriodicWindowsRule or PredictedPassesRule
        The rule, as the ``comms_windows`` uplink's ``function``.
    track : DriftTrack or PointsTrack
        Where the balloon will be (its ``kind`` says which).
    start_utc : datetime
        The start of the span.
    duration_s : float
        Its length, seconds, at most :data:`MAX_SPAN_S`.
    margin : float or None
        The fraction of each window's predicted bytes the planner holds back, in [0, 1);
        the scenario default's (``downlink.margin``) when None.
    """

    function: Rule
    track: Annotated[DriftTrack | PointsTrack, Field(discriminator="kind")]
    start_utc: UtcDatetime
    duration_s: Annotated[float, Field(gt=0.0, le=MAX_SPAN_S)]
    margin: Annotated[float, Field(ge=0.0, lt=1.0)] | None = None


def default_scenario_path() -> Path:
    """The repository's default scenario, ``scenarios/mars-default.yaml`` beside ``src/``."""
    return Path(__file__).resolve().parents[4] / "scenarios" / "mars-default.yaml"


def _iso_utc(t: datetime) -> str:
    """A UTC instant as ISO 8601 with milliseconds and ``Z`` (as ``ilp passes --json``)."""
    return t.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def site_track(track: DriftTrack | PointsTrack, start: datetime) -> orbit.SiteTrack:
    """The track as ``ilp.orbit`` wants it: ``t_tt_s -> (lat, lon, height above the
    ellipsoid)``.

    Parameters
    ----------
    track : DriftTrack or PointsTrack
        The planned or the current track.
    start : datetime
        The timeline's start (a drift track's position time when it gives none).

    Returns
    -------
    SiteTrack
    """
    if isinstance(track, DriftTrack):
        at = start if track.at_utc is None else track.at_utc
        return orbit.drift_track(
            track.lat_deg, track.lon_deg, track.alt_m, at, track.speed_mps, track.toward_deg
        )
    pts = np.asarray(track.points, dtype=np.float64)
    t0_tt = orbit.tt_seconds(track.epoch_utc)
    t_tt = t0_tt + pts[:, 0]
    lat = pts[:, 1]
    # Longitude the short way round between points: unwrapped, wrapped back after.
    lon = np.degrees(np.unwrap(np.radians(pts[:, 2])))
    height = np.array(
        [orbit.ellipsoid_height_m(float(a), float(h)) for a, h in zip(lat, pts[:, 3], strict=True)]
    )
    last = track.points[-1]
    after: orbit.SiteTrack | None = None
    if track.speed_mps is not None and track.toward_deg is not None:
        after = orbit.drift_track(
            last[1],
            last[2],
            last[3],
            track.epoch_utc + timedelta(seconds=last[0]),
            track.speed_mps,
            track.toward_deg,
        )

    def points_track(t_tt_s: npt.NDArray[np.float64]) -> tuple[Any, Any, Any]:
        t = np.asarray(t_tt_s, dtype=np.float64)
        out_lat = np.interp(t, t_tt, lat)
        out_lon = (np.interp(t, t_tt, lon) + 180.0) % 360.0 - 180.0
        out_h = np.interp(t, t_tt, height)
        if after is not None:
            later = t > t_tt[-1]
            if np.any(later):
                a_lat, a_lon, a_h = (np.asarray(v, dtype=np.float64) for v in after(t))
                out_lat = np.where(later, a_lat, out_lat)
                out_lon = np.where(later, a_lon, out_lon)
                out_h = np.where(later, a_h, out_h)
        return out_lat, out_lon, out_h

    return points_track


def _window_count(rule: PeriodicWindowsRule, start: datetime, end: datetime) -> int:
    """How many windows of a periodic rule overlap [start, end] (as ``comms_passes`` counts
    them, give or take one), without making them."""
    k0 = max(0, math.floor((start - rule.first_aos_utc).total_seconds() / rule.period_s))
    first = rule.first_aos_utc + timedelta(seconds=k0 * rule.period_s)
    if first >= end:
        return 0
    return math.floor((end - first).total_seconds() / rule.period_s) + 1


def _check_rule(
    rule: FixedWindowsRule | PeriodicWindowsRule | PredictedPassesRule,
    start: datetime,
    end: datetime,
) -> None:
    """What the models cannot check alone: the windows over the span, the orbiters.

    Raises
    ------
    InputError
        Too many windows, an orbiter that is not a shipped one (or given twice), a span too
        far from the orbiters' epoch.
    """
    if isinstance(rule, PeriodicWindowsRule):
        count = _window_count(rule, start, end)
        if count > MAX_WINDOWS:
            raise InputError(
                f"function.period_s: the rule gives {count} windows over the span, more than "
                f"{MAX_WINDOWS}: a longer period or a shorter span"
            )
        return
    if not isinstance(rule, PredictedPassesRule):
        return
    seen: dict[str, int] = {}
    for k, name in enumerate(rule.orbiters):
        key = orbit.shipped_orbiter_name(name)
        if key is None:
            raise InputError(
                f"function.orbiters.{k}: unknown orbiter {name!r} (the shipped ones: "
                f"{', '.join(orbit.SHIPPED_ORBITERS)}; Odyssey also names ODY)"
            )
        if key in seen:
            raise InputError(
                f"function.orbiters.{k}: {name!r} is {key}, given already as orbiter {seen[key]}"
            )
        seen[key] = k
        epoch = orbit.load_orbiter(key).epoch
        days = max(abs((t - epoch).total_seconds()) for t in (start, end)) / 86400.0
        if days > MAX_DAYS_FROM_EPOCH:
            raise InputError(
                f"start_utc: the span is {days:.0f} days from {key}'s elements "
                f"({_iso_utc(epoch)}), more than {MAX_DAYS_FROM_EPOCH}: predicted passes need "
                "a span within a year of them"
            )


def _ranges_km(
    passes: list[orbit.Pass], site: orbit.SiteTrack, start: datetime, end: datetime
) -> dict[int, float]:
    """The range (km) at each predicted pass's maximum elevation, by the pass's index."""
    out: dict[int, float] = {}
    by_orbiter: dict[str, list[int]] = {}
    for i, p in enumerate(passes):
        if p.t_max is not None:
            by_orbiter.setdefault(p.orbiter, []).append(i)
    for name, idx in by_orbiter.items():
        eph = orbit.ephemeris(name, start, end)
        t = np.array([orbit.tt_seconds(t_max) for i in idx if (t_max := passes[i].t_max)])
        r_bf = orbit.mars_fixed_from_inertial(t, eph.position(t))
        lat, lon, alt = site(t)
        p_site, _ = orbit.site_ecef(lat, lon, alt)
        rng = np.linalg.norm(r_bf - p_site, axis=-1)
        for i, r in zip(idx, rng, strict=True):
            out[i] = float(r) / 1000.0
    return out


def _profile(p: orbit.Pass) -> list[list[float]]:
    """A pass's rate profile as runs: ``[t_s after AOS, kbit/s]`` at each change of rate."""
    runs: list[list[float]] = []
    for t_s, rate in zip(p.profile_t_s[:-1], p.profile_rate_bps, strict=True):
        kbps = float(rate) / 1000.0
        if not runs or runs[-1][1] != kbps:
            runs.append([float(t_s), kbps])
    return runs


def timeline(request: TimelineRequest, default_margin: float | None = None) -> dict[str, Any]:
    """The windows of a rule over the span and the track, with their bytes and the totals.

    Parameters
    ----------
    request : TimelineRequest
        The rule, the track, the span and the margin.
    default_margin : float, optional
        The margin when the request gives none; ``DownlinkSpec``'s default when None.

    Returns
    -------
    dict
        JSON-ready: ``start_utc``, ``end_utc``, ``margin``, ``sources`` (a timeline row
        each: the orbiters in the rule's order, or ``window`` / ``periodic``), ``windows``
        (each with ``source``, ``aos_utc``, ``los_utc``, ``duration_s``,
        ``max_elevation_deg``, ``t_max_utc``, ``range_km`` (at the maximum elevation; null
        for a rule's windows), ``rate_kbps`` (``min``, ``max``, ``mean``), ``rate_profile``,
        ``predicted_bytes``, ``plannable_bytes``, ``held_back_bytes``, ``flown``), ``totals``
        (all, and ``by_source``) and ``uplink``, the ``comms_windows`` body of the rule.

    Raises
    ------
    InputError
        What the models cannot check alone (see :func:`_check_rule`), or a track
        ``ilp.orbit`` refuses.
    """
    start = request.start_utc
    end = start + timedelta(seconds=request.duration_s)
    rule = request.function
    _check_rule(rule, start, end)
    margin = request.margin
    if margin is None:
        margin = DownlinkSpec().margin if default_margin is None else default_margin
    uplink = CommsWindowsUplink(seq=0, t_s=0.0, command_id=0, function=rule)
    site = site_track(request.track, start)
    passes = orbit.comms_passes(uplink.comms_config(), site, start, end)
    if len(passes) > MAX_WINDOWS:  # a fixed list is at most as long; predicted are fewer
        raise InputError(f"function: {len(passes)} windows over the span, more than {MAX_WINDOWS}")
    ranges = _ranges_km(passes, site, start, end)
    if isinstance(rule, PredictedPassesRule):
        sources = [orbit.load_orbiter(n).name for n in rule.orbiters]
    else:
        sources = ["window" if isinstance(rule, FixedWindowsRule) else "periodic"]
    windows = []
    for i, p in enumerate(passes):
        predicted = p.bytes
        plannable = plannable_bytes(predicted, margin)
        rates = p.profile_rate_bps / 1000.0
        windows.append(
            {
                "source": p.orbiter,
                "aos_utc": _iso_utc(p.aos),
                "los_utc": _iso_utc(p.los),
                "duration_s": p.duration_s,
                "max_elevation_deg": p.max_elevation_deg,
                "t_max_utc": None if p.t_max is None else _iso_utc(p.t_max),
                "range_km": ranges.get(i),
                "rate_kbps": {
                    "min": float(rates.min()),
                    "max": float(rates.max()),
                    "mean": 8.0 * p.bytes_between(p.aos, p.los) / p.duration_s / 1000.0
                    if p.duration_s > 0
                    else 0.0,
                },
                "rate_profile": _profile(p),
                "predicted_bytes": predicted,
                "plannable_bytes": plannable,
                "held_back_bytes": predicted - plannable,
                "flown": predicted > 0,
            }
        )

    def total(ws: list[dict[str, Any]]) -> dict[str, Any]:
        return {
            "windows": len(ws),
            "flown": sum(1 for w in ws if w["flown"]),
            "contact_s": sum(w["duration_s"] for w in ws),
            "predicted_bytes": sum(w["predicted_bytes"] for w in ws),
            "plannable_bytes": sum(w["plannable_bytes"] for w in ws),
            "held_back_bytes": sum(w["held_back_bytes"] for w in ws),
        }

    totals = total(windows)
    totals["by_source"] = {s: total([w for w in windows if w["source"] == s]) for s in sources}
    return {
        "start_utc": _iso_utc(start),
        "end_utc": _iso_utc(end),
        "margin": margin,
        "sources": sources,
        "windows": windows,
        "totals": totals,
        "uplink": {"kind": "comms_windows", "function": rule.model_dump(mode="json")},
    }


def orbiter_list() -> list[dict[str, Any]]:
    """The shipped orbiters for the editor: name, full name, a short description, elements.

    Returns
    -------
    list of dict
        Each ``name`` (what a rule names it by), ``long_name``, ``description``,
        ``epoch_utc``, ``periapsis_km``, ``apoapsis_km`` (altitudes above the equatorial
        radius), ``inclination_deg`` and ``period_min``.
    """
    out = []
    for name in orbit.SHIPPED_ORBITERS:
        o = orbit.load_orbiter(name)
        r_eq_km = MARS_EQUATORIAL_RADIUS_M / 1000.0
        peri = o.semi_major_axis_km * (1.0 - o.eccentricity) - r_eq_km
        apo = o.semi_major_axis_km * (1.0 + o.eccentricity) - r_eq_km
        period_min = o.period_s / 60.0
        out.append(
            {
                "name": o.name,
                "long_name": _LONG_NAMES.get(o.name, o.name),
                "description": (
                    f"{peri:.0f} × {apo:.0f} km, inclined {o.inclination_deg:.1f}°, "
                    f"a {period_min:.0f}-minute orbit (elements of {o.epoch.date().isoformat()})"
                ),
                "epoch_utc": _iso_utc(o.epoch),
                "periapsis_km": peri,
                "apoapsis_km": apo,
                "inclination_deg": o.inclination_deg,
                "period_min": period_min,
            }
        )
    return out


def _scenario_rule(scenario: Scenario) -> dict[str, Any] | None:
    """The scenario's comms section as a rule of the uplink, or None when it names orbiter
    files (which no uplink carries)."""
    comms = scenario.comms
    data: dict[str, Any]
    if comms.orbiters is not None:
        if any(orbit.shipped_orbiter_name(o) is None for o in comms.orbiters):
            return None
        data = {
            "rule": "predicted",
            "orbiters": list(comms.orbiters),
            "min_elevation_deg": comms.min_elevation_deg,
        }
    elif comms.windows is not None:
        data = {
            "rule": "fixed",
            "windows": [
                {"aos_utc": w.aos, "los_utc": w.los, "rate_kbps": w.rate_kbps}
                for w in comms.windows
            ],
        }
    else:
        assert comms.periodic is not None
        p = comms.periodic
        data = {
            "rule": "periodic",
            "first_aos_utc": p.first_aos,
            "period_s": p.period_s,
            "duration_s": p.duration_s,
            "rate_kbps": p.rate_kbps,
        }
    try:
        uplink = CommsWindowsUplink(seq=0, t_s=0.0, command_id=0, function=data)  # type: ignore[arg-type]
    except ValidationError:
        return None
    return uplink.function.model_dump(mode="json")


def scenario_defaults(path: Path) -> dict[str, Any]:
    """What the editor starts from: a scenario's start, place, drift, comms and margin.

    Parameters
    ----------
    path : Path
        The scenario file (the default one: :func:`default_scenario_path`).

    Returns
    -------
    dict
        ``scenario`` (its name), ``start_utc``, ``lat_deg``, ``lon_deg``, ``alt_m`` (the
        terrain's mean height plus the float height: where the balloon floats, above the
        sphere), ``speed_mps`` and ``toward_deg`` (the wind's), ``function`` (its comms
        section as a rule, or null when it names orbiter files) and ``margin``.

    Raises
    ------
    NotFoundError
        If the file is not there.
    """
    if not path.is_file():
        raise NotFoundError(f"the default scenario {path.name} is not there")
    scenario = load_scenario(path)
    return {
        "scenario": scenario.name,
        "start_utc": _iso_utc(scenario.start_time),
        "lat_deg": scenario.location.lat_deg,
        "lon_deg": scenario.location.lon_deg,
        "alt_m": scenario.terrain.mean_height_m + scenario.balloon.float_height_m,
        "speed_mps": scenario.wind.speed_mps,
        "toward_deg": scenario.wind.toward_deg % 360.0,
        "function": _scenario_rule(scenario),
        "margin": scenario.downlink.margin,
    }


def _parse_body(body: bytes) -> TimelineRequest:
    """The timeline request of a body, strictly (as ``ilp.messages.decode`` reads a message).

    Raises
    ------
    InputError
        Too large, not JSON, or a field missing, unknown or invalid: named.
    """
    if len(body) > MAX_BODY_BYTES:
        raise InputError(f"the body is {len(body)} bytes, more than {MAX_BODY_BYTES}")
    try:
        return TimelineRequest.model_validate_json(body, strict=True)
    except ValidationError as exc:
        raise InputError(validation_problems(exc)) from None


def comms_routes(scenario_path: Path | None = None) -> APIRouter:
    """The comms window routes (the module's table).

    Parameters
    ----------
    scenario_path : Path, optional
        The scenario the editor's defaults and the default margin come from;
        :func:`default_scenario_path` when None.

    Returns
    -------
    APIRouter
    """
    path = default_scenario_path() if scenario_path is None else scenario_path
    router = APIRouter()

    def margin_default() -> float | None:
        try:
            return float(scenario_defaults(path)["margin"])
        except NotFoundError:
            return None

    @router.post("/api/comms/timeline")
    async def post_timeline(request: Request) -> JSONResponse:
        strict_query(request, ())
        declared = request.headers.get("content-length")
        if declared is not None and declared.isdigit() and int(declared) > MAX_BODY_BYTES:
            raise InputError(f"the body is {declared} bytes, more than {MAX_BODY_BYTES}")
        chunks: list[bytes] = []
        size = 0
        async for chunk in request.stream():  # a body without a length is cut off too
            size += len(chunk)
            if size > MAX_BODY_BYTES:
                raise InputError(f"the body is more than {MAX_BODY_BYTES} bytes")
            chunks.append(chunk)
        parsed = _parse_body(b"".join(chunks))
        result = await run_in_threadpool(lambda: timeline(parsed, margin_default()))
        return JSONResponse(result)

    @router.get("/api/comms/orbiters")
    def get_orbiters(request: Request) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse({"orbiters": orbiter_list()})

    @router.get("/api/comms/defaults")
    def get_defaults(request: Request) -> JSONResponse:
        strict_query(request, ())
        return JSONResponse(scenario_defaults(path))

    return router
