"""Tests for envs.textures: format, determinism, seamless wrapping, contrast, validation, speed."""

import dataclasses

import numpy as np
import pytest

from envs.textures import MATERIALS, FloorTexture, floor_texture, wall_texture

BASES = {
    "carpet": (0.35, 0.38, 0.45),
    "tiles": (0.85, 0.83, 0.78),
    "wood": (0.62, 0.42, 0.25),
    "terrazzo": (0.78, 0.76, 0.72),
    "vinyl": (0.2, 0.45, 0.6),
    "concrete": (0.6, 0.6, 0.58),
}


def make(material, seed=0, **kwargs):
    return floor_texture(material, BASES[material], np.random.default_rng(seed), **kwargs)


def seam_excess(image: np.ndarray) -> float:
    """How far the wrap seam's column jump exceeds 3x the median interior jump (<= 0 is seamless)."""
    img = image.astype(np.float64)
    interior = np.abs(np.diff(img, axis=1)).mean(axis=(0, 2))
    seam = np.abs(img[:, 0] - img[:, -1]).mean()
    return seam - (3.0 * np.median(interior) + 1.0)


def spatial_std(image: np.ndarray) -> float:
    """Per-channel spatial standard deviation, averaged, so a coloured flat image scores 0."""
    return float(image.reshape(-1, 3).astype(np.float64).std(axis=0).mean())


def dark_line_runs(image: np.ndarray) -> int:
    """Number of runs of rows clearly darker than their surroundings (grout lines, plank gaps), wrapping."""
    rows = image.astype(np.float64).mean(axis=(1, 2))
    local = np.median(np.stack([np.roll(rows, k) for k in range(-4, 5)]), axis=0)
    dark = rows < 0.8 * local
    return int(np.count_nonzero(dark & ~np.roll(dark, 1)))


def test_materials_list():
    assert MATERIALS == ("carpet", "tiles", "wood", "terrazzo", "vinyl", "concrete")


@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("size", [256, 100])
def test_format(material, size):
    tex = make(material, size=size)
    assert isinstance(tex, FloorTexture)
    assert tex.image.shape == (size, size, 3)
    assert tex.image.dtype == np.uint8
    assert tex.metres > 0
    assert len(tex.mean_rgb) == 3
    np.testing.assert_allclose(tex.mean_rgb, tex.image.reshape(-1, 3).mean(axis=0) / 255, atol=0.02)
    with pytest.raises(dataclasses.FrozenInstanceError):
        tex.metres = 1.0


@pytest.mark.parametrize("material", MATERIALS)
def test_mean_colour_follows_base(material):
    tex = make(material)
    np.testing.assert_allclose(tex.mean_rgb, BASES[material], atol=0.15)


@pytest.mark.parametrize("material", MATERIALS)
def test_deterministic_per_seed(material):
    a, b, c = make(material, seed=7), make(material, seed=7), make(material, seed=8)
    assert a.image.tobytes() == b.image.tobytes()
    assert a.metres == b.metres
    assert a.image.tobytes() != c.image.tobytes()


@pytest.mark.parametrize("material", MATERIALS)
@pytest.mark.parametrize("seed", range(4))
def test_seamless(material, seed):
    image = make(material, seed=seed).image
    assert seam_excess(image) <= 0, "left/right edges do not continue"
    assert seam_excess(image.transpose(1, 0, 2)) <= 0, "top/bottom edges do not continue"


def test_terrazzo_chips_wrap_around_edges():
    # Chips cut off at an edge leave chip pixels facing bare matrix across the seam about twice
    # as often as across an interior column, which the mean-difference check is too blunt to see.
    ratios = []
    for seed in range(6):
        img = floor_texture("terrazzo", (0.9, 0.9, 0.9), np.random.default_rng(seed)).image.astype(np.float64)
        for view in (img, img.transpose(1, 0, 2)):
            changed = np.abs(view - np.roll(view, -1, axis=1)).max(axis=2) > 40
            per_column = changed.mean(axis=0)
            ratios.append(per_column[-1] / np.median(per_column[:-1]))
    assert np.mean(ratios) < 1.4


@pytest.mark.parametrize("material", ["vinyl", "concrete", "wood"])
def test_seam_check_detects_non_periodic_image(material):
    # Cropping destroys periodicity; the check must notice, or test_seamless proves nothing.
    image = make(material, size=512).image[:, :300]
    assert seam_excess(image) > 0


def test_wall_texture():
    a = wall_texture((0.9, 0.88, 0.8), np.random.default_rng(1))
    b = wall_texture((0.9, 0.88, 0.8), np.random.default_rng(1))
    assert a.image.shape == (64, 64, 3) and a.image.dtype == np.uint8
    assert a.image.tobytes() == b.image.tobytes()
    assert a.metres == pytest.approx(1.0)
    assert 0 < spatial_std(a.image) < 4, "paint should be nearly flat but not perfectly uniform"
    assert seam_excess(a.image) <= 0 and seam_excess(a.image.transpose(1, 0, 2)) <= 0


@pytest.mark.parametrize("material", MATERIALS)
def test_contrast_zero_is_nearly_flat(material):
    flat = spatial_std(make(material, contrast=0.0).image)
    textured = spatial_std(make(material, contrast=1.0).image)
    assert textured > 1.0
    assert flat < 0.25 * textured


@pytest.mark.parametrize("material", ["tiles", "wood"])
def test_scale_grows_feature_size(material):
    def feature_metres(scale):
        sizes = []
        for seed in range(6):
            # Black grout makes the tile grid unmistakable; wood's gaps are dark whatever the accent.
            accent = (0.0, 0.0, 0.0) if material == "tiles" else None
            tex = make(material, seed=seed, scale=scale, accent_rgb=accent)
            sizes.append(tex.metres / dark_line_runs(tex.image))
        return np.mean(sizes)

    small, large = feature_metres(0.5), feature_metres(1.0)
    assert 1.6 < large / small < 2.5
    lo, hi = {"tiles": (0.3, 0.6), "wood": (0.12, 0.2)}[material]
    assert lo * 0.9 < large < hi * 1.1, "unit-scale features should have realistic physical size"


def test_tiles_grout_uses_accent():
    tex = floor_texture("tiles", (0.9, 0.9, 0.9), np.random.default_rng(0), accent_rgb=(0.0, 0.0, 0.0))
    dark = (tex.image.max(axis=2) < 40).mean()
    assert 0.005 < dark < 0.2, "grout lines should be a thin dark grid"


def test_unknown_material():
    with pytest.raises(ValueError, match="marble") as info:
        floor_texture("marble", (0.5, 0.5, 0.5), np.random.default_rng(0))
    assert "tiles" in str(info.value)


@pytest.mark.parametrize("bad", [(0.5, 0.5), (0.5, 0.5, 1.5), (-0.1, 0.2, 0.3), (0.1, float("nan"), 0.2), "red"])
def test_bad_base_rgb(bad):
    with pytest.raises(ValueError, match="base_rgb"):
        floor_texture("tiles", bad, np.random.default_rng(0))
    with pytest.raises(ValueError, match="base_rgb"):
        wall_texture(bad, np.random.default_rng(0))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"contrast": -0.1},
        {"contrast": 3.5},
        {"scale": 0.0},
        {"scale": 5.0},
        {"size": 8},
        {"accent_rgb": (2.0, 0.0, 0.0)},
    ],
)
def test_bad_options(kwargs):
    with pytest.raises(ValueError):
        floor_texture("wood", (0.5, 0.4, 0.3), np.random.default_rng(0), **kwargs)
