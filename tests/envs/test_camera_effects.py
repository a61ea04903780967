"""Camera image-formation effects on small synthetic images (no PyBullet)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from envs import camera_effects as ce
from envs.config import ConfigError

W, H = 41, 31  # odd, so the principal point is a pixel centre


def _K(width: int = W, height: int = H, hfov_deg: float = 80.0) -> np.ndarray:
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1]])


def _cam_to_base(pitch_deg: float = 0.0, mount=(0.30, 0.0, 0.52)) -> np.ndarray:
    """As CameraConfig.extrinsics: columns are the camera's right, down, forward axes in the base frame."""
    t = math.radians(pitch_deg)
    T = np.eye(4)
    T[:3, :3] = np.stack(
        [[0.0, -1.0, 0.0], [-math.sin(t), 0.0, -math.cos(t)], [math.cos(t), 0.0, -math.sin(t)]], axis=1
    )
    T[:3, 3] = mount
    return T


def _textured(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(60, 200, (h, w, 3)).astype(np.uint8)


# -- supersampling -------------------------------------------------------------------------------


@pytest.mark.parametrize("col", [2, 3])
def test_area_downsample_keeps_a_thin_column_at_partial_intensity(col):
    img = np.full((8, 8, 3), 200, np.uint8)
    img[:, col] = 0  # a 1-px dark column (a chair leg thinner than an output pixel)
    out = ce.area_downsample(img, 2)
    assert out.shape == (4, 4, 3) and out.dtype == np.uint8
    assert np.all(out[:, 1] == 100)  # blended: half covered, half visible
    assert np.all(out[:, [0, 2, 3]] == 200)
    point = img[::2, ::2]  # what rendering at the output resolution does
    assert np.all(point[:, 1] == (0 if col == 2 else 200))  # full intensity or gone, never partial
    assert ce.area_downsample(img, 1) is img
    depth = np.arange(64, dtype=np.float32).reshape(8, 8)
    assert ce.area_downsample(depth, 2).shape == (4, 4)
    assert ce.area_downsample(depth, 2)[0, 0] == pytest.approx((0 + 1 + 8 + 9) / 4)
    with pytest.raises(ValueError):
        ce.area_downsample(img[:7], 2)


def test_downsample_labels_majority_and_ties():
    lab = np.zeros((4, 4), np.uint8)
    lab[0:2, 0:2] = [[3, 3], [3, 1]]  # majority 3
    lab[0:2, 2:4] = [[5, 2], [5, 2]]  # tie 2 vs 5
    lab[2:4, 0:2] = [[7, 7], [7, 7]]
    lab[2:4, 2:4] = [[4, 1], [6, 0]]  # four-way tie
    out = ce.downsample_labels(lab, 2)
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, [[3, 2], [7, 0]])  # ties: the lower class id
    priority = np.zeros(8)
    priority[5] = 2.0  # e.g. an obstacle class over floor
    priority[6] = 1.0
    np.testing.assert_array_equal(ce.downsample_labels(lab, 2, priority), [[3, 5], [7, 6]])
    priority[1] = 3.0  # a higher priority never overrides a strict majority
    np.testing.assert_array_equal(ce.downsample_labels(lab, 2, priority), [[3, 5], [7, 1]])
    assert ce.downsample_labels(lab, 1) is lab
    with pytest.raises(ValueError):
        ce.downsample_labels(np.full((2, 2), 40, np.uint8), 2)


def test_downsample_labels_is_vectorised_and_matches_a_loop():
    rng = np.random.default_rng(1)
    lab = rng.integers(0, 4, (60, 90)).astype(np.uint8)
    out = ce.downsample_labels(lab, 3)
    for i in range(0, 20, 7):
        for j in range(0, 30, 5):
            counts = np.bincount(lab[3 * i : 3 * i + 3, 3 * j : 3 * j + 3].ravel(), minlength=4)
            assert out[i, j] == np.flatnonzero(counts == counts.max())[0]


def test_linear_depth_inverts_the_opengl_depth_buffer():
    near, far = 0.05, 15.0
    z = np.array([near, 0.3, 1.0, 4.0, far])
    d = far / (far - near) - far * near / ((far - near) * z)  # the OpenGL depth of eye-space z
    np.testing.assert_allclose(ce.linear_depth(d, near, far), z, rtol=1e-5)


# -- ego-motion flow -----------------------------------------------------------------------------


def test_ego_flow_pure_yaw_moves_the_scene_right():
    K, C = _K(), _cam_to_base(0.0)
    depth = np.full((H, W), 3.0)
    flow = ce.ego_flow(depth, K, C, v=0.0, omega=0.5, dt=0.1)
    assert flow.shape == (H, W, 2) and flow.dtype == np.float32
    assert np.all(flow[..., 0] > 0)  # turning left: the scene slides right (+u)
    assert np.abs(flow[..., 0]).mean() > 5 * np.abs(flow[..., 1]).mean()  # mostly horizontal
    np.testing.assert_allclose(flow[H // 2, :, 1], 0.0, atol=1e-4)  # level camera: principal row stays put
    # At infinity the flow is the pure rotation: f·tan(omega·dt) at the principal point.
    far = ce.ego_flow(np.full((H, W), np.inf), K, C, 0.0, 0.5, 0.1)
    assert far[H // 2, W // 2, 0] == pytest.approx(K[0, 0] * math.tan(0.05), rel=1e-4)
    assert np.all(ce.ego_flow(depth, K, C, 0.0, -0.5, 0.1)[..., 0] < 0)


@pytest.mark.parametrize("pitch", [0.0, 20.0])
def test_ego_flow_forward_expands_from_the_focus_of_expansion(pitch):
    K, C = _K(), _cam_to_base(pitch)
    foe = K @ (C[:3, :3].T @ [1.0, 0.0, 0.0])  # where the direction of travel projects
    foe = foe[:2] / foe[2]
    depth = np.full((H, W), 2.0)
    flow = ce.ego_flow(depth, K, C, v=1.0, omega=0.0, dt=0.1)
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    radial = np.stack([u - foe[0], v - foe[1]], axis=-1)
    away = (flow * radial).sum(-1)
    far_from_foe = np.hypot(*radial.transpose(2, 0, 1)) > 3
    assert np.all(away[far_from_foe] > 0)  # expansion
    near = ce.ego_flow(np.full((H, W), 0.8), K, C, 1.0, 0.0, 0.1)
    mag, mag_near = np.hypot(*flow.transpose(2, 0, 1)), np.hypot(*near.transpose(2, 0, 1))
    assert np.all(mag_near[far_from_foe] > mag[far_from_foe])  # nearer points move faster
    if pitch == 0.0:
        assert np.hypot(*flow[H // 2, W // 2]) < 1e-4  # level: the principal point is the FoE
    at_infinity = ce.ego_flow(np.full((H, W), np.inf), K, C, 1.0, 0.0, 0.1)
    assert np.abs(at_infinity).max() < 1e-6  # translation alone: no flow at infinity


def test_ego_flow_pitched_camera_yaw_and_invalid_depth():
    K, C = _K(), _cam_to_base(20.0)
    depth = np.full((H, W), 2.5)
    depth[0, 0], depth[0, 1] = np.nan, 0.0
    flow = ce.ego_flow(depth, K, C, v=0.5, omega=1.0, dt=0.05)
    assert np.all(flow[0, :2] == 0)
    assert np.isfinite(flow).all()
    assert (flow[..., 0] > 0).mean() > 0.9
    # Exact re-projection: a yaw of 90° still gives a finite (zero where points leave the view) flow.
    assert np.isfinite(ce.ego_flow(depth, K, C, 0.0, math.pi / 2, 1.0)).all()


# -- motion blur ---------------------------------------------------------------------------------


def test_motion_blur_smears_along_the_motion_only():
    img = np.full((H, W, 3), 50.0, np.float32)
    img[:, W // 2 :] = 200.0  # a vertical edge at column W//2
    flow_x = np.zeros((H, W, 2), np.float32)
    flow_x[..., 0] = 8.0
    blurred = ce.motion_blur(img, flow_x, 8)
    assert blurred.dtype == np.float32 and blurred.shape == img.shape
    diff = np.abs(blurred - img).max(axis=(0, 2))
    assert diff[W // 2 - 2 : W // 2 + 2].min() > 10  # columns at the edge change
    np.testing.assert_allclose(blurred[:, :8], img[:, :8], atol=1e-3)  # far from the edge: unchanged
    np.testing.assert_allclose(blurred[:, -8:], img[:, -8:], atol=1e-3)
    assert np.all(np.diff(blurred[H // 2, :, 0]) >= -1e-3)  # a monotone ramp
    flow_y = np.zeros_like(flow_x)
    flow_y[..., 1] = 8.0
    np.testing.assert_allclose(ce.motion_blur(img, flow_y, 8), img, atol=1e-3)  # along the edge: no change
    np.testing.assert_allclose(ce.motion_blur(img, np.zeros_like(flow_x), 5), img, atol=1e-4)


# -- vignetting, auto exposure, noise, JPEG ------------------------------------------------------


def test_vignetting_darkens_corners_by_strength():
    img = np.full((H, W, 3), 100.0, np.float32)
    out = ce.vignette(img, 0.3)
    assert out[H // 2, W // 2, 0] == pytest.approx(100.0)
    for y, x in [(0, 0), (0, W - 1), (H - 1, 0), (H - 1, W - 1)]:
        assert out[y, x, 0] == pytest.approx(70.0, rel=1e-5)
    assert out[H // 2, 0, 0] < 100.0 and out[H // 2, 0, 0] > 70.0  # edge midpoint: in between
    assert ce.vignette(img, 0.0) is img


def test_auto_exposure_lags_with_its_time_constant():
    tau, dt = 0.5, 1 / 30
    ae = ce.AutoExposure(target=0.45, time_constant_s=tau, min_gain=0.25, max_gain=4.0)
    assert ae.gain == 1.0
    dim, bright = np.full((8, 8, 3), 0.15), np.full((8, 8, 3), 0.6)
    assert ae.gain_for(dim) == pytest.approx(3.0) and ae.gain_for(bright) == pytest.approx(0.75)
    assert ae.gain_for(np.zeros((8, 8, 3))) == 4.0  # clipped
    ae.reset(3.0)  # settled on the dim scene
    first = ae.update(bright, dt)
    assert first == pytest.approx(3.0)  # the first bright frame is exposed with the dim setting
    assert (bright * first).mean() > 1.0  # ... and over-exposed
    n = round(tau / dt)
    gains = [first] + [ae.update(bright, dt) for _ in range(n - 1)]
    after_tau = ae.gain  # the gain after n·dt = tau seconds
    assert np.all(np.diff(gains) < 0)
    assert (3.0 - after_tau) / (3.0 - 0.75) == pytest.approx(1 - math.exp(-1), abs=1e-6)  # 63 % of the way
    for _ in range(10 * n):
        ae.update(bright, dt)
    assert ae.gain == pytest.approx(0.75, rel=1e-3)
    ae.reset(None)  # settles on the next frame
    assert ae.update(dim, dt) == pytest.approx(3.0)


def test_sensor_noise_variance_grows_with_signal():
    full_well, read = 4000.0, 2.0
    rng = np.random.default_rng(0)
    for level in (0.0, 50.0, 200.0):
        img = np.full((200, 200, 3), level, np.float32)
        out = ce.sensor_noise(img, rng, full_well, read)
        expected = level * 255 / full_well + read**2  # shot variance ∝ signal, plus read noise
        assert out.var() == pytest.approx(expected, rel=0.05)
        assert out.mean() == pytest.approx(level, abs=0.1)
    shot_only = ce.sensor_noise(np.full((100, 100), 100.0, np.float32), rng, full_well, 0.0)
    assert shot_only.var() == pytest.approx(100 * 255 / full_well, rel=0.05)
    img = np.full((10, 10, 3), 77.0, np.float32)
    state = rng.bit_generator.state
    assert ce.sensor_noise(img, rng, 0.0, 0.0) is img
    assert rng.bit_generator.state == state  # off: no draws


def test_jpeg_q80_alters_thin_columns_and_keeps_flat_images():
    img = _textured(48, 64)
    img[:, 21] = 10  # a single-pixel dark column on texture
    out = ce.jpeg_roundtrip(img, 80)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out[:, 21], img[:, 21])
    flat = np.full((48, 64, 3), (120, 130, 140), np.uint8)
    assert np.abs(ce.jpeg_roundtrip(flat, 80).astype(int) - flat).max() <= 2
    assert ce.jpeg_roundtrip(img, 0) is img


# -- the whole pipeline and its config -----------------------------------------------------------


def test_imager_ideal_is_a_bit_exact_quantiser_and_draws_nothing():
    rad = _textured(H, W).astype(np.float32)  # integer-valued floats
    imager = ce.Imager(ce.IDEAL, _K(), _cam_to_base(20.0))
    assert not ce.IDEAL.enabled and ce.REALISTIC.enabled
    rng = np.random.default_rng(3)
    state = rng.bit_generator.state
    out = imager(rad, np.full((H, W), 2.0), v=0.8, omega=1.0, dt=1 / 30, rng=rng)
    assert out.dtype == np.uint8
    np.testing.assert_array_equal(out, rad.astype(np.uint8))
    assert rng.bit_generator.state == state
    assert imager.gain == 1.0


def test_imager_realistic_shapes_draws_and_is_deterministic():
    f = ce.REALISTIC.supersample
    fx, fy = ce.REALISTIC.factors
    rad = np.kron(_textured(H, W).astype(np.float32), np.ones((fy, fx, 1), np.float32))
    depth = np.full((H * fy, W * fx), 2.0, np.float32)
    K = _K()
    np.testing.assert_allclose(ce.scale_intrinsics(K, f), _K(W * f, H * f))  # same lens at f× resolution
    outs = []
    for _ in range(2):
        imager = ce.Imager(ce.REALISTIC, K, _cam_to_base(20.0))
        rng = np.random.default_rng(5)
        state = rng.bit_generator.state
        outs.append([imager(rad, depth, 0.5, 0.8, 1 / 30, rng) for _ in range(3)])
        assert rng.bit_generator.state != state
    for a, b in zip(*outs):
        assert a.shape == (H, W, 3) and a.dtype == np.uint8
        np.testing.assert_array_equal(a, b)
    square = np.kron(_textured(H, W).astype(np.float32), np.ones((2, 2, 1), np.float32))
    assert ce.Imager(ce.ImagingConfig(supersample=2), K, _cam_to_base())(square).shape == (H, W, 3)
    with pytest.raises(ValueError, match="depth"):
        ce.Imager(ce.ImagingConfig(exposure_s=0.02), K, _cam_to_base())(rad[::fy, ::fx], None, v=1.0)


def test_column_supersampling_blends_a_thin_column_and_keeps_rows():
    img = np.full((4, 8), 200.0, np.float32)
    img[:, 3] = 0.0  # a one-sub-pixel-wide dark leg at 2x columns
    out = ce.area_downsample(img, (2, 1))
    assert out.shape == (4, 4) and np.allclose(out[:, 1], 100.0) and np.allclose(out[:, [0, 2, 3]], 200.0)
    labels = np.ones((4, 8), np.uint8)
    labels[:, 3] = 4
    assert ce.downsample_labels(labels, (2, 1), priority=np.array([1, 0, 1, 1, 2])).tolist()[0] == [1, 4, 1, 1]


def test_imager_blurs_only_when_moving():
    rad = _textured(H, W).astype(np.float32)
    imager = ce.Imager(ce.ImagingConfig(exposure_s=0.03), _K(), _cam_to_base())
    depth = np.full((H, W), 1.5)
    np.testing.assert_array_equal(imager(rad, depth), rad.astype(np.uint8))
    assert not np.array_equal(imager(rad, depth, omega=1.5), rad.astype(np.uint8))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"exposure_s": float("nan")},
        {"read_noise": -1.0},
        {"full_well": float("inf")},
        {"jpeg_quality": 101},
        {"jpeg_quality": 80.0},
        {"supersample": 0},
        {"vignetting": 1.5},
        {"auto_exposure": 1},
        {"ae_target": 0.0},
    ],
)
def test_imaging_config_rejects_bad_values(kwargs):
    with pytest.raises(ConfigError):
        ce.ImagingConfig(**kwargs)
