"""The COLMAP benchmark's pure helpers: the similarity fits, the text model reader, the camera
conversion, the database renumbering and the scoring of a reconstruction (no COLMAP needed)."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from _colmap_io import (
    ColmapCamera,
    ColmapImage,
    ModelError,
    SparseModel,
    colmap_camera,
    horizontal_travelled,
    number_images_by_name,
    quaternion_to_matrix,
    read_cameras_txt,
    read_images_txt,
    read_text_model,
    similarity_from_start,
    summarise,
    umeyama,
)
from bench_colmap import Trajectory, evaluate
from ilp.camera import CameraModel
from ilp.onboard.nav.pose import Pose


def _rotation(axis: list[float], angle_deg: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    h = math.radians(angle_deg) / 2
    return quaternion_to_matrix([math.cos(h), *(math.sin(h) * a)])


def test_quaternion_to_matrix_is_a_rotation_and_matches_known_cases() -> None:
    assert np.allclose(quaternion_to_matrix([1, 0, 0, 0]), np.eye(3))
    # 90° about z takes x to y.
    r = quaternion_to_matrix([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    assert np.allclose(r @ [1, 0, 0], [0, 1, 0])
    r = quaternion_to_matrix([0.3, -0.2, 0.9, 0.1])  # not unit: normalised first
    assert np.allclose(r.T @ r, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    with pytest.raises(ValueError, match="non-zero"):
        quaternion_to_matrix([0, 0, 0, 0])


def test_umeyama_recovers_a_known_similarity_from_noiseless_points() -> None:
    rng = np.random.default_rng(7)
    src = rng.normal(size=(25, 3)) * [300.0, 40.0, 5.0]
    r_true = _rotation([0.3, -1.0, 0.4], 123.0)
    s_true, t_true = 2.75, np.array([1200.0, -340.0, 55.0])
    dst = s_true * src @ r_true.T + t_true
    sim = umeyama(src, dst)
    assert sim.scale == pytest.approx(s_true, rel=1e-12)
    assert np.allclose(sim.R, r_true, atol=1e-12)
    assert np.allclose(sim.t, t_true, atol=1e-9)
    assert np.allclose(sim.points(src), dst, atol=1e-9)


def test_umeyama_rigid_and_reflection_and_degenerate_cases() -> None:
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    r = _rotation([1.0, 1.0, 0.0], 40.0)
    rigid = umeyama(src, 3.0 * src @ r.T, with_scale=False)
    assert rigid.scale == 1.0 and np.allclose(rigid.R, r, atol=1e-12)
    # A mirrored target still gets a proper rotation (det +1), never a reflection.
    mirrored = umeyama(src, src * [1.0, 1.0, -1.0])
    assert np.isclose(np.linalg.det(mirrored.R), 1.0)
    with pytest.raises(ValueError, match="collinear"):
        umeyama([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(ValueError, match="at least 3"):
        umeyama(src[:2], src[:2])


def test_similarity_from_start_puts_camera_0_on_its_pose_and_fixes_the_scale() -> None:
    # A reconstruction in an arbitrary gauge: the true cameras under a known similarity.
    true_c = np.array([[0.0, 0, 2000], [850, 150, 1980], [1700, 330, 1990]])
    true_r0 = _rotation([0.1, 1.0, 0.0], 179.0)
    g_r, g_s, g_t = _rotation([0.0, 0.5, 1.0], -70.0), 0.004, np.array([3.0, -1.0, 0.5])
    rec_c = g_s * true_c @ g_r.T + g_t
    rec_r0 = g_r @ true_r0
    sim = similarity_from_start(rec_c[0], rec_r0, rec_c[1], true_c[0], true_r0, true_c[1])
    assert sim.scale == pytest.approx(1 / g_s, rel=1e-12)
    assert np.allclose(sim.rotation(rec_r0), true_r0, atol=1e-12)
    # Exact gauge: every later camera lands on its true place too.
    assert np.allclose(sim.points(rec_c), true_c, atol=1e-6)
    with pytest.raises(ValueError, match="zero length"):
        similarity_from_start(rec_c[0], rec_r0, rec_c[0], true_c[0], true_r0, true_c[1])


_CAMERAS_TXT = """\
# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 2
1 OPENCV 1024 768 731.2 731.2 512 384 -0.045 0.012 0.0002 -0.0001
2 PINHOLE 640 480 500 501 320 240
"""

# Image 1 is the identity pose translated; image 2 is rotated 180° about x with no points.
_IMAGES_TXT = """\
# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
# Number of images: 2, mean observations per image: 1
1 1 0 0 0 -1 -2 -3 1 frame_00000.png
10.5 20.5 7 30.0 40.0 -1 50 60 8
2 0 1 0 0 0 0 5 2 frame_00001.png

"""


def test_read_text_model_parses_cameras_and_images(tmp_path: Path) -> None:
    (tmp_path / "cameras.txt").write_text(_CAMERAS_TXT, encoding="utf-8")
    (tmp_path / "images.txt").write_text(_IMAGES_TXT, encoding="utf-8")
    model = read_text_model(tmp_path)
    assert set(model.cameras) == {1, 2}
    cam = model.cameras[1]
    assert (cam.model, cam.width, cam.height) == ("OPENCV", 1024, 768)
    assert cam.params == (731.2, 731.2, 512.0, 384.0, -0.045, 0.012, 0.0002, -0.0001)
    assert set(model.images) == {"frame_00000.png", "frame_00001.png"}
    a, b = model.images["frame_00000.png"], model.images["frame_00001.png"]
    assert (a.image_id, a.camera_id, a.n_points2d, a.n_points3d) == (1, 1, 3, 2)
    assert np.allclose(a.centre, [1, 2, 3]) and np.allclose(a.R_world_from_cam, np.eye(3))
    assert (b.n_points2d, b.n_points3d) == (0, 0)
    # 180° about x: R = diag(1, -1, -1); the centre -R^T t = (0, 0, 5).
    assert np.allclose(b.R_world_from_cam, np.diag([1.0, -1.0, -1.0]))
    assert np.allclose(b.centre, [0, 0, 5])


def test_read_text_model_rejects_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "cameras.txt"
    bad.write_text("1 PINHOLE 640 480 500 320 240\n", encoding="utf-8")
    with pytest.raises(ModelError, match="PINHOLE has 4 parameters"):
        read_cameras_txt(bad)
    bad.write_text("x PINHOLE 640 480 500 500 320 240\n", encoding="utf-8")
    with pytest.raises(ModelError, match=r"cameras.txt:1"):
        read_cameras_txt(bad)
    images = tmp_path / "images.txt"
    images.write_text("1 1 0 0 0 0 0 0 1\n\n", encoding="utf-8")
    with pytest.raises(ModelError, match="9 fields, want 10"):
        read_images_txt(images)
    images.write_text("1 1 0 0 0 0 0 0 1 a.png\n1 2\n", encoding="utf-8")
    with pytest.raises(ModelError, match="observations"):
        read_images_txt(images)
    twice = "1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0 0 0 1 a.png\n\n"
    images.write_text(twice, encoding="utf-8")
    with pytest.raises(ModelError, match="given twice"):
        read_images_txt(images)
    # An image whose camera is missing from cameras.txt.
    bad.write_text("2 PINHOLE 640 480 500 500 320 240\n", encoding="utf-8")
    images.write_text("1 1 0 0 0 0 0 0 1 a.png\n\n", encoding="utf-8")
    with pytest.raises(ModelError, match="uses camera 1"):
        read_text_model(tmp_path)
    with pytest.raises(ModelError, match="no such file"):
        read_text_model(tmp_path / "nowhere")


def test_colmap_camera_models_and_half_pixel_shift() -> None:
    pinhole = CameraModel(1024, 1024, 700.0, 710.0, 511.5, 500.0)
    assert colmap_camera(pinhole) == ("PINHOLE", [700.0, 710.0, 512.0, 500.5])
    opencv = CameraModel(1024, 1024, 700.0, 700.0, 511.5, 511.5, (-0.04, 0.01, 2e-4, -1e-4, 0))
    model, params = colmap_camera(opencv)
    assert model == "OPENCV" and params == [700.0, 700.0, 512.0, 512.0, -0.04, 0.01, 2e-4, -1e-4]
    full = CameraModel(1024, 1024, 700.0, 700.0, 511.5, 511.5, (-0.04, 0.01, 0, 0, 0.003))
    model, params = colmap_camera(full)
    assert model == "FULL_OPENCV" and params[8:] == [0.003, 0.0, 0.0, 0.0]


def test_horizontal_travelled_and_summarise() -> None:
    assert np.allclose(horizontal_travelled([[0, 0], [3, 4], [3, 10]]), [0, 5, 11])
    assert np.allclose(horizontal_travelled([[1, 1]]), [0])
    s = summarise([3.0, 4.0, 0.0])
    assert s["max"] == 4.0 and s["final"] == 0.0
    assert s["rms"] == pytest.approx(math.sqrt(25 / 3))
    assert summarise([]) == {"max": None, "final": None, "rms": None}


def _database(path: Path, names: list[str]) -> None:
    """A minimal COLMAP-like database: images numbered in the given order, one keypoint and
    descriptor row per image tagged with its name."""
    con = sqlite3.connect(path)
    with con:
        con.execute("CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT UNIQUE)")
        for table in ("keypoints", "descriptors"):
            con.execute(f"CREATE TABLE {table} (image_id INTEGER PRIMARY KEY, data BLOB)")
        for table in ("matches", "two_view_geometries"):
            con.execute(f"CREATE TABLE {table} (pair_id INTEGER PRIMARY KEY, data BLOB)")
        for i, name in enumerate(names, 1):
            con.execute("INSERT INTO images VALUES (?, ?)", (i, name))
            con.execute("INSERT INTO keypoints VALUES (?, ?)", (i, f"kp {name}".encode()))
            con.execute("INSERT INTO descriptors VALUES (?, ?)", (i, f"d {name}".encode()))
    con.close()


def test_number_images_by_name_moves_features_with_their_image(tmp_path: Path) -> None:
    db = tmp_path / "database.db"
    names = ["frame_00002.png", "frame_00000.png", "frame_00003.png", "frame_00001.png"]
    _database(db, names)
    assert number_images_by_name(db) is True
    con = sqlite3.connect(db)
    images = con.execute("SELECT image_id, name FROM images ORDER BY image_id").fetchall()
    assert images == [(i + 1, f"frame_{i:05d}.png") for i in range(4)]
    for table, tag in (("keypoints", "kp"), ("descriptors", "d")):
        rows = con.execute(f"SELECT image_id, data FROM {table} ORDER BY image_id").fetchall()
        assert rows == [(i + 1, f"{tag} frame_{i:05d}.png".encode()) for i in range(4)]
    con.execute("INSERT INTO matches VALUES (1, x'00')")
    con.commit()
    con.close()
    with pytest.raises(ModelError, match="before matching"):
        number_images_by_name(db)


def test_number_images_by_name_leaves_an_ordered_database_alone(tmp_path: Path) -> None:
    db = tmp_path / "database.db"
    _database(db, ["a.png", "b.png"])
    assert number_images_by_name(db) is False
    with pytest.raises(ModelError, match="no such file"):
        number_images_by_name(tmp_path / "none.db")


def test_evaluate_scores_an_exact_reconstruction_in_another_gauge_as_error_free() -> None:

    n = 14
    t = np.arange(n, dtype=np.float64)
    true_p = np.stack([850.0 * t, 120.0 * t + 30.0 * np.sin(t), 2000.0 + 15.0 * np.cos(t)], 1)
    true_r = np.stack(
        [Pose.nadir(p, heading_deg=10.0 + 2.0 * i).R_world_from_cam for i, p in enumerate(true_p)]
    )
    g_r, g_s, g_t = _rotation([0.2, -0.4, 1.0], 33.0), 0.01, np.array([4.0, 1.0, -2.0])
    images = {}
    for i in range(n):
        if i == 7:
            continue  # one frame COLMAP did not register
        r_cw = (g_r @ true_r[i]).T  # camera from the model's world
        c = g_s * g_r @ true_p[i] + g_t
        q = Rotation.from_matrix(r_cw).as_quat(scalar_first=True)
        name = f"frame_{i:05d}.png"
        images[name] = ColmapImage(i + 1, tuple(q), tuple(-r_cw @ c), 1, name, 0, 0)
    cams = {1: ColmapCamera(1, "PINHOLE", 1024, 1024, (700.0, 700.0, 512.0, 512.0))}
    nan = np.full((n, 3), np.nan)
    traj = Trajectory(
        np.arange(n), true_p, true_r, nan, np.full((n, 3, 3), np.nan), np.full(n, 2000.0)
    )
    result = evaluate(traj, SparseModel(cams, images))
    assert result["registered"] == n - 1
    for key in ("start", "fit"):
        e = result[key]
        assert e["localised"] == n - 1 and e["final_frame"] == n - 1
        assert e["scale"] == pytest.approx(1 / g_s)
        assert e["position_m"]["max"] < 1e-6
        assert e["heading_deg"]["max"] < 1e-6 and e["attitude_deg"]["max"] < 1e-6
    # Without frame 1 the start alignment is not defined, and says so.
    del images["frame_00001.png"]
    assert "reason" in evaluate(traj, SparseModel(cams, images))["start"]
