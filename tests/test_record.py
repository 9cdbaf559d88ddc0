"""The flight record: an MCAP file Foxglove reads as it is, and that replays into the messages."""

from __future__ import annotations

import base64
import json
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from _message_samples import EPOCH, pose, samples, thumbnail_png
from ilp import messages as m
from ilp.errors import InputError
from ilp.messages.foxglove import FOXGLOVE_SCHEMAS, TOPICS, FoxgloveView, log_time_ns
from ilp.record import (
    FLIGHT_METADATA,
    ILP_TOPIC_PREFIX,
    FlightRecord,
    FlightRecorder,
    RecordError,
    ilp_topic,
    read_record,
)


def _frames(n: int, t0: float = 0.0, cycle_s: float = 40.0, seq0: int = 0) -> list[m.Message]:
    """``n`` frames: each acquired, localised and fused (3 messages a frame)."""
    out: list[m.Message] = []
    for k in range(n):
        t = t0 + cycle_s * k
        seq = seq0 + 3 * k
        out += [
            m.FrameAcquired(
                seq=seq, t_s=t, frame=k, altimeter_range_m=2000.0, height_m=2000.0,
                cycle_s=cycle_s, next_trigger_s=t + cycle_s, image_rows=128, image_cols=96,
                thumbnail=thumbnail_png(),
            ),
            m.PoseRelative(seq=seq + 1, t_s=t, frame=k, method="resection",
                           pose=pose(400.0 * k, 10.0 * k)),
            m.PoseFused(seq=seq + 2, t_s=t, frame=k, pose=pose(400.0 * k + 1.0, 10.0 * k),
                        covariance=tuple(tuple(float(v) for v in r) for r in np.eye(6)), fixes=0),
        ]  # fmt: skip
    return out


def _write(path: Path, msgs: list[m.Message], **kw: Any) -> FlightRecorder:
    with FlightRecorder(path, EPOCH, **kw) as rec:
        for msg in msgs:
            rec.publish(msg)
    return rec


def _mcap(path: Path) -> list[tuple[str, str, str, int, bytes]]:
    """(topic, schema name, message encoding, log time, data) of every message, by mcap's
    own reader (CRCs checked)."""
    with path.open("rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [
            (c.topic, s.name if s else "", c.message_encoding, msg.log_time, msg.data)
            for s, c, msg in reader.iter_messages(log_time_order=False)
        ]


def _conforms(value: Any, schema: dict[str, Any], where: str = "") -> None:
    """The structural part of a JSON schema: types, required and known properties."""
    kind = schema.get("type")
    if kind == "object":
        assert isinstance(value, dict), where
        assert set(schema.get("required", ())) <= set(value), where
        assert set(value) <= set(schema["properties"]), where
        for k, v in value.items():
            _conforms(v, schema["properties"][k], f"{where}.{k}")
    elif kind == "array":
        assert isinstance(value, list), where
        for i, v in enumerate(value):
            _conforms(v, schema["items"], f"{where}[{i}]")
    elif kind == "number":
        assert isinstance(value, int | float) and not isinstance(value, bool), where
    elif kind == "integer":
        assert isinstance(value, int) and not isinstance(value, bool), where
        assert value >= schema.get("minimum", value), where
        assert value <= schema.get("maximum", value), where
    elif kind == "string":
        assert isinstance(value, str), where
        if schema.get("contentEncoding") == "base64":
            base64.b64decode(value, validate=True)
    elif "oneOf" in schema:
        assert value in [o["const"] for o in schema["oneOf"]], where


# ---------------------------------------------------------------------- what is written


def test_the_record_holds_every_kind_and_replays_it(tmp_path: Path) -> None:
    msgs = samples() + _frames(3, t0=100.0, seq0=100)
    path = tmp_path / "flight.mcap"
    rec = _write(path, msgs)
    assert rec.closed
    back = list(read_record(path))
    assert back == msgs
    assert [type(a) for a in back] == [type(b) for b in msgs]
    with FlightRecord(path) as record:
        assert record.complete
        assert record.epoch_utc == EPOCH
        assert record.metadata["messages_version"] == "1"
        assert record.metadata["frame_id"] == "flight_plane"


def test_mcap_reads_the_topics_schemas_and_counts(tmp_path: Path) -> None:
    msgs = samples() + _frames(3, t0=100.0, seq0=100)
    path = tmp_path / "flight.mcap"
    _write(path, msgs)
    got = _mcap(path)
    topics: dict[str, tuple[str, int]] = {}
    for topic, schema, encoding, _, _ in got:
        assert encoding == "json"
        name, count = topics.get(topic, (schema, 0))
        assert name == schema
        topics[topic] = (schema, count + 1)
    for kind, model in m.MESSAGE_TYPES.items():
        n = sum(msg.kind == kind for msg in msgs)
        assert topics[ilp_topic(kind)] == (f"ilp.{model.__name__}", n)
    frames = 1 + 3  # the samples' frame and the three
    assert topics["/camera/thumbnail"] == ("foxglove.CompressedImage", frames)
    assert topics["/pose/relative"] == ("foxglove.PoseInFrame", frames)
    assert topics["/pose/fused"] == ("foxglove.PoseInFrame", frames)
    assert topics["/truth/pose"] == ("foxglove.PoseInFrame", 1)
    assert topics["/track/relative"] == ("foxglove.PosesInFrame", frames)
    assert topics["/track/fused"] == ("foxglove.PosesInFrame", frames)
    assert topics["/truth/track"] == ("foxglove.PosesInFrame", 1)
    assert topics["/log"] == ("foxglove.Log", 1)
    # Before the first fused pose the relative one places the camera, then the fused ones.
    assert topics["/tf"] == ("foxglove.FrameTransform", 1 + frames)
    assert set(topics) == set(TOPICS) | {ilp_topic(k) for k in m.MESSAGE_TYPES}
    with FlightRecord(path) as record:
        summary = record.channels()
    assert {t: (c.schema_name, c.message_count) for t, c in summary.items()} == topics


def test_the_schemas_are_json_schemas_the_messages_follow(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write(path, samples() + _frames(2, t0=100.0, seq0=100))
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = {s.name: s for s in summary.schemas.values()}
    for name, schema in schemas.items():
        assert schema.encoding == "jsonschema"
        doc = json.loads(schema.data)
        if name.startswith("foxglove."):
            assert doc == FOXGLOVE_SCHEMAS[name] and doc["title"] == name
        else:
            kind = doc["properties"]["kind"]["const"]
            assert doc == json.loads(json.dumps(m.message_json_schema(kind)))
    for topic, schema, _, _, data in _mcap(path):
        if not topic.startswith(ILP_TOPIC_PREFIX):
            _conforms(json.loads(data), json.loads(schemas[schema].data), topic)


def test_the_image_is_the_thumbnail(tmp_path: Path) -> None:
    msgs = _frames(2)
    path = tmp_path / "flight.mcap"
    _write(path, msgs)
    images = [
        (t, json.loads(d)) for topic, _, _, t, d in _mcap(path) if topic == "/camera/thumbnail"
    ]
    assert len(images) == 2
    for (t, image), msg in zip(images, msgs[::3], strict=True):
        assert isinstance(msg, m.FrameAcquired)
        assert t == log_time_ns(EPOCH, msg.t_s)
        ns = image["timestamp"]["sec"] * 10**9 + image["timestamp"]["nsec"]
        assert ns == t
        assert datetime.fromtimestamp(image["timestamp"]["sec"], EPOCH.tzinfo) == EPOCH + timedelta(
            seconds=msg.t_s
        )
        assert image["frame_id"] == "camera" and image["format"] == "png"
        data = base64.b64decode(image["data"])
        assert data == msg.thumbnail.data
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert decoded.shape == (msg.thumbnail.rows, msg.thumbnail.cols)


def test_the_poses_are_those_written(tmp_path: Path) -> None:
    msgs = _frames(4)
    path = tmp_path / "flight.mcap"
    _write(path, msgs)
    with FlightRecord(path) as record:
        for topic, kind in (("/pose/relative", "pose_relative"), ("/pose/fused", "pose_fused")):
            written = [msg.pose for msg in msgs if msg.kind == kind]  # type: ignore[attr-defined]
            got = list(record.foxglove_messages(topic))
            assert len(got) == len(written)
            for (_, fox), p in zip(got, written, strict=True):
                assert fox["frame_id"] == "flight_plane"
                pos, q = fox["pose"]["position"], fox["pose"]["orientation"]
                assert (pos["x"], pos["y"], pos["z"]) == p.p_cam_in_world_m
                assert (q["w"], q["x"], q["y"], q["z"]) == p.q_world_from_cam_wxyz
        (_, track), *_ = list(record.foxglove_messages("/track/fused"))[-1:]
        fused = [msg.pose for msg in msgs if isinstance(msg, m.PoseFused)]
        assert len(track["poses"]) == len(fused)
        for tp, p in zip(track["poses"], fused, strict=True):
            xyz = [tp["position"][k] for k in "xyz"]
            np.testing.assert_allclose(xyz, p.p_cam_in_world_m, atol=5e-4)
        transforms = [fox for _, fox in record.foxglove_messages("/tf")]
    assert all(
        (tf["parent_frame_id"], tf["child_frame_id"]) == ("flight_plane", "camera")
        for tf in transforms
    )
    # The relative pose of frame 0 first, then each frame's fused pose.
    assert transforms[0]["translation"]["x"] == msgs[1].pose.p_cam_in_world_m[0]  # type: ignore[attr-defined]
    assert [tf["translation"]["x"] for tf in transforms[1:]] == [400.0 * k + 1.0 for k in range(4)]


def test_faults_are_log_lines(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    fault = m.Fault(seq=0, t_s=5.0, code="cycle_overrun", severity="error", message="late", frame=2)
    _write(path, [fault])
    with FlightRecord(path) as record:
        [(t, log)] = list(record.foxglove_messages("/log"))
    assert t == log_time_ns(EPOCH, 5.0)
    assert log["level"] == 4 and log["message"] == "cycle_overrun (frame 2): late"


# ---------------------------------------------------------------------- tracks


def test_tracks_are_thinned_and_finished(tmp_path: Path) -> None:
    view = FoxgloveView(EPOCH, track_every=4, track_max_poses=5)
    tracks = []
    for msg in _frames(10):
        tracks += [f for f in view.convert(msg) if f.topic == "/track/relative"]
    # The first pose, then every fourth.
    assert [len(t.payload["poses"]) for t in tracks] == [1, 5, 5]
    last = view.finish()
    assert [f.topic for f in last] == ["/track/relative", "/track/fused"]
    poses = last[0].payload["poses"]
    assert len(poses) == 5
    xs = [p["position"]["x"] for p in poses]
    assert xs[0] == 0.0 and xs[-1] == 400.0 * 9  # the first and the last kept
    assert last[0].log_time_ns == log_time_ns(EPOCH, 9 * 40.0)
    assert view.finish() == []
    with pytest.raises(InputError, match="track_every"):
        FoxgloveView(EPOCH, track_every=0)
    with pytest.raises(InputError, match="track_max_poses"):
        FoxgloveView(EPOCH, track_max_poses=1)


def test_the_recorder_writes_the_last_tracks_when_it_closes(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    _write(path, _frames(5), track_every=10)
    with FlightRecord(path) as record:
        tracks = list(record.foxglove_messages("/track/relative"))
    assert [len(fox["poses"]) for _, fox in tracks] == [1, 5]


def test_without_foxglove_only_the_ilp_topics(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    msgs = _frames(2)
    _write(path, msgs, foxglove=False)
    assert {topic for topic, *_ in _mcap(path)} == {
        "/ilp/frame_acquired",
        "/ilp/pose_relative",
        "/ilp/pose_fused",
    }
    assert list(read_record(path)) == msgs


# ---------------------------------------------------------------------- replay


def test_replay_seeks_by_time_and_kind(tmp_path: Path) -> None:
    msgs = _frames(20)
    path = tmp_path / "flight.mcap"
    # Small chunks: the seek skips whole chunks.
    _write(path, msgs, flush_interval_s=100.0)
    with FlightRecord(path) as record:
        window = list(record.messages(start_s=200.0, end_s=400.0))
        assert window == [msg for msg in msgs if 200.0 <= msg.t_s < 400.0]
        assert [msg.t_s for msg in window[::3]] == [200.0, 240.0, 280.0, 320.0, 360.0]
        fused = list(record.messages(kinds=["pose_fused"], start_s=700.0))
        assert fused == [msg for msg in msgs if msg.kind == "pose_fused" and msg.t_s >= 700.0]
        assert list(record.messages(kinds=[])) == []
        with pytest.raises(m.MessageError, match="unknown message kind"):
            list(record.messages(kinds=["selfie"]))


def test_messages_replay_in_the_order_published(tmp_path: Path) -> None:
    # A pass's end at its LOS is published before the next frame, which is earlier.
    frame = _frames(1, t0=100.0)
    late = m.StoreOccupancy(
        seq=9, t_s=480.0, stored_bytes=1, capacity_bytes=2, products=1, raw_products=0,
        pending_products=1,
    )  # fmt: skip
    msgs = [*frame, late, *_frames(1, t0=140.0, seq0=10)]
    path = tmp_path / "flight.mcap"
    _write(path, msgs)
    assert list(read_record(path)) == msgs


# ---------------------------------------------------------------------- crashes


def _chunk_ends(path: Path) -> list[tuple[int, int]]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return [(c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes]


def test_a_record_cut_mid_chunk_keeps_the_chunks_before(tmp_path: Path) -> None:
    msgs = _frames(12)
    path = tmp_path / "flight.mcap"
    _write(path, msgs, flush_interval_s=120.0)  # a chunk each 3 frames (9 messages)
    chunks = _chunk_ends(path)
    assert len(chunks) == 4
    data = path.read_bytes()
    for k, (start, length) in enumerate(chunks):
        cut = tmp_path / f"cut{k}.mcap"
        cut.write_bytes(data[: start + length // 2])
        with FlightRecord(cut) as record:
            assert not record.complete
            got = list(record.messages())
            counts = {t: c.message_count for t, c in record.channels().items()}
        assert got == msgs[: 9 * k]
        assert counts.get("/ilp/frame_acquired", 0) == 3 * k
        assert list(read_record(cut, start_s=40.0, kinds=["frame_acquired"])) == [
            msg for msg in msgs[: 9 * k] if msg.kind == "frame_acquired" and msg.t_s >= 40.0
        ]
    # Cut in the summary: the data section is whole.
    cut = tmp_path / "summary.mcap"
    last_start, last_length = chunks[-1]
    cut.write_bytes(data[: (last_start + last_length + len(data)) // 2])
    with FlightRecord(cut) as record:
        assert not record.complete
        assert list(record.messages()) == msgs


def test_a_flight_that_never_closes_leaves_what_was_flushed(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    msgs = _frames(6)
    rec = FlightRecorder(path, EPOCH, flush_interval_s=1e9)
    for msg in msgs[:9]:
        rec.publish(msg)
    with FlightRecord(path) as record:  # nothing flushed yet: the metadata only
        assert not record.complete and list(record.messages()) == []
    rec.flush()
    for msg in msgs[9:]:
        rec.publish(msg)
    with FlightRecord(path) as record:
        assert not record.complete and list(record.messages()) == msgs[:9]
    rec.close()
    rec.close()
    with FlightRecord(path) as record:
        assert record.complete and list(record.messages()) == msgs
    with pytest.raises(InputError, match="closed"):
        rec.publish(msgs[0])


def test_chunks_close_by_flight_time_and_by_size(tmp_path: Path) -> None:
    msgs = _frames(6)
    by_time = tmp_path / "time.mcap"
    rec = FlightRecorder(by_time, EPOCH, flush_interval_s=80.0, fsync=True)
    for msg in msgs:
        rec.publish(msg)
    # Frames at 0, 40, ..., 200 s: the chunks [0, 40] and [80, 120] are on disk, the third
    # is in progress.
    with FlightRecord(by_time) as record:
        got = [msg.t_s for msg in record.messages(kinds=["frame_acquired"])]
    assert got == [0.0, 40.0, 80.0, 120.0]
    rec.close()
    by_size = tmp_path / "size.mcap"
    rec = FlightRecorder(by_size, EPOCH, chunk_size=2000, flush_interval_s=1e9)
    for msg in msgs:
        rec.publish(msg)
    with FlightRecord(by_size) as record:
        assert len(list(record.messages())) >= 3  # whole chunks of about 2 kB are on disk
    rec.close()
    assert len(_chunk_ends(by_size)) > 3


# ---------------------------------------------------------------------- refusals


def test_what_is_not_a_flight_record_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="cannot open"):
        FlightRecord(tmp_path / "none.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all")
    with pytest.raises(RecordError, match="not an MCAP file"):
        FlightRecord(junk)
    other = tmp_path / "other.mcap"
    with other.open("wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("something", {"a": "b"})
        w.finish()
    with pytest.raises(RecordError, match=f"no {FLIGHT_METADATA}"):
        FlightRecord(other)
    future = tmp_path / "future.mcap"
    _write(future, [])
    with future.open("rb") as f:
        data = f.read()
    future.write_bytes(
        data.replace(b"record_version\x01\x00\x00\x001", b"record_version\x01\x00\x00\x009")
    )
    with pytest.raises(RecordError, match="record version 9 is not 1"):
        FlightRecord(future)
    with pytest.raises(RecordError, match="not an MCAP file"):
        list(read_record(junk))


def test_bad_recorder_settings_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    with pytest.raises(InputError, match="chunk_size"):
        FlightRecorder(path, EPOCH, chunk_size=0)
    with pytest.raises(InputError, match="flush_interval_s"):
        FlightRecorder(path, EPOCH, flush_interval_s=0.0)
    with pytest.raises(InputError, match="time zone"):
        FlightRecorder(path, datetime(2026, 12, 13))
    with pytest.raises(InputError, match="metadata must map text to text"):
        FlightRecorder(path, EPOCH, metadata={"seed": 3})  # type: ignore[dict-item]
    with pytest.raises(InputError, match="cannot create"):
        FlightRecorder(tmp_path / "no" / "such" / "flight.mcap", EPOCH)
    with FlightRecorder(path, EPOCH, metadata={"scenario": "mars-default"}) as rec:
        with pytest.raises(m.MessageError, match="not an ILP message"):
            rec.publish(pose())  # type: ignore[arg-type]
        with pytest.raises(InputError, match="before 1970"):
            rec.publish(m.StartCommand(seq=0, t_s=-1e12, command_id=1))
        assert isinstance(rec, m.Publisher)
    with FlightRecord(path) as record:
        assert record.metadata["scenario"] == "mars-default"


def test_a_flight_that_fails_leaves_its_record_incomplete_with_what_was_written(
    tmp_path: Path,
) -> None:
    msgs = _frames(4)
    path = tmp_path / "flight.mcap"
    with pytest.raises(RuntimeError, match="the flight failed"):
        with FlightRecorder(path, EPOCH) as rec:
            for msg in msgs:
                rec.publish(msg)
            raise RuntimeError("the flight failed")
    assert rec.closed
    with FlightRecord(path) as record:
        assert not record.complete
        assert list(record.messages()) == msgs
