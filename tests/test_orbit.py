"""Relay orbits: J2 propagation, passes and the link budget against independent references.

The reference pass predictor in this file shares nothing with ``ilp.orbit`` but the element
files: its own elements-to-state conversion (scipy rotations, a brentq Kepler solve), scipy's
DOP853 at tight tolerances, the Mars orientation from ``ilp.mars.R_bodyfixed_from_icrf``, the
site from a PROJ pipeline and its own elevation and root finding.
"""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from pyproj import Transformer
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from ilp import mars, orbit
from ilp.cli import main
from ilp.errors import InputError
from ilp.orbit import (
    CommsConfig,
    LinkBudget,
    Orbiter,
    comms_passes,
    elements_from_state,
    find_passes,
    load_antenna,
    load_orbiter,
    state_from_elements,
    tt_seconds,
)

START = datetime(2026, 12, 1, tzinfo=UTC)
SITE = (40.0, 10.0, 3000.0)  # mid-latitude balloon at 3 km
MU = 42828.37e9
RE = 3396190.0
J2 = 1.96045e-3

# --------------------------------------------------------------------------------------------
# Independent reference
# --------------------------------------------------------------------------------------------


def _ref_state(o: Orbiter) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a, e = o.semi_major_axis_km * 1e3, o.eccentricity
    m = math.radians(o.mean_anomaly_deg) % (2 * math.pi)
    big_e = brentq(lambda x: x - e * math.sin(x) - m, 0.0, 2 * math.pi, xtol=1e-15)
    nu = 2 * math.atan2(
        math.sqrt(1 + e) * math.sin(big_e / 2), math.sqrt(1 - e) * math.cos(big_e / 2)
    )
    p = a * (1 - e * e)
    r_pf = p / (1 + e * math.cos(nu)) * np.array([math.cos(nu), math.sin(nu), 0.0])
    v_pf = math.sqrt(MU / p) * np.array([-math.sin(nu), e + math.cos(nu), 0.0])
    rot = Rotation.from_euler(
        "ZXZ", [o.raan_deg, o.inclination_deg, o.arg_periapsis_deg], degrees=True
    )
    return rot.apply(r_pf), rot.apply(v_pf)


def _ref_rhs(_t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
    r = y[:3]
    rn = np.linalg.norm(r)
    zr2 = (r[2] / rn) ** 2
    c = 1.5 * J2 * (RE / rn) ** 2
    a = -MU * r / rn**3
    a[:2] *= 1 + c * (1 - 5 * zr2)
    a[2] *= 1 + c * (3 - 5 * zr2)
    return np.concatenate([y[3:], a])


def _ref_trajectory(o: Orbiter, days: float):  # type: ignore[no-untyped-def]
    assert o.epoch == START
    r0, v0 = _ref_state(o)
    return solve_ivp(
        _ref_rhs,
        (0.0, days * 86400.0),
        np.concatenate([r0, v0]),
        method="DOP853",
        rtol=1e-11,
        atol=1e-4,
        dense_output=True,
    ).sol


def _ref_site() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    pipe = Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=geoc +inv +a=3396190 +b=3376200 +step +proj=cart +a=3396190 +b=3376200"
    )
    lat, lon, alt = SITE
    p = np.array(pipe.transform(lon, lat, alt))
    lat_g = math.atan2(
        (3396190 / 3376200) ** 2 * math.sin(math.radians(lat)), math.cos(math.radians(lat))
    )
    lo = math.radians(lon)
    up = np.array([math.cos(lat_g) * math.cos(lo), math.cos(lat_g) * math.sin(lo), math.sin(lat_g)])
    return p, up


def _ref_elevation(sol, t_s: NDArray[np.float64]) -> NDArray[np.float64]:  # type: ignore[no-untyped-def]
    """Elevation (deg) at seconds after START, through ilp.mars's IAU orientation."""
    alpha, delta = mars.pole_radec_deg(START)
    R_mci_from_icrf = Rotation.from_euler("ZX", [90 + alpha, 90 - delta], degrees=True).inv()
    R0 = mars.R_bodyfixed_from_icrf(START) @ R_mci_from_icrf.as_matrix().T  # body from MCI at 0
    spin = Rotation.from_rotvec(
        np.outer(-mars.ROTATION_RATE_RAD_S * np.atleast_1d(t_s), [0, 0, 1])
    ).as_matrix()
    r = sol(np.atleast_1d(t_s))[:3].T
    r_bf = np.einsum("nij,jk,nk->ni", spin, R0, r)
    p, up = _ref_site()
    d = r_bf - p
    return np.degrees(np.arcsin(d @ up / np.linalg.norm(d, axis=1)))


def _ref_passes(sol, days: float, mask: float) -> list[tuple[float, float]]:  # type: ignore[no-untyped-def]
    t = np.arange(0.0, days * 86400.0, 10.0)
    el = _ref_elevation(sol, t) - mask
    out = []
    rise = None
    for i in range(t.size - 1):
        if el[i] <= 0 < el[i + 1] or el[i] > 0 >= el[i + 1]:
            root = brentq(
                lambda x: float(_ref_elevation(sol, x)[0]) - mask, t[i], t[i + 1], xtol=1e-4
            )
            if el[i] <= 0:
                rise = root
            elif rise is not None:
                out.append((rise, root))
    return out


@pytest.mark.parametrize("name", ["MRO", "ODY", "TGO"])
def test_pass_times_match_an_independent_j2_integration(name: str) -> None:
    days, mask = 7.0, 10.0
    o = load_orbiter(name)
    sol = _ref_trajectory(o, days)
    ref = _ref_passes(sol, days, mask)
    # The orbits themselves agree to well under a metre after a week.
    t_s = np.linspace(0.0, days * 86400.0, 200)
    r_ref = sol(t_s)[:3].T
    r_got = orbit.propagate(o, tt_seconds(START) + t_s)
    assert float(np.max(np.linalg.norm(r_got - r_ref, axis=1))) < 1.0
    got = find_passes(name, SITE, START, START + timedelta(days=days), mask)
    got = [p for p in got if p.aos > START and p.los < START + timedelta(days=days)]
    assert len(ref) >= 10
    assert len(got) == len(ref)
    t0 = START
    d_aos = [abs((p.aos - t0).total_seconds() - a) for p, (a, _) in zip(got, ref, strict=True)]
    d_los = [abs((p.los - t0).total_seconds() - b) for p, (_, b) in zip(got, ref, strict=True)]
    d_dur = [abs(p.duration_s - (b - a)) / (b - a) for p, (a, b) in zip(got, ref, strict=True)]
    print(
        f"{name}: {len(ref)} passes, max |dr| "
        f"{float(np.max(np.linalg.norm(r_got - r_ref, axis=1))):.3g} m, "
        f"max |dAOS| {max(d_aos):.3g} s, max |dLOS| "
        f"{max(d_los):.3g} s, max |dDur|/Dur {max(d_dur):.3g}"
    )
    assert max(d_aos) < 30.0
    assert max(d_los) < 30.0
    assert max(d_dur) < 0.05
    # Much tighter in practice: the two integrations agree to milliseconds.
    assert max(d_aos + d_los) < 0.01


# --------------------------------------------------------------------------------------------
# Elements, propagation, rotation
# --------------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    a_km=st.floats(3500, 20000),
    e=st.floats(1e-4, 0.7),
    i=st.floats(1.0, 179.0),
    raan=st.floats(0, 359.9),
    argp=st.floats(0, 359.9),
    m=st.floats(0, 359.9),
)
def test_elements_state_round_trip(
    a_km: float, e: float, i: float, raan: float, argp: float, m: float
) -> None:
    r, v = state_from_elements(a_km * 1e3, e, i, raan, argp, m)
    back = elements_from_state(r, v)
    assert back["semi_major_axis_m"] == pytest.approx(a_km * 1e3, rel=1e-10)
    assert back["eccentricity"] == pytest.approx(e, abs=1e-10)
    assert back["inclination_deg"] == pytest.approx(i, abs=1e-8)

    def ang(x: float, y: float) -> float:
        return abs((x - y + 180.0) % 360.0 - 180.0)

    assert ang(back["raan_deg"], raan) < 1e-7
    assert ang(back["arg_periapsis_deg"] + back["mean_anomaly_deg"], argp + m) < 1e-6
    assert ang(back["mean_anomaly_deg"], m) < 1e-6 / e


def test_state_from_elements_matches_the_reference_conversion() -> None:
    for name in orbit.SHIPPED_ORBITERS:
        o = load_orbiter(name)
        r, v = o.state_at_epoch()
        r_ref, v_ref = _ref_state(o)
        np.testing.assert_allclose(r, r_ref, atol=1e-6)
        np.testing.assert_allclose(v, v_ref, atol=1e-9)


def test_energy_is_conserved_and_raan_drifts_at_the_j2_rate() -> None:
    o = load_orbiter("MRO")
    days = 5.0
    eph = orbit.ephemeris(o, START, START + timedelta(days=days))
    t = eph.t0_tt_s + np.linspace(0.0, days * 86400.0, 3001)
    r, v = eph.position(t), eph.velocity(t)
    rn = np.linalg.norm(r, axis=1)
    potential = -MU / rn * (1 - J2 * (RE / rn) ** 2 * 0.5 * (3 * (r[:, 2] / rn) ** 2 - 1))
    energy = 0.5 * np.sum(v * v, axis=1) + potential
    assert np.ptp(energy) / abs(energy.mean()) < 1e-10
    osc = [elements_from_state(a, b) for a, b in zip(r, v, strict=True)]
    raan = np.unwrap(np.radians([el["raan_deg"] for el in osc]))
    rate_deg_day = math.degrees(np.polyfit(t / 86400.0, raan, 1)[0])
    # The secular rate takes mean elements: the time average of the osculating ones over
    # whole orbits removes the short-period J2 terms (to first order in J2).
    a = float(np.mean([el["semi_major_axis_m"] for el in osc]))
    e = float(np.mean([el["eccentricity"] for el in osc]))
    inc = math.radians(float(np.mean([el["inclination_deg"] for el in osc])))
    p = a * (1 - e**2)
    analytic = math.degrees(-1.5 * math.sqrt(MU / a**3) * J2 * (RE / p) ** 2 * math.cos(inc))
    analytic *= 86400.0
    assert rate_deg_day == pytest.approx(analytic, rel=0.01)
    # MRO is sun-synchronous: the node follows the mean Sun, 360° per 686.98 days.
    assert rate_deg_day == pytest.approx(0.524, rel=0.02)


def test_mars_rotation_agrees_with_ilp_mars() -> None:
    assert math.degrees(float(orbit.rotation_angle_rad(0.0))) == pytest.approx(176.630, abs=1e-9)
    for t in (START, datetime(2030, 6, 1, 3, 4, 5, tzinfo=UTC), datetime(2001, 1, 1, tzinfo=UTC)):
        w = math.degrees(float(orbit.rotation_angle_rad(tt_seconds(t)))) % 360.0
        assert abs((w - mars.rotation_angle_deg(t) + 180) % 360 - 180) < 1e-7
        # Body-fixed from MCI (the equator and node of date) is R_bodyfixed_from_icrf · A^T.
        alpha, delta = mars.pole_radec_deg(t)
        A = Rotation.from_euler("ZX", [90 + alpha, 90 - delta], degrees=True).inv().as_matrix()
        R = mars.R_bodyfixed_from_icrf(t) @ A.T
        vec = np.array([1.0e6, -2.0e6, 3.0e6])
        np.testing.assert_allclose(
            orbit.mars_fixed_from_inertial(tt_seconds(t), vec), R @ vec, atol=1e-3
        )


def test_time_conversions_round_trip() -> None:
    for t in (
        START,
        datetime(2017, 1, 1, tzinfo=UTC),
        datetime(2026, 12, 13, 10, 1, 2, 345678, tzinfo=UTC),
    ):
        assert orbit.utc_datetime(tt_seconds(t)) == t
    assert tt_seconds(datetime(2000, 1, 1, 11, 58, 55, 816000, tzinfo=UTC)) == pytest.approx(0.0)


def test_propagate_accepts_times_before_the_epoch() -> None:
    o = load_orbiter("TGO")
    t = o.epoch_tt_s + np.array([-3 * 86400.0, -10.0, 0.0, 5000.0])
    r = orbit.propagate(o, t)
    assert r.shape == (4, 3)
    np.testing.assert_allclose(r[2], o.state_at_epoch()[0], atol=1e-3)
    sol = solve_ivp(
        _ref_rhs,
        (0.0, -3 * 86400.0),
        np.concatenate(_ref_state(o)),
        method="DOP853",
        rtol=1e-11,
        atol=1e-4,
    )
    np.testing.assert_allclose(r[0], sol.y[:3, -1], atol=1.0)


# --------------------------------------------------------------------------------------------
# Passes
# --------------------------------------------------------------------------------------------


def test_a_site_at_the_pole_sees_a_polar_orbiter_every_orbit() -> None:
    o = load_orbiter("MRO")
    passes = find_passes(o, (90.0, 0.0, 0.0), START, START + timedelta(days=1), 10.0)
    n_orbits = 86400.0 / o.period_s
    assert abs(len(passes) - n_orbits) <= 1.0
    gaps = np.diff([(p.t_max - START).total_seconds() for p in passes if p.t_max is not None])
    np.testing.assert_allclose(gaps, o.period_s, rtol=0.01)
    assert all(p.max_elevation_deg is not None and p.max_elevation_deg > 60 for p in passes)


def test_moving_track_equals_fixed_site_when_it_stands_still() -> None:
    end = START + timedelta(hours=12)

    def track(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        return tuple(np.full_like(t, v) for v in SITE)

    a = find_passes("ODY", SITE, START, end)
    b = find_passes("ODY", track, START, end)
    assert [p.to_dict() for p in a] == [p.to_dict() for p in b]


def test_a_drifting_track_changes_the_passes() -> None:
    end = START + timedelta(days=1)
    t0 = tt_seconds(START)

    def track(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        return (SITE[0] + 0 * t, SITE[1] + 20.0 * (t - t0) / 86400.0, SITE[2] + 0 * t)

    fixed = find_passes("TGO", SITE, START, end)
    moving = find_passes("TGO", track, START, end)
    assert [p.aos for p in fixed] != [p.aos for p in moving]
    # The first pass (balloon barely moved) is nearly the same.
    assert abs((fixed[0].aos - moving[0].aos).total_seconds()) < 60


def test_passes_respect_the_mask_and_are_sorted() -> None:
    end = START + timedelta(days=2)
    passes = find_passes(["MRO", "ODY", "TGO"], SITE, START, end, 20.0)
    assert passes == sorted(passes, key=lambda p: p.aos)
    for p in passes:
        assert p.max_elevation_deg is not None and p.max_elevation_deg >= 20.0
        assert p.aos < p.t_max < p.los  # type: ignore[operator]
        assert p.duration_s == pytest.approx((p.los - p.aos).total_seconds(), abs=1e-5)
        el_aos = orbit.elevation_deg(
            "MRO" if p.orbiter == "MRO" else p.orbiter, SITE, np.array([tt_seconds(p.aos)])
        )
        assert float(el_aos[0]) == pytest.approx(20.0, abs=1e-3)


# --------------------------------------------------------------------------------------------
# Link budget
# --------------------------------------------------------------------------------------------


def _geometry(el_deg: NDArray[np.float64], h_m: float) -> tuple[NDArray[np.float64], ...]:
    """Range and off-boresight angles for an orbiter at height h over a spherical Mars."""
    rs, ro = RE, RE + h_m
    el = np.radians(el_deg)
    rng = -rs * np.sin(el) + np.sqrt(ro**2 - (rs * np.cos(el)) ** 2)
    nadir = np.degrees(np.arcsin(rs * np.cos(el) / ro))
    return rng, 90.0 - el_deg, nadir


def test_link_rate_is_on_the_ladder_and_rises_with_elevation() -> None:
    link = LinkBudget()
    el = np.linspace(0.0, 90.0, 181)
    rate = link.rate_bps(*_geometry(el, 300e3))
    ladder = set(np.asarray(link.rates_kbps) * 1000.0) | {0.0}
    assert set(np.unique(rate)) <= ladder
    assert np.all(np.diff(rate) >= 0)
    assert rate[-1] == 2048e3
    assert rate[el >= 10.0].min() >= 8e3
    # The margin really is met at the chosen rate and not at the next rung up.
    rng, so, oo = _geometry(np.array([30.0]), 300e3)
    r = float(link.rate_bps(rng, so, oo)[0])
    need = link.required_ebn0_db + link.margin_db
    assert float(link.ebn0_db(rng, so, oo, r)[0]) >= need
    assert float(link.ebn0_db(rng, so, oo, 2 * r)[0]) < need or r == 2048e3
    # Hand computation of the free-space loss at 1000 km and 401.585625 MHz: 144.5 dB.
    fsl = 20 * math.log10(4 * math.pi * 1e6 * 401.585625e6 / 299792458.0)
    assert fsl == pytest.approx(144.52, abs=0.01)
    e1 = link.ebn0_db(1e6, 0.0, 0.0, 1e3)
    e2 = link.ebn0_db(2e6, 0.0, 0.0, 1e3)
    assert float(e1 - e2) == pytest.approx(20 * math.log10(2), abs=1e-9)


def test_pass_rate_profile_and_bytes_integral() -> None:
    passes = find_passes("MRO", SITE, START, START + timedelta(days=1))
    best = max(passes, key=lambda p: p.max_elevation_deg or 0.0)
    assert np.all((best.profile_rate_bps == 0) | (best.profile_rate_bps >= 8e3))
    assert best.profile_rate_bps.max() <= 2048e3
    # Rate at the top of the pass beats the rate at the ends.
    assert best.t_max is not None
    assert best.rate_at(best.t_max) > best.rate_at(best.aos + timedelta(seconds=1))
    # bytes = ∫ rate dt / 8, checked by a fine Riemann sum of rate_at.
    dt = 0.05
    ts = np.arange(0.0, best.duration_s, dt) + dt / 2
    integral = sum(best.rate_at(best.aos + timedelta(seconds=float(s))) for s in ts) * dt / 8
    assert best.bytes == pytest.approx(integral, rel=2e-3)
    mid = best.aos + timedelta(seconds=best.duration_s / 3)
    assert best.bytes_between(best.aos, mid) + best.bytes_between(mid, best.los) == pytest.approx(
        best.bytes_between(best.aos, best.los), rel=1e-12
    )
    assert best.bytes_between(best.los, best.los + timedelta(hours=1)) == 0.0
    # Electra-class figures: several minutes and tens to hundreds of Mbit per good pass.
    assert 300 < best.duration_s < 900
    assert 50e6 < best.bytes * 8 < 500e6


# --------------------------------------------------------------------------------------------
# Files and bad input
# --------------------------------------------------------------------------------------------


GOOD = {
    "name": "SAT",
    "epoch": "2026-12-01T00:00:00Z",
    "semi_major_axis_km": 3800.0,
    "eccentricity": 0.01,
    "inclination_deg": 60.0,
    "raan_deg": 10.0,
    "arg_periapsis_deg": 20.0,
    "mean_anomaly_deg": 30.0,
}


def _write(tmp_path: Path, doc: dict[str, object], name: str = "sat.yaml") -> Path:
    import yaml

    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return p


def test_orbiter_from_a_yaml_file(tmp_path: Path) -> None:
    o = load_orbiter(_write(tmp_path, GOOD))
    assert o.name == "SAT" and o.epoch == START
    assert load_orbiter("odyssey").name == "ODY"


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("eccentricity", 1.5),
        ("semi_major_axis_km", "far"),
        ("epoch", "2026-12-01T00:00:00"),  # naive
        ("inclination_deg", 200.0),
        ("semi_major_axis_km", 400.0),  # an altitude, not a radius
    ],
)
def test_bad_orbiter_fields_name_the_file_and_field(
    tmp_path: Path, field: str, value: object
) -> None:
    path = _write(tmp_path, {**GOOD, field: value})
    with pytest.raises(InputError) as exc:
        load_orbiter(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert field in msg or "periapsis" in msg


def test_missing_and_extra_fields(tmp_path: Path) -> None:
    doc = dict(GOOD)
    del doc["raan_deg"]
    with pytest.raises(InputError, match="raan_deg"):
        load_orbiter(_write(tmp_path, doc))
    with pytest.raises(InputError, match="colour"):
        load_orbiter(_write(tmp_path, {**GOOD, "colour": "red"}))
    with pytest.raises(InputError, match="unknown orbiter"):
        load_orbiter("NOSUCHSAT")
    (tmp_path / "bad.yaml").write_text("name: [unclosed")
    with pytest.raises(InputError, match=r"bad\.yaml"):
        load_orbiter(tmp_path / "bad.yaml")


def test_antenna_tables(tmp_path: Path) -> None:
    ant = load_antenna("electra-uhf-helix")
    assert float(ant.gain(0.0)) == 5.0
    assert float(ant.gain(5.0)) == pytest.approx(4.95)
    assert float(ant.gain(179.0)) < float(ant.gain(0.0))
    bad = _write(
        tmp_path, {"name": "x", "off_boresight_deg": [0, 10], "gain_dbi": [1, 2, 3]}, "ant.yaml"
    )
    with pytest.raises(InputError, match=r"ant\.yaml") as exc:
        load_antenna(bad)
    assert "gain_dbi" in str(exc.value)
    unsorted = _write(
        tmp_path,
        {"name": "x", "off_boresight_deg": [0, 30, 20], "gain_dbi": [1, 2, 3]},
        "ant2.yaml",
    )
    with pytest.raises(InputError, match="off_boresight_deg"):
        load_antenna(unsorted)


def test_link_budget_file_with_relative_antenna(tmp_path: Path) -> None:
    _write(tmp_path, {"name": "flat", "off_boresight_deg": [0, 180], "gain_dbi": [0, 0]}, "a.yaml")
    link = orbit.load_link_budget(
        _write(tmp_path, {"tx_power_w": 1.0, "site_antenna": "a.yaml"}, "link.yaml")
    )
    site_pattern, _ = link.patterns()
    assert site_pattern.name == "flat"
    with pytest.raises(InputError, match=r"link2.yaml.*rates_kbps"):
        orbit.load_link_budget(_write(tmp_path, {"rates_kbps": [4096]}, "link2.yaml"))


def test_bad_arguments() -> None:
    end = START + timedelta(days=1)
    with pytest.raises(InputError, match="lat_deg"):
        find_passes("MRO", (95.0, 0.0, 0.0), START, end)
    with pytest.raises(InputError, match="after start"):
        find_passes("MRO", SITE, end, START)
    with pytest.raises(InputError, match="min_elevation"):
        find_passes("MRO", SITE, START, end, 95.0)
    with pytest.raises(InputError, match="site track"):
        find_passes("MRO", lambda t: (t, t), START, end)
    with pytest.raises(InputError, match=r"lat_deg must be in \[-90, 90\], got 120"):
        find_passes("MRO", lambda t: (np.where(t > t.min(), 120.0, 0.0), 0 * t, 0 * t), START, end)
    with pytest.raises(InputError, match="timezone"):
        find_passes("MRO", SITE, datetime(2026, 12, 1), end)


def test_parse_site_reads_lat_lon_alt() -> None:
    assert orbit.parse_site("40,10,3000") == SITE
    assert orbit.parse_site(" -90, 359.5 ,-1e3") == (-90.0, 359.5, -1000.0)


@settings(max_examples=50, deadline=None)
@given(
    lat=st.floats(-90.0, 90.0),
    lon=st.floats(-720.0, 720.0),
    alt=st.floats(-1e4, 1e5),
)
def test_parse_site_round_trips_the_numbers_it_is_given(lat: float, lon: float, alt: float) -> None:
    assert orbit.parse_site(f"{lat!r},{lon!r},{alt!r}") == (lat, lon, alt)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("40,10", "site must be LAT,LON,ALT_M (three numbers), got '40,10'"),
        ("40,10,3000,1", "(three numbers)"),
        ("40,x,3000", "(three numbers)"),
        ("", "(three numbers), got ''"),
        ("95,10,0", "site latitude must be in [-90, 90] and all finite, got '95,10,0'"),
        ("nan,10,0", "and all finite"),
        ("40,inf,0", "and all finite"),
    ],
)
def test_parse_site_refuses_what_is_not_a_site(text: str, message: str) -> None:
    with pytest.raises(InputError) as info:
        orbit.parse_site(text)
    assert message in str(info.value)
    with pytest.raises(InputError, match=r"^--site "):
        orbit.parse_site(text, "--site")


# --------------------------------------------------------------------------------------------
# Scenario comms section
# --------------------------------------------------------------------------------------------


def test_comms_config_sources() -> None:
    end = START + timedelta(days=1)
    cfg = CommsConfig.model_validate({"orbiters": ["MRO", "TGO"], "min_elevation_deg": 15})
    predicted = comms_passes(cfg, SITE, START, end)
    assert [p.to_dict() for p in predicted] == [
        p.to_dict() for p in find_passes(["MRO", "TGO"], SITE, START, end, 15.0)
    ]
    periodic = CommsConfig.model_validate(
        {
            "periodic": {
                "first_aos": "2026-11-30T23:00:00Z",
                "period_s": 7200,
                "duration_s": 600,
                "rate_kbps": 256,
            }
        }
    )
    got = comms_passes(periodic, SITE, START, end)
    assert len(got) == 12
    assert got[0].aos == START + timedelta(hours=1)
    assert got[0].bytes == 600 * 256_000 // 8
    fixed = CommsConfig.model_validate(
        {
            "windows": [
                {"aos": "2026-11-30T23:55:00Z", "los": "2026-12-01T00:05:00Z", "rate_kbps": 1024}
            ]
        }
    )
    (w,) = comms_passes(fixed, SITE, START, end)
    assert w.aos == START and w.duration_s == 300.0
    assert w.bytes_between(START, START + timedelta(seconds=10)) == 10 * 1024_000 / 8
    for doc in ({}, {"orbiters": ["MRO"], "periodic": periodic.periodic.model_dump()}):  # type: ignore[union-attr]
        with pytest.raises(ValueError, match="exactly one"):
            CommsConfig.model_validate(doc)


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------


def test_cli_passes_json_matches_find_passes(capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "passes",
        "--orbiter",
        "MRO",
        "--orbiter",
        "ODY",
        "--site",
        "40,10,3000",
        "--start",
        "2026-12-01T00:00:00Z",
        "--days",
        "1",
        "--min-elevation",
        "15",
        "--json",
    ]
    assert main(argv) == 0
    doc = json.loads(capsys.readouterr().out)
    want = find_passes(["MRO", "ODY"], SITE, START, START + timedelta(days=1), 15.0)
    assert doc == [p.to_dict() for p in want]
    assert doc and {"aos", "los", "max_elevation_deg", "duration_s", "bytes"} <= set(doc[0])
    assert main(argv[:-1]) == 0  # the rich table
    assert "passes" in capsys.readouterr().out


@pytest.mark.parametrize("site", ["40,10", "40,x,3000", "100,0,0"])
def test_cli_bad_site_exits_2_with_one_line(site: str, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["passes", "--orbiter", "MRO", "--site", site, "--start", "2026-12-01T00:00:00Z"])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "--site" in err


def test_coarse_sampling_misses_no_pass_even_a_grazing_one() -> None:
    end = START + timedelta(days=2)
    fine = find_passes(["MRO", "ODY", "TGO"], SITE, START, end, 10.0, step_s=2.0)
    coarse = find_passes(["MRO", "ODY", "TGO"], SITE, START, end, 10.0, step_s=120.0)
    assert len(coarse) == len(fine)
    for p, q in zip(coarse, fine, strict=True):
        assert abs((p.aos - q.aos).total_seconds()) < 0.01
        assert abs((p.los - q.los).total_seconds()) < 0.01
    # A mask just under one pass's peak leaves a pass of a few seconds, far shorter than step_s.
    low = min(fine, key=lambda p: p.max_elevation_deg or 90.0)
    assert low.max_elevation_deg is not None and low.t_max is not None
    mask = low.max_elevation_deg - 0.01
    window = (low.t_max - timedelta(minutes=30), low.t_max + timedelta(minutes=30))
    (graze,) = [
        p
        for p in find_passes(low.orbiter, SITE, *window, mask, step_s=30.0)
        if abs((p.t_max - low.t_max).total_seconds()) < 60  # type: ignore[operator]
    ]
    assert 0 < graze.duration_s < 30.0
    assert graze.max_elevation_deg == pytest.approx(low.max_elevation_deg, abs=1e-4)


def test_an_eccentric_orbit_matches_dop853() -> None:
    o = Orbiter.model_validate(
        {**GOOD, "semi_major_axis_km": 8000.0, "eccentricity": 0.5, "epoch": START}
    )
    t_s = np.linspace(0.0, 86400.0, 100)
    ref = (
        solve_ivp(
            _ref_rhs,
            (0.0, 86400.0),
            np.concatenate(_ref_state(o)),
            method="DOP853",
            rtol=1e-12,
            atol=1e-5,
            dense_output=True,
        )
        .sol(t_s)[:3]
        .T
    )
    got = orbit.propagate(o, tt_seconds(START) + t_s)
    assert float(np.max(np.linalg.norm(got - ref, axis=1))) < 1.0


def test_predictions_do_not_depend_on_what_was_predicted_before() -> None:
    """The checkpoint cache: the same span gives the same passes, whatever came first."""
    from datetime import UTC, datetime, timedelta

    from ilp import orbit

    start = datetime(2027, 1, 10, tzinfo=UTC)
    orbit._CHECKPOINTS.clear()
    cold = orbit.find_passes("MRO", (30.0, 10.0, 2000.0), start, start + timedelta(hours=6))
    orbit.find_passes(
        "MRO", (30.0, 10.0, 2000.0), start + timedelta(days=3), start + timedelta(days=4)
    )
    warm = orbit.find_passes("MRO", (30.0, 10.0, 2000.0), start, start + timedelta(hours=6))
    assert [(p.aos, p.los, p.bytes) for p in cold] == [(p.aos, p.los, p.bytes) for p in warm]
