"""The generator's configuration: nested frozen dataclasses, loaded from a preset YAML, a file and
overrides, with every key checked.

``load_config(preset, file, overrides)`` starts from ``presets/default.yaml``, applies the named
preset (a partial YAML that overrides the default), then ``file``, then ``overrides`` (a nested
dict, or dotted keys such as ``{"image.width": 160}``). An unknown key, a value of the wrong type
or one out of range raises :class:`parceldata.errors.ConfigError` naming the key and the file.
``config_to_dict`` gives the fully resolved config in JSON types; the runner stores it in the
manifest and hashes it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from parceldata import records
from parceldata.camera import CAMERA_MODELS
from parceldata.errors import ConfigError
from parceldata.labels import PickRule
from parceldata.schema import CATEGORIES

PRESET_DIR = Path(__file__).with_name("presets")
PRESETS: tuple[str, ...] = ("default", "dim", "bright", "occlusion50", "tilt45", "tiny")
LAYOUTS: tuple[str, ...] = ("bin", "pile", "pallet")
LIGHT_LEVELS: tuple[str, ...] = ("dim", "normal", "bright")

Range = tuple[float, float]
IntRange = tuple[int, int]


@dataclass(frozen=True)
class ImageConfig:
    width: int = 640
    height: int = 480


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics preset and the random pose (synth/spec.py, ``sample_camera``)."""

    model: str = "kinect_v2"  # kinect_v1 | kinect_v2 | realsense_d435: horizontal field of view
    tilt_deg: Range = (0.0, 25.0)  # angle between the optical axis and world -z
    yaw_deg: Range = (0.0, 360.0)  # azimuth of the image's up direction in the world
    frame_fill: Range = (0.75, 0.95)  # share of the image's short side the workspace diagonal spans
    look_at_jitter_m: float = 0.03  # random offset of the look-at point from the workspace centre
    near_m: float = 0.05
    far_m: float = 6.0


@dataclass(frozen=True)
class LightingConfig:
    """A directional light; ``lumens`` is a bulb analogue scaled against ``reference_lumens``."""

    level: str = "normal"  # dim | normal | bright (recorded in the scene's conditions)
    lumens: Range = (800.0, 1200.0)  # seed 003: 450 lm (dim) and 1600 lm (bright)
    reference_lumens: float = 1000.0  # lumens at which the coefficients below apply unscaled
    ambient: float = 0.45
    diffuse: float = 0.55
    specular: float = 0.12
    elevation_deg: Range = (35.0, 85.0)  # light direction above the horizon
    color_jitter: float = 0.08  # per-channel deviation of the light colour from white
    shadows: bool = True


@dataclass(frozen=True)
class ParcelsConfig:
    count: IntRange = (6, 14)  # parcels per scene (the papers' scenes hold at least 6)
    categories: dict[str, float] = field(default_factory=lambda: {
        "box": 0.55, "pouch": 0.2, "envelope": 0.12, "bubble_mailer": 0.13})
    size_jitter: float = 0.1  # relative jitter of the catalogue sizes (synth/assets.py)
    texture_px: int = 128  # side of each tile of a parcel's texture atlas


@dataclass(frozen=True)
class LayoutConfig:
    shares: dict[str, float] = field(default_factory=lambda: {"bin": 0.4, "pile": 0.35, "pallet": 0.25})
    drop_height_m: Range = (0.05, 0.12)  # gap between successive dropped parcels


@dataclass(frozen=True)
class PhysicsConfig:
    timestep_s: float = 1.0 / 240.0
    solver_iterations: int = 20
    max_settle_steps: int = 1500  # step cap of drop-and-settle
    drop_interval_steps: int = 150  # at most this many steps between releasing one dropped parcel and the next
    check_every: int = 20  # steps between rest checks
    rest_linear_mps: float = 0.01  # every body below this speed ...
    rest_angular_rps: float = 0.15  # ... and this angular speed counts as at rest
    rest_checks: int = 2  # consecutive at-rest checks needed
    explode_speed_mps: float = 4.0  # any body faster than this after the drop: exploded
    penetration_tol_m: float = 0.006  # deeper contacts than this: interpenetrating
    workspace_margin_m: float = 0.05  # a parcel centre this far outside the support: out of workspace
    max_attempts: int = 12  # deterministic resamples before giving up
    # Contact and damping (PyBullet changeDynamics); a parcel's lateral friction and restitution are
    # per material (synth/spec.py).
    support_friction: float = 0.6  # lateral friction of the bin, the pallet and the platform
    spinning_friction: float = 0.002  # parcels' torsional friction about the contact normal
    rolling_friction: float = 0.0005  # parcels' rolling friction
    linear_damping: float = 0.04  # parcels' velocity damping
    angular_damping: float = 0.04


@dataclass(frozen=True)
class StructuredLightConfig:
    """``kinect_v1`` (PrimeSense structured light), synth/sensor.py.

    Axial noise after Nguyen, Izadi & Lovell 2012 (3DIMPVT), their Kinect fit:
    sigma_z = a + b (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2, metres (z in m, theta in rad).
    Disparity quantisation z = f b / d, d on a 1/8-pixel grid (Khoshelham & Elberink 2012, Sensors 12(2)).
    """

    axial_a_m: float = 0.0012
    axial_b_m: float = 0.0019  # per m^2
    axial_z0_m: float = 0.4
    axial_c_m: float = 0.0001  # m^1.5, divided by sqrt(z), times theta^2 / (pi/2 - theta)^2
    quantization: str = "disparity"  # disparity (structured light) | mm
    focal_baseline_px_m: float = 43.5  # f * b of the disparity model (Kinect v1: 580 px * 0.075 m)
    disparity_step_px: float = 0.125  # 1/8 pixel sub-pixel disparity (Khoshelham & Elberink 2012)
    min_range_m: float = 0.4
    max_range_m: float = 4.5


@dataclass(frozen=True)
class TimeOfFlightConfig:
    """``kinect_v2`` (continuous-wave time of flight), synth/sensor.py.

    Axial noise after Fankhauser et al. 2015 ("Kinect v2 for Mobile Robot Navigation: Evaluation and
    Modeling", ICAR), their indoor fit in mm with z in m and theta in rad:
    sigma_z = 1.5 - 0.5 z + 0.3 z^2 + 0.1 z^(3/2) theta^2 / (pi/2 - theta)^2, i.e. nearly flat
    (1.3-1.6 mm over 0.6-1.8 m) and rising at grazing incidence. No disparity steps (millimetre
    output). Multipath in concave corners: a documented approximation (synth/sensor.py).
    """

    axial_a_m: float = 0.0015
    axial_b_m: float = -0.0005  # per m
    axial_c_m: float = 0.0003  # per m^2
    axial_d_m: float = 0.0001  # per m^1.5, times theta^2 / (pi/2 - theta)^2
    multipath_gain: float = 0.1  # bias = gain * how far a pixel lies behind its neighbourhood's mean depth
    multipath_radius_m: float = 0.05  # neighbourhood (Gaussian sigma) on the surface, metres
    multipath_max_m: float = 0.01  # cap of the multipath bias (about 1 cm)
    min_range_m: float = 0.5  # Kinect v2 operating range 0.5-4.5 m
    max_range_m: float = 4.5


@dataclass(frozen=True)
class ActiveStereoConfig:
    """``realsense_d435`` (active infrared stereo), synth/sensor.py.

    RMS depth error = z^2 * subpixel / (f * baseline) (Intel, "Tuning depth cameras for best
    performance", D400 series; D435 baseline 50 mm, subpixel about 0.08 for a well-textured scene);
    f is the depth image's focal length in pixels. Holes where the second imager (``baseline_m``
    along the camera's +x) or the projector (``projector_offset_m`` along +x) does not see the point.
    """

    baseline_m: float = 0.05
    subpixel_px: float = 0.08
    projector_offset_m: float = 0.025  # the emitter sits between the two imagers
    min_range_m: float = 0.2  # D435 min-Z is about 0.1-0.2 m depending on resolution
    max_range_m: float = 10.0


@dataclass(frozen=True)
class SensorConfig:
    """Depth sensor models, one per camera model (synth/sensor.py), the effects they share, and RGB noise.

    The scene's ``camera.model`` picks the section: ``kinect_v1``, ``kinect_v2`` or ``realsense_d435``.
    """

    enabled: bool = True
    edge_threshold_m: float = 0.02  # a depth jump larger than this between neighbours is an edge
    flying_pixel_prob: float = 0.35  # edge pixel takes a mix of fore- and background depth
    edge_dropout_prob: float = 0.25  # edge pixel gives no reading
    dark_threshold: float = 0.12  # luminance in [0, 1] below which a surface is dark
    dark_dropout_prob: float = 0.7
    grazing_deg: float = 78.0  # incidence angles beyond this give no reading
    rgb_noise_std: float = 2.0  # 8-bit levels at the reference lumens; grows as 1/sqrt(lumens)
    kinect_v1: StructuredLightConfig = field(default_factory=StructuredLightConfig)
    kinect_v2: TimeOfFlightConfig = field(default_factory=TimeOfFlightConfig)
    realsense_d435: ActiveStereoConfig = field(default_factory=ActiveStereoConfig)

    def model(self, name: str) -> StructuredLightConfig | TimeOfFlightConfig | ActiveStereoConfig:
        """The section of camera model ``name``."""
        if name not in CAMERA_MODELS:
            raise ConfigError(f"no sensor model for camera model {name!r}; known: {', '.join(CAMERA_MODELS)}",
                              field="camera.model")
        return getattr(self, name)


@dataclass(frozen=True)
class PickConfig:
    """Physics-checked pick labels (synth/pick.py)."""

    enabled: bool = True
    lift_height_m: float = 0.08
    lift_steps: int = 48
    hold_steps: int = 24
    resettle_steps: int = 24
    solver_iterations: int = 15  # in the trials' world (physics.solver_iterations settles the scene)
    max_force_n: float = 300.0  # the suction constraint's force limit
    max_translation_mm: float = 10.0  # palletizing_stability_benchmark: stable within 10 mm ...
    max_rotation_deg: float = 10.0  # ... and 10 degrees
    pick_order: bool = True
    max_order_trials: int = 40  # lift trials spent on pick_order at most


@dataclass(frozen=True)
class GripperConfig:
    """The suction gripper (synth/gripper.py), shared by the pick labels and the pick test.

    Defaults: a 30 mm bellows cup (the labels' cup) on a vacuum of 70 kPa below ambient, a common
    working point of vacuum ejectors (about 50 N of holding force on 30 mm).
    """

    cup_diameter_m: float = 0.03
    bellows_compliance_m: float = 0.006  # axial stroke the bellows takes up across the rim (a tilt, a bump)
    pressure_kpa: float = 70.0  # vacuum below ambient; holding force = pressure x cup area
    seal_tolerance_m: float = 0.0015  # rim samples' largest distance from the rim's best-fit plane
    flatness_m: float = 0.003  # surface inside the cup: largest distance from the rim's plane
    friction: float = 0.5  # cup-surface friction against a shear load (tilted faces)
    rim_samples: int = 24  # rays round the rim (and half as many on a ring at half the radius)
    approach_m: float = 0.5  # length of the straight approach along -normal checked for obstacles
    lift_height_m: float = 0.10  # pick test: lift straight up this far ...
    lift_accel_mps2: float = 3.0  # ... on a smooth profile with this peak acceleration
    hold_steps: int = 24  # pick test: steps held at the top before the transfer
    follow_tolerance_m: float = 0.01  # the parcel "follows the cup" while its grasp point stays this close
    place_zone: tuple[float, float, float] = (1.8, 0.0, 0.0)  # conveyor top centre (x, y, z), world; outside the bin
    place_zone_half_m: tuple[float, float] = (0.3, 0.6)  # half extents of the belt (x across, y along it)
    place_settle_steps: int = 120


@dataclass(frozen=True)
class OcclusionConfig:
    """Planted occluders for the occlusion suite (seed 003: targets about 50 % occluded)."""

    target_degree: float | None = None  # visible share of each target's face; None: no occluders
    targets: int = 2


@dataclass(frozen=True)
class GeneratorConfig:
    suite: str = "default"
    renderer: str = "tiny"  # tiny (ER_TINY_RENDERER, CPU) | egl (hardware OpenGL through EGL)
    image: ImageConfig = field(default_factory=ImageConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    parcels: ParcelsConfig = field(default_factory=ParcelsConfig)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    labels: PickRule = field(default_factory=PickRule)  # the pickable rule, shared with the importers
    pick: PickConfig = field(default_factory=PickConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)
    occlusion: OcclusionConfig = field(default_factory=OcclusionConfig)
    splits: dict[str, float] = field(default_factory=lambda: {"train": 0.8, "val": 0.1, "test": 0.1})


# ------------------------------------------------------------------------------------ loading ---

def load_config(preset: str | None = None, file: str | Path | None = None,
                overrides: dict | None = None) -> GeneratorConfig:
    """Resolve default <- preset <- file <- overrides into a checked GeneratorConfig."""
    if preset is not None and preset not in PRESETS:
        raise ConfigError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}", field="preset")
    data: dict = {}
    _merge(data, _read_yaml(PRESET_DIR / "default.yaml"), "default.yaml", "")
    if preset not in (None, "default"):
        _merge(data, _read_yaml(PRESET_DIR / f"{preset}.yaml"), f"{preset}.yaml", "")
    if file is not None:
        _merge(data, _read_yaml(Path(file)), str(file), "")
    if overrides:
        _merge(data, _expand_dotted(overrides), "overrides", "")
    src = str(file) if file is not None else (f"preset {preset}" if preset else "preset default")
    if overrides:
        src += " with overrides"
    cfg = _build(GeneratorConfig, data, src, "")
    _check(cfg, src)
    return cfg


def config_to_dict(cfg: GeneratorConfig) -> dict:
    """The fully resolved config as JSON types (tuples become lists)."""
    return records.to_dict(cfg)


def config_from_dict(data: dict, *, source: str = "config") -> GeneratorConfig:
    """Rebuild a config from :func:`config_to_dict` output (every key checked)."""
    cfg = _build(GeneratorConfig, data, source, "")
    _check(cfg, source)
    return cfg


def _read_yaml(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("config file is missing", file=path) from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"config file is not UTF-8 text ({e.reason} at byte {e.start})", file=path) from None
    except OSError as e:  # a folder, no permission, ...
        raise ConfigError(f"config file cannot be read ({e.strerror or e})", file=path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"malformed YAML: {e}", file=path) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"the top level must be a mapping, got {type(data).__name__}", file=path)
    return data


def _expand_dotted(overrides: dict) -> dict:
    out: dict = {}
    for key, value in overrides.items():
        parts = str(key).split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {key!r} conflicts with another override", field=str(key))
        if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
            _merge(node[parts[-1]], value, "overrides", str(key))
        else:
            node[parts[-1]] = value
    return out


# Keys whose values are free-form mappings (replaced whole, not merged key by key).
_MAPPING_KEYS = {"parcels.categories", "layout.shares", "splits"}


def _merge(dst: dict, src: dict, source: str, prefix: str) -> None:
    for k, v in src.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and isinstance(dst.get(k), dict) and key not in _MAPPING_KEYS:
            _merge(dst[k], v, source, key)
        else:
            dst[k] = v


def _build(tp: Any, value: Any, source: str, key: str) -> Any:
    """Type-checked construction through the project's one strict converter
    (:func:`parceldata.records.from_dict`): unknown keys, wrong types and non-finite numbers raise
    ConfigError naming the dotted key and the source. Ranges ``[min, max]`` must be ordered."""
    obj = records.from_dict(tp, value, file=source, path=key, error=ConfigError)
    _check_ranges(obj, source, key)
    return obj


def _check_ranges(obj: Any, source: str, key: str) -> None:
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            _check_ranges(getattr(obj, f.name), source, f"{key}.{f.name}" if key else f.name)
    elif isinstance(obj, tuple) and len(obj) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in obj) and obj[0] > obj[1]:
        raise ConfigError(f"range [{obj[0]}, {obj[1]}] has its minimum above its maximum", file=source, field=key)


def _check(cfg: GeneratorConfig, source: str) -> None:
    """Range and vocabulary checks that types alone cannot express."""
    def need(ok: bool, key: str, msg: str) -> None:
        if not ok:
            raise ConfigError(msg, file=source, field=key)

    need(cfg.renderer in ("tiny", "egl"), "renderer", f"is {cfg.renderer!r}; use 'tiny' or 'egl'")
    need(16 <= cfg.image.width <= 4096, "image.width", "must be in 16..4096 pixels")
    need(16 <= cfg.image.height <= 4096, "image.height", "must be in 16..4096 pixels")
    need(cfg.camera.model in CAMERA_MODELS, "camera.model",
         f"is {cfg.camera.model!r}; known: {', '.join(CAMERA_MODELS)}")
    need(0.0 <= cfg.camera.tilt_deg[0] and cfg.camera.tilt_deg[1] <= 60.0, "camera.tilt_deg",
         "must lie within [0, 60] degrees")
    need(0.1 <= cfg.camera.frame_fill[0] and cfg.camera.frame_fill[1] <= 1.5, "camera.frame_fill",
         "must lie within [0.1, 1.5]")
    need(0 < cfg.camera.near_m < cfg.camera.far_m, "camera.near_m", "must be positive and below far_m")
    need(cfg.lighting.level in LIGHT_LEVELS, "lighting.level",
         f"is {cfg.lighting.level!r}; known: {', '.join(LIGHT_LEVELS)}")
    need(cfg.lighting.lumens[0] > 0, "lighting.lumens", "must be positive")
    need(cfg.lighting.reference_lumens > 0, "lighting.reference_lumens", "must be positive")
    need(0.0 <= cfg.lighting.elevation_deg[0] and cfg.lighting.elevation_deg[1] <= 90.0,
         "lighting.elevation_deg", "must lie within [0, 90] degrees")
    need(1 <= cfg.parcels.count[0] and cfg.parcels.count[1] <= 60, "parcels.count", "must lie within [1, 60]")
    for name, w in cfg.parcels.categories.items():
        need(name in CATEGORIES, f"parcels.categories.{name}",
             f"unknown category; known: {', '.join(CATEGORIES)}")
        need(w >= 0, f"parcels.categories.{name}", "weights must be >= 0")
    need(sum(cfg.parcels.categories.values()) > 0, "parcels.categories", "needs a positive weight")
    need(16 <= cfg.parcels.texture_px <= 1024, "parcels.texture_px", "must be in 16..1024")
    need(0 <= cfg.parcels.size_jitter < 0.5, "parcels.size_jitter", "must lie in [0, 0.5)")
    for name, w in cfg.layout.shares.items():
        need(name in LAYOUTS, f"layout.shares.{name}", f"unknown layout; known: {', '.join(LAYOUTS)}")
        need(w >= 0, f"layout.shares.{name}", "shares must be >= 0")
    need(sum(cfg.layout.shares.values()) > 0, "layout.shares", "needs a positive share")
    ph = cfg.physics
    need(0 < ph.timestep_s <= 0.02, "physics.timestep_s", "must lie in (0, 0.02] seconds")
    need(ph.max_settle_steps >= ph.check_every >= 1, "physics.max_settle_steps",
         "must be >= physics.check_every >= 1")
    need(ph.max_attempts >= 1, "physics.max_attempts", "must be >= 1")
    need(ph.drop_interval_steps >= 0, "physics.drop_interval_steps", "must be >= 0")
    need(ph.solver_iterations >= 1, "physics.solver_iterations", "must be >= 1")
    need(ph.rest_checks >= 1, "physics.rest_checks", "must be >= 1")
    need(cfg.sensor.kinect_v1.quantization in ("disparity", "mm"), "sensor.kinect_v1.quantization",
         f"is {cfg.sensor.kinect_v1.quantization!r}; use 'disparity' or 'mm'")
    for k in ("flying_pixel_prob", "edge_dropout_prob", "dark_dropout_prob"):
        need(0.0 <= getattr(cfg.sensor, k) <= 1.0, f"sensor.{k}", "must be a probability in [0, 1]")
    need(cfg.sensor.flying_pixel_prob + cfg.sensor.edge_dropout_prob <= 1.0, "sensor.edge_dropout_prob",
         "flying_pixel_prob + edge_dropout_prob must not exceed 1")
    for name in CAMERA_MODELS:
        sec = cfg.sensor.model(name)
        need(0 < sec.min_range_m < sec.max_range_m, f"sensor.{name}.min_range_m",
             "must be positive and below max_range_m")
    sl, tof, st = cfg.sensor.kinect_v1, cfg.sensor.kinect_v2, cfg.sensor.realsense_d435
    need(sl.focal_baseline_px_m > 0 and sl.disparity_step_px > 0, "sensor.kinect_v1.focal_baseline_px_m",
         "focal_baseline_px_m and disparity_step_px must be positive")
    need(tof.multipath_gain >= 0 and tof.multipath_radius_m > 0 and tof.multipath_max_m >= 0,
         "sensor.kinect_v2.multipath_gain", "multipath_gain and multipath_max_m must be >= 0, multipath_radius_m > 0")
    need(st.baseline_m > 0, "sensor.realsense_d435.baseline_m", "must be positive")
    need(st.subpixel_px >= 0, "sensor.realsense_d435.subpixel_px", "must not be negative")
    for key in ("support_friction", "spinning_friction", "rolling_friction", "linear_damping", "angular_damping"):
        need(getattr(cfg.physics, key) >= 0, f"physics.{key}", "must not be negative")
    need(cfg.labels.cup_diameter_m > 0, "labels.cup_diameter_m", "must be positive")
    need(0 < cfg.labels.picking_rect_scale <= 1, "labels.picking_rect_scale", "must lie in (0, 1]")
    need(0 <= cfg.labels.min_occlusion_degree <= 1, "labels.min_occlusion_degree", "must lie in [0, 1]")
    pk = cfg.pick
    need(pk.lift_steps >= 1 and pk.hold_steps >= 0 and pk.resettle_steps >= 0, "pick.lift_steps",
         "lift_steps must be >= 1, hold_steps and resettle_steps >= 0")
    need(pk.solver_iterations >= 1, "pick.solver_iterations", "must be >= 1")
    need(pk.max_translation_mm > 0 and pk.max_rotation_deg > 0, "pick.max_translation_mm",
         "the stability thresholds must be positive")
    g = cfg.gripper
    for key in ("cup_diameter_m", "pressure_kpa", "seal_tolerance_m", "flatness_m", "approach_m", "lift_height_m",
                "lift_accel_mps2", "follow_tolerance_m"):
        need(getattr(g, key) > 0, f"gripper.{key}", "must be positive")
    need(g.bellows_compliance_m >= 0 and g.friction >= 0, "gripper.bellows_compliance_m",
         "compliance and friction must not be negative")
    need(g.rim_samples >= 8, "gripper.rim_samples", "must be >= 8")
    need(g.hold_steps >= 0 and g.place_settle_steps >= 1, "gripper.hold_steps",
         "hold_steps must be >= 0 and place_settle_steps >= 1")
    need(min(g.place_zone_half_m) > 0, "gripper.place_zone_half_m", "must be positive")
    if cfg.occlusion.target_degree is not None:
        need(0.05 <= cfg.occlusion.target_degree <= 0.95, "occlusion.target_degree",
             "must lie in [0.05, 0.95]")
    need(cfg.occlusion.targets >= 0, "occlusion.targets", "must be >= 0")
    need(set(cfg.splits) <= {"train", "val", "test"}, "splits", "split names must be train, val and test")
    need(all(v >= 0 for v in cfg.splits.values()) and abs(sum(cfg.splits.values()) - 1.0) < 1e-6, "splits",
         "fractions must be >= 0 and sum to 1")
