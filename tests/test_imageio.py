"""Tests of ilp.imageio: grey images from PNG, TIFF and .npy files, and the files it refuses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image

from ilp.errors import InputError
from ilp.imageio import read_grey


def test_an_8_bit_png_is_uint8(tmp_path: Path) -> None:
    z = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    Image.fromarray(z).save(tmp_path / "a.png")
    got = read_grey(tmp_path / "a.png")
    assert got.dtype == np.uint8 and got.shape == (3, 4)
    assert np.array_equal(got, z)


def test_a_16_bit_png_is_uint16_when_asked(tmp_path: Path) -> None:
    z = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000).astype(np.uint16)
    Image.fromarray(z).save(tmp_path / "a.png")
    got = read_grey(str(tmp_path / "a.png"), uint16=True)
    assert got.dtype == np.uint16
    assert np.array_equal(got, z)


def test_a_32_bit_integer_tiff_is_kept_unless_uint16_is_asked(tmp_path: Path) -> None:
    z = np.arange(12, dtype=np.int32).reshape(3, 4) * 1000
    Image.fromarray(z).save(tmp_path / "a.tif")
    kept = read_grey(tmp_path / "a.tif")
    assert kept.dtype == np.int32 and np.array_equal(kept, z)
    as16 = read_grey(tmp_path / "a.tif", uint16=True)
    assert as16.dtype == np.uint16 and np.array_equal(as16, z)


@pytest.mark.parametrize("value", [-1, 65536])
def test_samples_outside_uint16_are_refused(tmp_path: Path, value: int) -> None:
    z = np.zeros((2, 2), dtype=np.int32)
    z[1, 1] = value
    Image.fromarray(z).save(tmp_path / "a.tif")
    with pytest.raises(InputError, match=r"^image .*a\.tif: samples outside 0\.\.65535$"):
        read_grey(tmp_path / "a.tif", uint16=True)
    assert read_grey(tmp_path / "a.tif")[1, 1] == value


def test_a_float_tiff_is_float32(tmp_path: Path) -> None:
    z = np.linspace(-1.0, 1.0, 12, dtype=np.float32).reshape(3, 4)
    Image.fromarray(z).save(tmp_path / "a.tif")
    got = read_grey(tmp_path / "a.tif", uint16=True)
    assert got.dtype == np.float32 and np.array_equal(got, z)


#: Small arrays of the sample types a .npy image has.
NPY_ARRAYS = arrays(
    st.sampled_from([np.uint8, np.uint16, np.float64]),
    st.tuples(st.integers(1, 9), st.integers(1, 9)),
)


@settings(max_examples=25, deadline=None)
@given(z=NPY_ARRAYS)
def test_npy_arrays_round_trip_unconverted(
    tmp_path_factory: pytest.TempPathFactory, z: np.ndarray
) -> None:
    path = tmp_path_factory.mktemp("npy") / "a.npy"
    np.save(path, z)
    got = read_grey(path, uint16=True)
    assert got.dtype == z.dtype
    assert np.array_equal(got, z, equal_nan=True)


def test_missing_file_names_what_and_path(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"^ROI .*none\.png: no such file$"):
        read_grey(tmp_path / "none.png", "ROI")


def test_a_colour_image_is_refused_not_converted(tmp_path: Path) -> None:
    Image.fromarray(np.zeros((4, 4, 3), dtype=np.uint8)).save(tmp_path / "rgb.png")
    with pytest.raises(InputError, match="grey images only, got mode RGB"):
        read_grey(tmp_path / "rgb.png")


def test_a_file_that_is_no_image_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "notes.png").write_text("not an image")
    with pytest.raises(InputError, match=r"^image .*notes\.png: cannot read the image: "):
        read_grey(tmp_path / "notes.png")


def test_a_pickled_npy_file_is_refused(tmp_path: Path) -> None:
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match=r"^image .*obj\.npy: not a numpy array file: "):
        read_grey(tmp_path / "obj.npy")
