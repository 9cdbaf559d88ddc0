"""Image texture: flat is poor, textured is rich, exposure and bit depth do not matter."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.ndimage import gaussian_filter

from _crater_scenes import fractal
from ilp.errors import InputError
from ilp.onboard.science.texture import TEXTURE_FEATURES, image_texture, texture_map, texture_score


def _scene(rng: np.random.Generator, contrast: float) -> np.ndarray:
    relief = gaussian_filter(rng.normal(size=(256, 256)), 3.0)
    relief /= relief.std()
    return 1000.0 * (1.0 + contrast * relief)


def test_flat_is_poor_and_texture_is_rich() -> None:
    rng = np.random.default_rng(0)
    assert texture_score(np.full((256, 256), 1000, np.uint16)) == pytest.approx(0.0, abs=1e-9)
    weak, strong = texture_score(_scene(rng, 0.01)), texture_score(_scene(rng, 0.3))
    assert weak < 0.1
    assert strong > 0.9


def test_half_textured_frame_maps_its_halves() -> None:
    rng = np.random.default_rng(1)
    img = _scene(rng, 0.3)
    img[:, :128] = 1000.0
    m = texture_map(img)
    assert m.shape == (4, 4)
    assert m[:, :1].max() < 0.05  # far from the edge, the flat half is flat
    assert m[:, 3:].min() > 0.8


def test_exposure_does_not_matter() -> None:
    img = _scene(np.random.default_rng(2), 0.05)
    np.testing.assert_allclose(texture_map(img), texture_map(3.0 * img), rtol=1e-5)


def test_bad_image_is_named() -> None:
    with pytest.raises(InputError, match="shape"):
        texture_map(np.zeros((32, 32)))
    with pytest.raises(InputError, match="2-D"):
        texture_map(np.zeros((3, 128, 128)))


# ------------------------------------------------------------------------------------------
# The texture level
# ------------------------------------------------------------------------------------------


def _textured(rng: np.random.Generator, bits: int) -> NDArray[np.uint16]:
    full = 2**bits - 1
    base = 0.4 + 0.15 * fractal(1024, rng, 1.0)
    img = np.clip(base, 0, 1) * full
    return np.asarray(np.clip(rng.normal(img, 0.002 * full), 0, full), dtype=np.uint16)


def test_a_flat_image_scores_below_a_textured_one() -> None:
    rng = np.random.default_rng(0)
    textured = image_texture(_textured(rng, 12), 12)
    flat_img = np.asarray(np.clip(rng.normal(1600, 3, (1024, 1024)), 0, 4095), np.uint16)
    flat = image_texture(flat_img, 12)
    assert set(textured.features) == set(TEXTURE_FEATURES)
    for name in ("tex_contrast", "tex_entropy_bits", "tex_gradient_rms", "tex_local_contrast"):
        assert flat.features[name] < textured.features[name], name
    assert textured.block_map.shape == (16, 16)
    assert 0.0 <= textured.features["tex_busy_share"] <= 1.0
    assert flat.features["tex_saturated_share"] == 0.0


def test_texture_does_not_depend_on_the_bit_depth() -> None:
    img12 = _textured(np.random.default_rng(1), 12)
    a = image_texture(img12, 12).features
    b = image_texture((img12.astype(np.uint32) * 16).astype(np.uint16), 16).features
    for name in TEXTURE_FEATURES:
        tol = 0.02 if name == "tex_entropy_bits" else 2e-3
        assert b[name] == pytest.approx(a[name], rel=tol, abs=1e-9), name
    # The same numbers read as 16 bits are a much darker image: the features change.
    c = image_texture(img12, 16).features
    assert c["tex_entropy_bits"] < a["tex_entropy_bits"] - 2.0
