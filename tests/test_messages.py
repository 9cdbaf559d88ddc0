"""The message protocol: every kind round-trips; bad versions, kinds and fields are refused
with one line naming the field."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime, timedelta
from typing import Any, get_args

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from _message_samples import EPOCH, R_NADIR, ROS_YAML, covariance6, pose, samples, thumbnail_png
from ilp import messages as m
from ilp.errors import InputError


def _by_kind() -> dict[str, m.Message]:
    return {msg.kind: msg for msg in samples()}


def _json(msg: m.Message) -> dict[str, Any]:
    out: dict[str, Any] = json.loads(m.encode(msg))
    return out


def _refused(obj: dict[str, Any] | bytes) -> str:
    data = obj if isinstance(obj, bytes) else json.dumps(obj).encode()
    with pytest.raises(m.MessageError) as info:
        m.decode(data)
    text = str(info.value)
    assert "\n" not in text and "Traceback" not in text
    return text


# ---------------------------------------------------------------------- the set of kinds


def test_the_samples_cover_every_kind() -> None:
    kinds = [msg.kind for msg in samples()]
    assert len(kinds) == len(set(kinds))
    assert set(kinds) == set(m.MESSAGE_TYPES)
    assert m.TELEMETRY_KINDS | m.COMMAND_KINDS | m.SIMULATOR_KINDS == set(m.MESSAGE_TYPES)
    assert not m.TELEMETRY_KINDS & m.COMMAND_KINDS
    assert m.SIMULATOR_KINDS == {"truth_pose"}
    assert set(get_args(m.CommandKind)) == m.COMMAND_KINDS


def test_every_message_carries_the_envelope() -> None:
    for msg in samples():
        data = _json(msg)
        assert list(data)[:4] == ["kind", "version", "seq", "t_s"]
        assert data["version"] == m.MESSAGES_VERSION == 1
        assert isinstance(msg, m.Envelope)
        if msg.kind in m.COMMAND_KINDS:
            assert isinstance(msg, m.CommandBase) and "command_id" in data


# ---------------------------------------------------------------------- round trips


@pytest.mark.parametrize("kind", sorted(m.MESSAGE_TYPES))
def test_every_kind_round_trips(kind: str) -> None:
    msg = _by_kind()[kind]
    data = m.encode(msg)
    back = m.decode(data)
    assert type(back) is type(msg)
    assert back == msg
    assert m.encode(back) == data
    # Text in, the same message out.
    assert m.decode(data.decode("utf-8")) == msg


def test_the_encoding_is_plain_json() -> None:
    th = _json(_by_kind()["frame_acquired"])["thumbnail"]
    import base64

    assert base64.b64decode(th["data"], validate=True) == thumbnail_png().data
    passes = _json(_by_kind()["pass_start"])
    assert passes["aos_utc"] == "2026-12-13T12:00:00Z"
    # A time given in another zone is the same instant, in UTC.
    later = _by_kind()["pass_start"].model_copy()
    zoned = m.PassStarted.model_validate(
        {**later.model_dump(), "aos_utc": "2026-12-13T13:00:00+01:00"}
    )
    assert zoned.aos_utc == EPOCH + timedelta(hours=2)
    assert zoned.aos_utc.tzinfo == UTC


@given(
    x=st.floats(-1e6, 1e6),
    y=st.floats(-1e6, 1e6),
    z=st.floats(-1e4, 1e5),
    q=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(
        lambda v: np.linalg.norm(v) > 0.1
    ),
    seq=st.integers(0, 2**40),
    t_s=st.floats(-1e6, 1e7),
)
def test_poses_round_trip_exactly(
    x: float, y: float, z: float, q: list[float], seq: int, t_s: float
) -> None:
    r = m.matrix_from_quaternion(q)
    p = m.CameraPose.from_rotation(r, [x, y, z])
    msg = m.PoseFused(seq=seq, t_s=t_s, frame=3, pose=p, covariance=covariance6(), fixes=0)
    assert m.decode(m.encode(msg)) == msg
    np.testing.assert_allclose(p.R_world_from_cam(), r, atol=1e-12)


# ---------------------------------------------------------------------- refusals


def test_another_version_is_refused() -> None:
    data = _json(_by_kind()["pose_fused"])
    for version in (2, 0, "1", True):
        text = _refused({**data, "version": version})
        assert text.startswith("pose_fused: version: message version")
        assert "is not 1" in text
    del data["version"]
    assert _refused(data) == "pose_fused: version: required field is missing"
    with pytest.raises(ValidationError, match="version"):
        m.StartCommand(seq=0, t_s=0.0, command_id=1, version=2)


def test_an_unknown_kind_is_refused() -> None:
    data = _json(_by_kind()["start"])
    text = _refused({**data, "kind": "selfie"})
    assert text.startswith("kind: unknown message kind 'selfie' (known: absolute_fix, ack,")
    assert _refused({k: v for k, v in data.items() if k != "kind"}) == (
        "kind: required field is missing"
    )
    assert _refused({**data, "kind": 3}) == "kind: expected a string, got 3"


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (b"\xff\xfe{", "not UTF-8 text"),
        (b'{"kind": "start",', "not JSON: Expecting property name"),
        (b"[1, 2]", "expected a JSON object, got list"),
        (b"", "not JSON"),
    ],
)
def test_what_is_not_a_message_is_refused(data: bytes, words: str) -> None:
    assert words in _refused(data)


def test_an_oversized_message_is_refused() -> None:
    text = _refused(b" " * (m.MAX_MESSAGE_BYTES + 1))
    assert "more than" in text


def test_a_missing_field_is_named() -> None:
    data = _json(_by_kind()["frame_acquired"])
    del data["height_m"]
    assert _refused(data) == "frame_acquired: height_m: required field is missing"
    del data["thumbnail"]["rows"]
    text = _refused(data)
    assert "thumbnail.rows: required field is missing" in text
    assert "height_m: required field is missing" in text


@pytest.mark.parametrize(
    ("field", "value", "words"),
    [
        ("t_s", "soon", "frame_acquired: t_s: Input should be a valid number (got 'soon')"),
        ("frame", 1.5, "frame_acquired: frame: Input should be a valid integer (got 1.5)"),
        ("frame", "3", "frame_acquired: frame: Input should be a valid integer (got '3')"),
        ("frame", -1, "frame_acquired: frame: Input should be greater than or equal to 0"),
        ("seq", None, "frame_acquired: seq: Input should be a valid integer (got None)"),
        ("cycle_s", 0.0, "frame_acquired: cycle_s: Input should be greater than 0"),
        ("height_m", [1.0], "frame_acquired: height_m: Input should be a valid number"),
        ("colour", "red", "frame_acquired: colour: unknown field"),
    ],
)
def test_an_ill_typed_field_is_named(field: str, value: object, words: str) -> None:
    data = _json(_by_kind()["frame_acquired"])
    data[field] = value
    assert _refused(data).startswith(words)


def test_non_finite_numbers_are_refused() -> None:
    data = m.encode(_by_kind()["time_budget"]).replace(b'"onboard_s":12.5', b'"onboard_s":NaN')
    assert "time_budget: onboard_s: Input should be a finite number" in _refused(data)
    with pytest.raises(ValidationError, match="finite"):
        m.TimeBudget(seq=0, t_s=math.inf, frame=0, cycle_s=1.0, onboard_s=0.0, overran=False)


def test_nested_fields_are_named_with_their_path() -> None:
    data = _json(_by_kind()["comms_windows"])
    window = data["function"]["windows"][0]
    window["los_utc"] = "2026-12-13T11:00:00Z"
    assert (
        _refused(data) == "comms_windows: function.fixed.windows.0.los_utc: must be after aos_utc"
    )
    data["function"] = {"rule": "weekly"}
    assert "comms_windows: function: Input tag 'weekly'" in _refused(data)
    data = _json(_by_kind()["frame_acquired"])
    data["thumbnail"]["data"] = "not base64!"
    assert _refused(data).startswith("frame_acquired: thumbnail.data: not standard base64")


# ---------------------------------------------------------------------- covariances


def _with_covariance(c: Any) -> dict[str, Any]:
    data = _json(_by_kind()["pose_fused"])
    data["covariance"] = c
    return data


def test_an_asymmetric_covariance_is_refused() -> None:
    c = np.array(covariance6())
    c[0, 1] += 0.5
    text = _refused(_with_covariance(c.tolist()))
    assert text.startswith("pose_fused: covariance: not symmetric: [0][1] is")


def test_a_covariance_not_positive_semi_definite_is_refused() -> None:
    c = np.diag([4.0, 4.0, 1.0, 1e-6, 1e-6, -1e-6])
    text = _refused(_with_covariance(c.tolist()))
    assert text == (
        "pose_fused: covariance: not positive semi-definite: smallest eigenvalue -1e-06"
    )
    cov2 = _json(_by_kind()["absolute_fix"])
    cov2["covariance_xy_m2"] = [[1.0, 2.0], [2.0, 1.0]]
    assert "covariance_xy_m2: not positive semi-definite" in _refused(cov2)


def test_a_covariance_of_the_wrong_shape_is_refused() -> None:
    c = np.eye(6).tolist()
    assert "covariance: Tuple should have at most 6 items" in _refused(_with_covariance([*c, c[0]]))
    c[2] = c[2][:5]
    assert "covariance.2.5: required field is missing" in _refused(_with_covariance(c))


def test_a_singular_covariance_is_accepted() -> None:
    # Semi-definite: an unobserved direction has zero variance.
    c = np.diag([4.0, 4.0, 0.0, 1e-6, 1e-6, 0.0])
    back = m.decode(json.dumps(_with_covariance(c.tolist())).encode())
    assert isinstance(back, m.PoseFused)
    np.testing.assert_array_equal(np.array(back.covariance), c)


# ---------------------------------------------------------------------- rotations


def test_quaternions_are_unit_and_scalar_first() -> None:
    assert m.quaternion_from_matrix(np.eye(3)) == (1.0, 0.0, 0.0, 0.0)
    assert m.quaternion_from_matrix(R_NADIR) == (0.0, 1.0, 0.0, 0.0)
    data = _json(_by_kind()["truth_pose"])
    data["pose"]["q_world_from_cam_wxyz"] = [1.0, 0.1, 0.0, 0.0]
    text = _refused(data)
    assert text.startswith("truth_pose: pose.q_world_from_cam_wxyz: not a unit quaternion")


@given(st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4))
def test_quaternion_and_matrix_are_inverse(q: list[float]) -> None:
    if np.linalg.norm(q) < 0.1:
        return
    r = m.matrix_from_quaternion(q)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)
    back = np.array(m.quaternion_from_matrix(r))
    u = np.asarray(q) / np.linalg.norm(q)
    assert back[0] >= 0.0
    # q and -q are the same rotation.
    assert min(np.max(np.abs(back - u)), np.max(np.abs(back + u))) < 1e-9


def test_a_pose_needs_a_rotation() -> None:
    with pytest.raises(InputError, match="rotation matrix"):
        m.CameraPose.from_rotation(np.diag([1.0, 1.0, -1.0]), [0, 0, 0])
    with pytest.raises(InputError, match="3x3"):
        m.quaternion_from_matrix(np.eye(2))
    with pytest.raises(InputError, match="p_cam_in_world"):
        m.CameraPose.from_rotation(np.eye(3), [0.0, math.nan, 0.0])
    with pytest.raises(InputError, match="not all zero"):
        m.matrix_from_quaternion([0, 0, 0, 0])


# ---------------------------------------------------------------------- the models' rules


def test_messages_are_frozen_and_closed() -> None:
    msg = _by_kind()["start"]
    with pytest.raises(ValidationError, match="frozen"):
        msg.seq = 3  # type: ignore[misc]
    with pytest.raises(ValidationError, match="Extra inputs"):
        m.StartCommand(seq=0, t_s=0.0, command_id=1, colour="red")  # type: ignore[call-arg]


def test_a_lost_frame_has_no_pose() -> None:
    base = {"seq": 0, "t_s": 1.0, "frame": 2}
    assert m.PoseRelative(**base, method="lost", pose=None).pose is None
    with pytest.raises(ValidationError, match="lost exactly when"):
        m.PoseRelative(**base, method="lost", pose=pose())
    with pytest.raises(ValidationError, match="lost exactly when"):
        m.PoseRelative(**base, method="resection", pose=None)


def test_a_fix_is_accepted_with_a_position_or_refused_with_a_reason() -> None:
    data = _json(_by_kind()["absolute_fix"])
    refused = {
        **data,
        "accepted": False,
        "reason": "too little overlap",
        "xy_m": None,
        "covariance_xy_m2": None,
        "alt_m": None,
        "sigma_z_m": None,
    }
    msg = m.decode(json.dumps(refused).encode())
    assert isinstance(msg, m.AbsoluteFixAttempt) and msg.reason == "too little overlap"
    assert _refused({**refused, "reason": None}) == (
        "absolute_fix: reason: a refused fix needs its reason"
    )
    assert _refused({**refused, "xy_m": [1.0, 2.0]}) == (
        "absolute_fix: xy_m: a refused fix has no position"
    )
    assert (
        _refused({**data, "reason": "but"}) == "absolute_fix: reason: an accepted fix has no reason"
    )
    assert "xy_m: an accepted fix needs" in _refused({**data, "covariance_xy_m2": None})
    assert "alt_m and sigma_z_m come together" in _refused({**data, "sigma_z_m": None})


def test_acks_answer_command_kinds() -> None:
    base = {"seq": 0, "t_s": 0.0, "command_id": 9}
    assert m.Ack(**base, command_kind="route", accepted=False, reason="no thrusters").reason
    with pytest.raises(ValidationError, match="needs its reason"):
        m.Ack(**base, command_kind="route", accepted=False)
    with pytest.raises(ValidationError, match="has no reason"):
        m.Ack(**base, command_kind="route", accepted=True, reason="yes")
    with pytest.raises(ValidationError, match="command_kind"):
        m.Ack(**base, command_kind="pose_fused", accepted=True)  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="less than 4294967296"):
        m.StartCommand(seq=0, t_s=0.0, command_id=2**32)


def test_a_thumbnail_is_what_it_says() -> None:
    th = thumbnail_png()
    with pytest.raises(ValidationError, match="jpeg signature"):
        m.Thumbnail.model_validate({**th.model_dump(), "format": "jpeg"})
    with pytest.raises(ValidationError, match="below dn_low"):
        m.Thumbnail.model_validate({**th.model_dump(), "dn_low": 1000.0})
    with pytest.raises(ValidationError, match="more than"):
        m.Thumbnail.model_validate({**th.model_dump(), "data": th.data + bytes(1 << 20)})


def test_tiles_stores_passes_and_products_are_consistent() -> None:
    tile = _json(_by_kind()["dem_tile_updated"])
    assert "an added tile needs bounds_m" in _refused({**tile, "bounds_m": None})
    assert "a skipped pair needs its reason" in _refused({**tile, "added": False})
    assert "filled_cells: more than valid_cells" in _refused({**tile, "filled_cells": 10**6})
    assert "height_max_m: below" in _refused({**tile, "height_max_m": -2000.0})
    assert "x_min <= x_max" in _refused({**tile, "bounds_m": [1.0, 0.0, 0.0, 1.0]})
    store = _json(_by_kind()["store_occupancy"])
    assert "products: fewer than" in _refused({**store, "raw_products": 9})
    start = _json(_by_kind()["pass_start"])
    assert "planned_bytes: more than predicted_bytes" in _refused({**start, "planned_bytes": 10**8})
    assert "los_utc: before aos_utc" in _refused({**start, "los_utc": "2026-12-13T11:00:00Z"})
    got = _json(_by_kind()["product_received"])
    msg = m.decode(json.dumps(got).encode())
    assert isinstance(msg, m.ProductReceived) and msg.complete
    assert "verified_bytes: more than" in _refused({**got, "received_bytes": 10})
    assert "verified_sha256: given exactly" in _refused({**got, "verified_sha256": None})
    part = {**got, "verified_bytes": 0, "verified_sha256": None, "received_bytes": 10}
    partial = m.decode(json.dumps(part).encode())
    assert isinstance(partial, m.ProductReceived) and not partial.complete
    fault = _json(_by_kind()["fault"])
    assert "code: String should match pattern" in _refused({**fault, "code": "Tracking Lost"})


def test_a_camera_model_says_its_format() -> None:
    base = {"seq": 0, "t_s": 0.0, "command_id": 1}
    opencv = "%YAML:1.0\n---\nimage_width: 256\n"
    assert m.CameraModelUplink(**base, format="opencv", yaml_text=opencv).format == "opencv"
    with pytest.raises(ValidationError, match="reads as 'opencv'"):
        m.CameraModelUplink(**base, format="ros_camera_info", yaml_text=opencv)
    with pytest.raises(ValidationError, match="reads as 'ros_camera_info'"):
        m.CameraModelUplink(**base, format="opencv", yaml_text=ROS_YAML)
    with pytest.raises(ValidationError, match="at most 65536"):
        m.CameraModelUplink(**base, format="ros_camera_info", yaml_text="x" * 65537)


def test_a_terrain_reference_names_a_file_and_its_checksum() -> None:
    data = _json(_by_kind()["terrain_reference"])
    assert "file_name: String should match" in _refused({**data, "file_name": "../etc/passwd"})
    assert "sha256: String should match" in _refused({**data, "sha256": "A" * 64})
    assert "size_bytes: Input should be greater than 0" in _refused({**data, "size_bytes": 0})


def test_a_route_is_in_one_frame() -> None:
    base = {"seq": 0, "t_s": 0.0, "command_id": 1}
    assert m.RouteUplink(**base, waypoints_xy_m=((0.0, 0.0), (500.0, 20.0))).waypoints_xy_m
    with pytest.raises(ValidationError, match="exactly one"):
        m.RouteUplink(**base)
    with pytest.raises(ValidationError, match="exactly one"):
        m.RouteUplink(**base, waypoints_xy_m=((0.0, 0.0),), waypoints_lat_lon_deg=((0.0, 0.0),))
    with pytest.raises(ValidationError, match=r"latitude 95\.0"):
        m.RouteUplink(**base, waypoints_lat_lon_deg=((95.0, 0.0),))
    with pytest.raises(ValidationError, match="at least 1"):
        m.RouteUplink(**base, waypoints_xy_m=())


def test_the_forecast_is_a_speed_and_a_direction() -> None:
    base = {"seq": 0, "t_s": 0.0, "command_id": 1}
    assert m.TrajectoryForecastUplink(**base, nominal_speed_mps=0.02).toward_deg is None
    with pytest.raises(ValidationError, match="greater than 0"):
        m.TrajectoryForecastUplink(**base, nominal_speed_mps=0.0)
    with pytest.raises(ValidationError, match="less than 360"):
        m.TrajectoryForecastUplink(**base, nominal_speed_mps=5.0, toward_deg=360.0)


def test_the_comms_window_function_is_the_scenario_comms_section() -> None:
    from ilp import orbit

    base = {"seq": 0, "t_s": 0.0, "command_id": 1}
    aos = datetime(2026, 12, 13, 12, tzinfo=UTC)
    fixed = m.CommsWindowsUplink(
        **base,
        function=m.FixedWindowsRule(
            windows=(m.CommsWindow(aos_utc=aos, los_utc=aos + timedelta(minutes=8), rate_kbps=8),)
        ),
    )
    want = orbit.CommsConfig(
        windows=[orbit.FixedWindow(aos=aos, los=aos + timedelta(minutes=8), rate_kbps=8)]
    )
    assert fixed.comms_config() == want
    periodic = m.CommsWindowsUplink(
        **base,
        function=m.PeriodicWindowsRule(
            first_aos_utc=aos, period_s=7200.0, duration_s=600.0, rate_kbps=128
        ),
    )
    config = periodic.comms_config()
    assert config.periodic == orbit.PeriodicWindows(
        first_aos=aos, period_s=7200.0, duration_s=600.0, rate_kbps=128
    )
    passes = orbit.comms_passes(config, (0.0, 0.0, 0.0), aos, aos + timedelta(hours=5))
    assert [p.duration_s for p in passes] == [600.0, 600.0, 600.0]
    predicted = m.CommsWindowsUplink(
        **base, function=m.PredictedPassesRule(orbiters=("MRO", "TGO"), min_elevation_deg=15.0)
    )
    assert predicted.comms_config() == orbit.CommsConfig(
        orbiters=["MRO", "TGO"], min_elevation_deg=15.0
    )
    with pytest.raises(ValidationError, match="duration_s: must not exceed"):
        m.PeriodicWindowsRule(first_aos_utc=aos, period_s=60.0, duration_s=61.0, rate_kbps=8)
    with pytest.raises(ValidationError, match="String should match pattern"):
        m.PredictedPassesRule(orbiters=("orbiters/mro.yaml",))
    with pytest.raises(ValidationError, match="timezone"):
        m.CommsWindow(aos_utc=datetime(2026, 12, 13), los_utc=datetime(2026, 12, 14), rate_kbps=8)


# ---------------------------------------------------------------------- encode, schemas, publish


def test_only_messages_are_encoded() -> None:
    with pytest.raises(m.MessageError, match="not an ILP message: dict"):
        m.encode({"kind": "start"})  # type: ignore[arg-type]
    with pytest.raises(m.MessageError, match="not an ILP message: CameraPose"):
        m.encode(pose())  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", sorted(m.MESSAGE_TYPES))
def test_every_kind_has_a_json_schema(kind: str) -> None:
    schema = m.message_json_schema(kind)
    json.dumps(schema)
    assert schema["type"] == "object" and schema["additionalProperties"] is False
    assert {"kind", "version", "seq", "t_s"} <= set(schema["required"])
    assert schema["properties"]["kind"]["const"] == kind
    assert set(_json(_by_kind()[kind])) <= set(schema["properties"])
    with pytest.raises(m.MessageError, match="unknown message kind"):
        m.message_json_schema("selfie")


def test_bytes_are_base64_in_the_schema() -> None:
    schema = m.message_json_schema("frame_acquired")
    data = schema["$defs"]["Thumbnail"]["properties"]["data"]
    assert data["type"] == "string" and data["contentEncoding"] == "base64"


class _Log:
    def __init__(self) -> None:
        self.got: list[m.Message] = []

    def publish(self, message: m.Message) -> None:
        self.got.append(message)


def test_broadcast_publishes_to_each_in_order() -> None:
    a, b = _Log(), _Log()
    both = m.Broadcast(a, b)
    assert isinstance(both, m.Publisher) and isinstance(a, m.Publisher)
    for msg in samples():
        both.publish(msg)
    assert a.got == b.got == samples()
    with pytest.raises(InputError, match="not a publisher"):
        m.Broadcast(a, object())  # type: ignore[arg-type]


def test_tracked_points_are_bounded_and_finite() -> None:
    data = _json(_by_kind()["pose_relative"])
    data["tracked_px"] = [[1.0, 2.0]] * (m.MAX_TRACKED_POINTS + 1)
    assert "tracked_px: Tuple should have at most 400 items" in _refused(data)
    data["tracked_px"] = [[1.0]]
    assert _refused(data) == "pose_relative: tracked_px.0.1: required field is missing"
    text = m.encode(_by_kind()["pose_relative"]).replace(b"[12.5,40.0]", b"[12.5,NaN]")
    assert "tracked_px.0.1: Input should be a finite number" in _refused(text)
