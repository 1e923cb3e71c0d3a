"""One depth model per camera model (issue 9, section 5): the noise measured on flat faces against each
model's published formula, evaluated by hand; a change of the configured noise is noticed; the
systematic effects (disparity steps, multipath, stereo shadows) where and only where they belong.

Measurement: a fronto-parallel plane at distance z through :func:`sensor_depth` (K: f = 500 px,
400 x 400), the central 160 x 160 pixels. There the incidence angle stays below 12.7 deg, whose terms
add under 0.01 mm to any model, so the hand values use theta = 0. The sample std of 25,600 independent
normal draws has a relative standard error of 1 / sqrt(2 N) = 0.44 %; the tolerance of 3 % is about 7
standard errors, and still far below what a wrong coefficient would change (doubling one moves the std
by 10 % or more, tested below). The output's own quantisation is accounted for exactly: millimetre
rounding adds 1/12 mm^2 (Sheppard's correction, exact to < 0.1 % at sigma >= 1 mm), and Kinect v1's
disparity grid is integrated over its levels with the normal CDF.
"""

from __future__ import annotations

import numpy as np
import pytest
from parceldata.synth.config import load_config
from parceldata.synth.sensor import multipath_bias, sensor_depth, stereo_shadow
from scipy.special import ndtr

from parceldata import camera as cam

F = 500.0
K = cam.intrinsics(F, F, 199.5, 199.5)
H = W = 400
CROP = (slice(120, 280), slice(120, 280))
DISTANCES = (0.6, 0.9, 1.2, 1.5, 1.8)
RGB = np.full((H, W, 3), 200, np.uint8)

# Hand-evaluated formulas at theta = 0, millimetres (z in metres).
# kinect_v1, Nguyen et al. 2012: 1.2 + 1.9 (z - 0.4)^2
# kinect_v2, Fankhauser et al. 2015: 1.5 - 0.5 z + 0.3 z^2
# realsense_d435, Intel: z^2 * 0.08 / (500 px * 0.05 m) = 3.2 z^2
HAND_MM = {
    "kinect_v1": (1.276, 1.675, 2.416, 3.4990, 4.924),
    "kinect_v2": (1.308, 1.293, 1.332, 1.425, 1.572),
    "realsense_d435": (1.152, 2.592, 4.608, 7.200, 10.368),
}


def _disparity_quantised_std(z: float, sigma: float, fb: float = 43.5, step: float = 0.125) -> float:
    """Std of fb / (round(fb / Z / step) * step) for Z ~ N(z, sigma): sum over the disparity levels."""
    k = np.arange(int(fb / (z + 8 * sigma) / step) - 2, int(fb / max(z - 8 * sigma, 0.05) / step) + 3)
    k = k[k > 0]
    level = fb / (k * step)
    hi = fb / ((k - 0.5) * step)  # the bin of level k in depth: (fb / ((k + 1/2) step), fb / ((k - 1/2) step)]
    lo = fb / ((k + 0.5) * step)
    p = ndtr((hi - z) / sigma) - ndtr((lo - z) / sigma)
    mean = (p * level).sum() / p.sum()
    return float(np.sqrt((p * (level - mean) ** 2).sum() / p.sum()))


def _expected_mm(model: str, i: int) -> float:
    s = HAND_MM[model][i]
    if model == "kinect_v1":
        return 1000 * _disparity_quantised_std(DISTANCES[i], s / 1000)
    return float(np.sqrt(s ** 2 + 1 / 12))  # millimetre output


def _measured_mm(z: float, cfg, model: str, seed: int = 0) -> float:
    d = sensor_depth(np.full((H, W), z), RGB, K, cfg, np.random.default_rng(seed), model=model)[CROP]
    assert (d > 0).all()
    return float((d - z).std() * 1000)


@pytest.mark.parametrize("model", list(HAND_MM))
def test_flat_face_noise_matches_each_models_formula(model):
    cfg = load_config().sensor
    for i, z in enumerate(DISTANCES):
        assert _measured_mm(z, cfg, model, seed=i) == pytest.approx(_expected_mm(model, i), rel=0.03), (model, z)


def test_the_three_models_differ_in_shape():
    cfg = load_config().sensor
    m = {name: [_measured_mm(z, cfg, name) for z in (0.6, 1.8)] for name in HAND_MM}
    assert m["kinect_v2"][1] / m["kinect_v2"][0] < 1.3  # time of flight: nearly flat in distance
    assert m["kinect_v1"][1] / m["kinect_v1"][0] > 3.5  # structured light: quadratic + disparity steps
    assert m["realsense_d435"][1] / m["realsense_d435"][0] == pytest.approx(9.0, rel=0.05)  # z^2


@pytest.mark.parametrize("model, keys", [
    ("kinect_v1", ("axial_a_m", "axial_b_m", "axial_c_m")),
    ("kinect_v2", ("axial_a_m", "axial_b_m", "axial_c_m", "axial_d_m")),
    ("realsense_d435", ("subpixel_px",)),
])
def test_doubling_the_configured_axial_noise_doubles_the_measured_std(model, keys):
    base = load_config(overrides={"sensor.kinect_v1.quantization": "mm"})
    sec = base.sensor.model(model)
    doubled = load_config(overrides={"sensor.kinect_v1.quantization": "mm",
                                     **{f"sensor.{model}.{k}": 2 * getattr(sec, k) for k in keys}})
    for z in (0.9, 1.5):
        s1, s2 = _measured_mm(z, base.sensor, model), _measured_mm(z, doubled.sensor, model)
        # The 1 mm rounding adds 1/12 mm^2 to both; what is left must double.
        assert np.sqrt(s2 ** 2 - 1 / 12) / np.sqrt(s1 ** 2 - 1 / 12) == pytest.approx(2.0, rel=0.03), (model, z)


def test_time_of_flight_noise_rises_at_grazing_incidence():
    """A plane tilted 60 deg about the camera's x axis: each pixel's residual, divided by Fankhauser's
    sigma at that pixel's incidence angle (computed here from the plane, not from the depth map), has
    unit std; and the noise there is well above the fronto-parallel value."""
    cfg = load_config().sensor
    n = np.array([0.0, -np.sin(np.deg2rad(60)), -np.cos(np.deg2rad(60))])  # towards the camera
    p0 = np.array([0.0, 0.0, 1.2])
    v, u = np.mgrid[0:H, 0:W]
    rays = np.stack([(u - K[0, 2]) / F, (v - K[1, 2]) / F, np.ones((H, W))], axis=-1)
    t = (n @ p0) / (rays @ n)
    z = t  # rays have z = 1, so the depth along the optical axis is t
    cos = np.abs(rays @ n) / np.linalg.norm(rays, axis=-1)
    theta = np.arccos(cos)
    sig_mm = 1.5 - 0.5 * z + 0.3 * z ** 2 + 0.1 * z ** 1.5 * theta ** 2 / (np.pi / 2 - theta) ** 2
    d = sensor_depth(z, RGB, K, cfg, np.random.default_rng(3), model="kinect_v2")
    sl = (slice(100, 300), slice(100, 300))
    ok = d[sl] > 0
    resid = (d[sl] - z[sl])[ok] * 1000
    norm = resid / np.sqrt(sig_mm[sl][ok] ** 2 + 1 / 12)
    assert norm.std() == pytest.approx(1.0, rel=0.03)
    assert np.sqrt((resid ** 2).mean()) > 1.2 * _expected_mm("kinect_v2", 2)


def test_only_kinect_v1_has_disparity_steps():
    quiet = {f"sensor.{m}.{k}": 0.0 for m, ks in (("kinect_v1", ("axial_a_m", "axial_b_m", "axial_c_m")),
                                                   ("kinect_v2", ("axial_a_m", "axial_b_m", "axial_c_m",
                                                                  "axial_d_m")),
                                                   ("realsense_d435", ("subpixel_px",))) for k in ks}
    cfg = load_config(overrides={**quiet, "sensor.kinect_v2.multipath_gain": 0.0}).sensor
    ramp = np.tile(np.linspace(1.0, 1.3, W), (H, 1))  # a gentle slope: every millimetre from 1.0 to 1.3 m
    for model in ("kinect_v2", "realsense_d435"):
        d = sensor_depth(ramp, RGB, K, cfg, np.random.default_rng(0), model=model)[:, 100:380]
        assert np.array_equal(d, np.round(ramp[:, 100:380] * 1000) / 1000), model  # mm output, no steps
    d = sensor_depth(ramp, RGB, K, cfg, np.random.default_rng(0), model="kinect_v1")[:, 100:380]
    levels = np.unique(d)
    # Khoshelham & Elberink: steps of z^2 step / (f b) = 2.9 mm at 1 m, 4.9 mm at 1.3 m
    gaps = np.diff(levels)
    assert gaps.min() > 0.0028 and gaps.max() < 0.0050 and len(levels) < 90


def test_multipath_biases_concave_corners_only():
    """A bin seen from above: its floor (1.0 m) meets a wall whose top face is 0.3 m nearer. The floor
    next to the wall reads too far (by at most the cap); the flat floor far away and the wall's top
    (convex edge) get nothing."""
    sec = load_config().sensor.kinect_v2
    z = np.full((H, W), 1.0)
    z[:, :60] = 0.7
    b = multipath_bias(z, K, sec)
    assert b.min() >= 0 and b.max() <= sec.multipath_max_m + 1e-12
    assert b[:, 60:66].min() > 0.5 * sec.multipath_max_m  # the floor along the corner
    assert np.abs(b[:, 300:]).max() < 1e-9  # flat floor away from the wall (radius 5 cm = 25 px, 10 sigma)
    assert np.abs(b[:, :55]).max() < 1e-9  # the nearer (convex) side
    assert np.abs(multipath_bias(np.full((H, W), 1.2), K, sec)).max() < 1e-12  # a plane: none


def test_stereo_shadow_lies_left_of_foreground_edges_with_the_geometric_width():
    """Right imager 50 mm along +x: the background just left of a nearer object's left edge is hidden
    from it for f b (1/z_near - 1/z_far) pixels; the object's right edge casts nothing; the image's
    left border loses f b / z_far pixels."""
    z = np.full((H, W), 1.5)
    z[:, 200:300] = 1.0  # a box face 0.5 m nearer
    sh = stereo_shadow(z, F, 0.05)
    band = F * 0.05 * (1 / 1.0 - 1 / 1.5)  # 8.33 px
    cols = np.nonzero(sh[50])[0]
    left_border = cols[cols < 100]
    assert len(left_border) == int(np.ceil(F * 0.05 / 1.5 - 0.5))  # x = u - 16.7 < -0.5: u <= 16
    near_edge = cols[cols >= 100]
    assert near_edge.min() == int(np.floor(200 - band)) + 1 and near_edge.max() == 199  # u > 200 - band
    assert not sh[:, 200:].any()  # nothing on the face or right of it
    d = sensor_depth(z, RGB, K, load_config().sensor, np.random.default_rng(0), model="realsense_d435")
    assert (d[:, 192:200] == 0).all() and (d[:, 150:185] > 0).all()
    assert (d[:, 300:310] > 0).mean() > 0.7  # the right edge keeps its readings but for edge effects
    # The other models have no such band.
    for model in ("kinect_v1", "kinect_v2"):
        dd = sensor_depth(z, RGB, K, load_config().sensor, np.random.default_rng(0), model=model)
        assert (dd[:, 191:198] > 0).all(), model


@pytest.mark.parametrize("model", list(HAND_MM))
def test_same_seed_same_bytes_and_models_differ(model):
    cfg = load_config().sensor
    z = np.full((120, 160), 1.1)
    z[40:80, 50:110] = 0.9
    k = cam.intrinsics_from_fov(160, 120, 50.0)
    a = sensor_depth(z, RGB[:120, :160], k, cfg, np.random.default_rng(7), model=model)
    b = sensor_depth(z, RGB[:120, :160], k, cfg, np.random.default_rng(7), model=model)
    assert a.tobytes() == b.tobytes()
    others = [m for m in HAND_MM if m != model]
    assert all(not np.array_equal(a, sensor_depth(z, RGB[:120, :160], k, cfg, np.random.default_rng(7), model=o))
               for o in others)


def test_unknown_camera_model_is_refused():
    from parceldata.errors import ConfigError

    with pytest.raises(ConfigError, match="camera.model"):
        sensor_depth(np.full((20, 20), 1.0), RGB[:20, :20], K, load_config().sensor, np.random.default_rng(0),
                     model="kinect_v3")


def test_generated_scene_uses_its_camera_models_sensor():
    """A scene generated with camera.model realsense_d435 has the stereo band on the image's left
    border in its sensor depth (and not in the clean depth); the same seed gives the same bytes."""
    from parceldata.synth.scene import generate_scene

    cfg = load_config("tiny", overrides={"camera.model": "realsense_d435", "pick.enabled": False,
                                         "camera.tilt_deg": [0.0, 0.0]})
    g1 = generate_scene(cfg, scene_id="000000", split="train", seed=11)
    g2 = generate_scene(cfg, scene_id="000000", split="train", seed=11)
    assert g1.scene.camera.model == "realsense_d435"
    assert g1.arrays.depth.tobytes() == g2.arrays.depth.tobytes()
    f = g1.scene.camera.K[0][0]
    clean = g1.arrays.depth_clean.astype(np.float64) / 1000
    zmax = clean[clean > 0].max()
    band = int(f * 0.05 / zmax)  # at least this many columns cannot be seen by the right imager
    assert band >= 2
    assert (g1.arrays.depth[:, :band] == 0).all() and (g1.arrays.depth_clean[:, :band] > 0).mean() > 0.9
