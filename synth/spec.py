"""The scene as plain, serialisable data (kubric's "scene as data, simulator as adapter").

:func:`sample_scene_spec` draws a :class:`SceneSpec` (support, parcels with their drop poses,
camera, light) from a config and a ``numpy.random.Generator``; nothing here touches PyBullet, so
the spec can be tested, printed and stored on its own (``parceldata.records.to_dict`` turns it into
JSON types). ``synth/sim.py`` consumes it.

Frames: world z-up, metres; the support's top surface is at ``support.floor_z``. Parcel poses are
the parcel frame's origin (the centre of its mesh's bounding box) and an xyzw quaternion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from parceldata.synth.config import GeneratorConfig
from scipy.spatial.transform import Rotation

from parceldata import camera as cam

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat = tuple[tuple[float, ...], ...]

# Express-box catalogue, metres (L, W, H): the Chinese postal standard cartons No. 1-12
# (the boxes of the papers' Chinese express scenes, seeds 000, 001 and 004).
BOX_CATALOGUE: tuple[Vec3, ...] = (
    (0.530, 0.290, 0.370), (0.530, 0.230, 0.290), (0.430, 0.210, 0.270), (0.350, 0.190, 0.230),
    (0.290, 0.170, 0.190), (0.260, 0.150, 0.180), (0.230, 0.130, 0.160), (0.210, 0.110, 0.140),
    (0.195, 0.105, 0.135), (0.175, 0.095, 0.115), (0.145, 0.085, 0.105), (0.130, 0.080, 0.090))
# Which catalogue numbers (0-based slice) fit each layout's workspace.
BOX_RANGE: dict[str, tuple[int, int]] = {"bin": (4, 12), "pile": (2, 12), "pallet": (1, 9)}
# Soft parcels: flat footprint (L, W) and full thickness range, metres.
SOFT_CATALOGUE: dict[str, tuple[tuple[tuple[float, float], ...], tuple[float, float]]] = {
    "pouch": (((0.35, 0.25), (0.42, 0.28), (0.30, 0.20), (0.25, 0.17)), (0.03, 0.08)),
    "envelope": (((0.33, 0.23), (0.35, 0.25), (0.23, 0.16), (0.32, 0.24)), (0.004, 0.008)),
    "bubble_mailer": (((0.23, 0.18), (0.27, 0.22), (0.35, 0.26), (0.21, 0.15)), (0.010, 0.025)),
}
# Density (kg/m^3 of the bounding volume) and friction per material.
DENSITY: dict[str, tuple[float, float]] = {"box": (80.0, 300.0), "pouch": (150.0, 400.0),
                                           "envelope": (250.0, 600.0), "bubble_mailer": (120.0, 300.0)}
FRICTION: dict[str, float] = {"box": 0.6, "pouch": 0.5, "envelope": 0.5, "bubble_mailer": 0.55}


@dataclass(frozen=True)
class ShapeSpec:
    """A parcel's geometry. ``box``: a cuboid of ``extents_m``. ``pillow``: two sheets over a
    rectangular seam of footprint extents_m[0] x extents_m[1], of full thickness extents_m[2]
    before wrinkles (synth/assets.py builds the mesh)."""

    kind: str  # box | pillow
    extents_m: Vec3
    sag: float = 0.0  # pillow: central dip of the top sheet, share of its height
    flatness: float = 4.0  # pillow: exponent of the edge profile (larger = flatter top)
    wrinkle_amp_m: float = 0.0
    wrinkles: tuple[tuple[float, float, float, float], ...] = ()  # (kx, ky [rad/m], phase, weight)


@dataclass(frozen=True)
class TextureSpec:
    """A procedural texture; ``seed`` drives the drawing of barcodes and text blocks."""

    seed: int
    material: str  # cardboard | poly | paper | bubble
    base_rgb: Vec3  # [0, 1]
    tape: bool
    tape_rgb: Vec3
    label: bool
    logo: bool
    logo_rgb: Vec3


@dataclass(frozen=True)
class ParcelSpec:
    instance_id: int  # >= 1, also its value in instances.png
    category: str
    shape: ShapeSpec
    texture: TextureSpec
    mass_kg: float
    friction: float
    restitution: float
    position: Vec3  # initial position of the parcel frame, world (for a dropped parcel: x, y and a nominal z)
    quaternion_xyzw: Quat
    drop_gap_m: float | None = None  # dropped parcels: released this far above what lies below, in turn


@dataclass(frozen=True)
class StaticBox:
    centre: Vec3
    half_extents: Vec3
    rgb: Vec3


@dataclass(frozen=True)
class SupportSpec:
    kind: str  # bin (tote) | platform (conveyor) | pallet
    boxes: tuple[StaticBox, ...]
    floor_z: float  # height of the surface parcels rest on
    workspace_min: tuple[float, float]  # xy of the area parcels must stay in
    workspace_max: tuple[float, float]
    wall_top_z: float  # top of the walls (bin) or of the floor


@dataclass(frozen=True)
class CameraSpec:
    model: str
    K: Mat
    width: int
    height: int
    T_world_cam: Mat
    tilt_deg: float
    near_m: float
    far_m: float


@dataclass(frozen=True)
class LightSpec:
    level: str
    lumens: float
    direction_world: Vec3  # unit vector from the scene towards the light
    color: Vec3
    ambient: float
    diffuse: float
    specular: float
    shadows: bool


@dataclass(frozen=True)
class SceneSpec:
    layout: str  # bin | pile | pallet
    suite: str
    support: SupportSpec
    parcels: tuple[ParcelSpec, ...]
    camera: CameraSpec
    light: LightSpec
    rgb_noise_std: float  # 8-bit levels, already scaled for the light


# ------------------------------------------------------------------------------------ sampling ---

def sample_scene_spec(cfg: GeneratorConfig, rng: np.random.Generator) -> SceneSpec:
    """Draw one scene: layout, support, parcels (with drop poses), camera and light."""
    layout = _choice(rng, cfg.layout.shares)
    support = _sample_support(layout, rng)
    n = int(rng.integers(cfg.parcels.count[0], cfg.parcels.count[1] + 1))
    if layout == "pallet":
        parcels = _pallet_parcels(cfg, rng, support, n)
    else:
        cats = [_choice(rng, cfg.parcels.categories) for _ in range(n)]
        parcels = _dropped_parcels(cfg, rng, support, layout, cats, first_id=1,
                                   base_z=support.floor_z)
    camera = sample_camera(cfg, rng, support)
    light = sample_light(cfg, rng)
    noise = cfg.sensor.rgb_noise_std * math.sqrt(cfg.lighting.reference_lumens / light.lumens)
    return SceneSpec(layout=layout, suite=cfg.suite, support=support, parcels=tuple(parcels), camera=camera,
                     light=light, rgb_noise_std=float(noise))


def _choice(rng: np.random.Generator, weights: dict[str, float]) -> str:
    names = sorted(weights)  # sorted: the draw must not depend on the YAML's key order
    w = np.array([weights[k] for k in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _f3(v) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


def _sample_support(layout: str, rng: np.random.Generator) -> SupportSpec:
    if layout == "bin":
        # A large tote or bin (800 x 600 mm inside, walls 300-400 mm), size jittered.
        lx, ly = 0.80 * rng.uniform(0.9, 1.1), 0.60 * rng.uniform(0.9, 1.1)
        wall_h, t = rng.uniform(0.3, 0.4), 0.015
        rgb = _f3(rng.choice(np.array([[0.15, 0.3, 0.6], [0.35, 0.35, 0.38], [0.1, 0.1, 0.12],
                                       [0.7, 0.2, 0.15]])) * rng.uniform(0.85, 1.15))
        rgb = _f3(np.clip(rgb, 0, 1))
        boxes = (StaticBox((0.0, 0.0, -0.01), (lx / 2 + t, ly / 2 + t, 0.01), rgb),
                 StaticBox((lx / 2 + t / 2, 0.0, wall_h / 2), (t / 2, ly / 2 + t, wall_h / 2), rgb),
                 StaticBox((-lx / 2 - t / 2, 0.0, wall_h / 2), (t / 2, ly / 2 + t, wall_h / 2), rgb),
                 StaticBox((0.0, ly / 2 + t / 2, wall_h / 2), (lx / 2, t / 2, wall_h / 2), rgb),
                 StaticBox((0.0, -ly / 2 - t / 2, wall_h / 2), (lx / 2, t / 2, wall_h / 2), rgb))
        return SupportSpec("bin", boxes, 0.0, (-lx / 2, -ly / 2), (lx / 2, ly / 2), float(wall_h))
    if layout == "pile":
        # A conveyor or platform section, dark belt or grey steel.
        lx, ly = rng.uniform(1.0, 1.2), rng.uniform(0.8, 0.9)
        rgb = _f3(np.clip(rng.choice(np.array([[0.08, 0.08, 0.09], [0.45, 0.46, 0.48], [0.2, 0.35, 0.25]]))
                          * rng.uniform(0.85, 1.15), 0, 1))
        boxes = (StaticBox((0.0, 0.0, -0.02), (lx / 2, ly / 2, 0.02), rgb),)
        return SupportSpec("platform", boxes, 0.0, (-lx / 2, -ly / 2), (lx / 2, ly / 2), 0.0)
    # A EUR pallet, 1200 x 800 x 144 mm: 5 top boards over 9 blocks (one static box each).
    wood = _f3(np.clip(np.array([0.72, 0.58, 0.40]) * rng.uniform(0.85, 1.1), 0, 1))
    top_z, board_t = 0.144, 0.022
    boards = []
    for y in (-0.3275, -0.16375, 0.0, 0.16375, 0.3275):
        w = 0.145 if abs(y) in (0.3275, 0.0) else 0.1
        boards.append(StaticBox((0.0, y, top_z - board_t / 2), (0.6, w / 2, board_t / 2), wood))
    block_h = top_z - board_t
    for x in (-0.5275, 0.0, 0.5275):
        for y in (-0.3275, 0.0, 0.3275):
            boards.append(StaticBox((x, y, block_h / 2), (0.0725, 0.05, block_h / 2), _f3(np.array(wood) * 0.9)))
    return SupportSpec("pallet", tuple(boards), top_z, (-0.6, -0.4), (0.6, 0.4), top_z)


def sample_shape(category: str, layout: str, cfg: GeneratorConfig, rng: np.random.Generator) -> ShapeSpec:
    j = cfg.parcels.size_jitter
    if category == "box":
        lo, hi = BOX_RANGE[layout]
        size = np.array(BOX_CATALOGUE[int(rng.integers(lo, hi))]) * rng.uniform(1 - j, 1 + j, 3)
        return ShapeSpec("box", _f3(size))
    sizes, (t_lo, t_hi) = SOFT_CATALOGUE[category]
    l, w = np.array(sizes[int(rng.integers(len(sizes)))]) * rng.uniform(1 - j, 1 + j, 2)
    t = rng.uniform(t_lo, t_hi)
    n_waves = int(rng.integers(2, 5))
    waves = tuple((float(rng.uniform(-60, 60)), float(rng.uniform(-60, 60)), float(rng.uniform(0, 2 * np.pi)),
                   float(rng.uniform(0.3, 1.0))) for _ in range(n_waves))
    if category == "pouch":
        return ShapeSpec("pillow", (float(l), float(w), float(t)), sag=float(rng.uniform(0.0, 0.25)),
                         flatness=float(rng.uniform(2.5, 5.0)), wrinkle_amp_m=float(rng.uniform(0.001, 0.005)),
                         wrinkles=waves)
    if category == "envelope":
        return ShapeSpec("pillow", (float(l), float(w), float(t)), sag=0.0,
                         flatness=float(rng.uniform(8.0, 14.0)), wrinkle_amp_m=float(rng.uniform(0.0, 0.0008)),
                         wrinkles=waves)
    return ShapeSpec("pillow", (float(l), float(w), float(t)), sag=float(rng.uniform(0.0, 0.1)),
                     flatness=float(rng.uniform(5.0, 9.0)), wrinkle_amp_m=float(rng.uniform(0.0005, 0.002)),
                     wrinkles=waves)


def sample_texture(category: str, rng: np.random.Generator) -> TextureSpec:
    seed = int(rng.integers(0, 2**31 - 1))
    if category == "box":
        # Kraft cardboard: hue 25-38 deg, mid saturation, varied brightness; some white boxes.
        if rng.random() < 0.15:
            base = np.array([0.9, 0.9, 0.88]) * rng.uniform(0.85, 1.0)
        else:
            h, s, v = rng.uniform(25, 38) / 360, rng.uniform(0.35, 0.6), rng.uniform(0.5, 0.85)
            base = _hsv_to_rgb(h, s, v)
        material, tape = "cardboard", bool(rng.random() < 0.85)
    elif category == "pouch":
        palette = np.array([[0.85, 0.85, 0.85], [0.15, 0.15, 0.17], [0.55, 0.57, 0.6], [0.2, 0.35, 0.7],
                            [0.85, 0.45, 0.6], [0.9, 0.9, 0.95]])
        base = palette[int(rng.integers(len(palette)))] * rng.uniform(0.85, 1.1)
        material, tape = "poly", bool(rng.random() < 0.2)
    elif category == "envelope":
        palette = np.array([[0.95, 0.95, 0.93], [0.78, 0.66, 0.45], [0.88, 0.8, 0.6], [0.6, 0.75, 0.9]])
        base = palette[int(rng.integers(len(palette)))] * rng.uniform(0.9, 1.05)
        material, tape = "paper", False
    else:
        palette = np.array([[0.95, 0.85, 0.35], [0.95, 0.95, 0.95], [0.75, 0.77, 0.8], [0.9, 0.6, 0.7]])
        base = palette[int(rng.integers(len(palette)))] * rng.uniform(0.9, 1.05)
        material, tape = "bubble", False
    tape_rgb = rng.choice(np.array([[0.8, 0.65, 0.4], [0.93, 0.93, 0.9], [0.75, 0.2, 0.15], [0.2, 0.4, 0.8]]))
    logo_rgb = _hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.6, 1.0), rng.uniform(0.4, 0.9))
    return TextureSpec(seed=seed, material=material, base_rgb=_f3(np.clip(base, 0, 1)), tape=tape,
                       tape_rgb=_f3(tape_rgb), label=bool(rng.random() < 0.9), logo=bool(rng.random() < 0.5),
                       logo_rgb=_f3(logo_rgb))


def _hsv_to_rgb(h: float, s: float, v: float) -> np.ndarray:
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    return np.array([(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i])


def make_parcel(instance_id: int, category: str, shape: ShapeSpec, texture: TextureSpec,
                rng: np.random.Generator, position: Vec3, quaternion_xyzw: Quat,
                drop_gap_m: float | None = None) -> ParcelSpec:
    """Mass from the bounding volume and a density drawn per material; friction per material."""
    vol = float(np.prod(shape.extents_m)) * (1.0 if shape.kind == "box" else 0.6)
    lo, hi = DENSITY[category]
    mass = max(0.02, vol * rng.uniform(lo, hi))
    return ParcelSpec(instance_id=instance_id, category=category, shape=shape, texture=texture,
                      mass_kg=float(mass), friction=FRICTION[category], restitution=0.05,
                      position=_f3(position), quaternion_xyzw=tuple(float(x) for x in quaternion_xyzw),
                      drop_gap_m=None if drop_gap_m is None else float(drop_gap_m))


def _random_orientation(shape: ShapeSpec, rng: np.random.Generator) -> Rotation:
    """Yaw, a random face down for boxes (or upside-down for soft parcels), a small tilt."""
    yaw = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi))
    if shape.kind == "box":
        k = int(rng.integers(6))
        base = Rotation.from_euler("xyz", [(0, 0, 0), (np.pi, 0, 0), (np.pi / 2, 0, 0), (-np.pi / 2, 0, 0),
                                           (0, np.pi / 2, 0), (0, -np.pi / 2, 0)][k])
    else:
        base = Rotation.from_euler("x", np.pi if rng.random() < 0.3 else 0.0)
    tilt = Rotation.from_rotvec(np.r_[rng.normal(0, 0.12, 2), 0.0])
    return tilt * yaw * base


def _dropped_parcels(cfg: GeneratorConfig, rng: np.random.Generator, support: SupportSpec, layout: str,
                     cats: list[str], *, first_id: int, base_z: float) -> list[ParcelSpec]:
    """Parcels dropped one above the other: a heap in a bin, or a loose pile on a platform."""
    (x0, y0), (x1, y1) = support.workspace_min, support.workspace_max
    if layout == "pallet":  # soft parcels ride on top of the load, away from the pallet's edges
        x0, y0, x1, y1 = 0.6 * x0, 0.6 * y0, 0.6 * x1, 0.6 * y1
    out = []
    placed: list[tuple[float, float, float, float, float]] = []  # (xmin, ymin, xmax, ymax, top z)
    for k, cat in enumerate(cats):
        shape = sample_shape(cat, layout, cfg, rng)
        rot = _random_orientation(shape, rng)
        ext = np.abs(rot.as_matrix()) @ np.asarray(shape.extents_m)  # world-axis extents of the rotated box
        hx, hy = min(ext[0] / 2, (x1 - x0) / 2), min(ext[1] / 2, (y1 - y0) / 2)
        if layout == "pile":
            cx, cy = rng.normal(0, 0.08, 2)
        else:
            cx, cy = rng.uniform(x0 + hx, x1 - hx), rng.uniform(y0 + hy, y1 - hy)
        cx, cy = float(np.clip(cx, x0 + hx, x1 - hx)), float(np.clip(cy, y0 + hy, y1 - hy))
        below = [b[4] for b in placed if b[0] < cx + ext[0] / 2 and cx - ext[0] / 2 < b[2]
                 and b[1] < cy + ext[1] / 2 and cy - ext[1] / 2 < b[3]]
        gap = float(rng.uniform(*cfg.layout.drop_height_m))
        z = max([base_z, *below]) + gap + ext[2] / 2  # nominal; the simulator drops onto what is really there
        out.append(make_parcel(first_id + k, cat, shape, sample_texture(cat, rng), rng, (cx, cy, z),
                               tuple(rot.as_quat()), drop_gap_m=gap))
        placed.append((cx - ext[0] / 2, cy - ext[1] / 2, cx + ext[0] / 2, cy + ext[1] / 2, z + ext[2] / 2))
    return out


def _pallet_parcels(cfg: GeneratorConfig, rng: np.random.Generator, support: SupportSpec,
                    n: int) -> list[ParcelSpec]:
    """A palletizing cell: boxes in layered rows on the pallet, soft parcels dropped on top."""
    cats = [_choice(rng, cfg.parcels.categories) for _ in range(n)]
    n_boxes = sum(c == "box" for c in cats)
    n_boxes = max(n_boxes, min(n, 4))  # a pallet is built from boxes; soft ones only ride on top
    out: list[ParcelSpec] = []
    z = support.floor_z
    (x0, y0), (x1, y1) = support.workspace_min, support.workspace_max
    while len(out) < n_boxes:
        shape = sample_shape("box", "pallet", cfg, rng)
        l, w, h = shape.extents_m
        gap = rng.uniform(0.005, 0.02)
        across = bool(rng.random() < 0.5)  # long side along world x or y
        sx, sy = (l, w) if not across else (w, l)
        nx, ny = max(1, int((x1 - x0 + gap) // (sx + gap))), max(1, int((y1 - y0 + gap) // (sy + gap)))
        cells = [(i, j) for j in range(ny) for i in range(nx)]
        take = min(len(cells), n_boxes - len(out))
        order = rng.permutation(len(cells))[:take] if len(out) + len(cells) > n_boxes else range(take)
        for idx in sorted(int(i) for i in order):
            i, j = cells[idx]
            cx = x0 + (x1 - x0 - nx * sx - (nx - 1) * gap) / 2 + i * (sx + gap) + sx / 2
            cy = y0 + (y1 - y0 - ny * sy - (ny - 1) * gap) / 2 + j * (sy + gap) + sy / 2
            yaw = (np.pi / 2 if across else 0.0) + rng.normal(0, 0.03) + (np.pi if rng.random() < 0.5 else 0)
            rot = Rotation.from_euler("z", yaw)
            pos = (cx + rng.normal(0, 0.004), cy + rng.normal(0, 0.004), z + h / 2 + 0.003)
            out.append(make_parcel(len(out) + 1, "box", shape, sample_texture("box", rng), rng, pos,
                                   tuple(rot.as_quat())))
        z += h + 0.003
    soft = [c for c in cats if c != "box"][: n - len(out)]
    out += _dropped_parcels(cfg, rng, support, "pallet", soft, first_id=len(out) + 1, base_z=z + 0.02)
    return out


def sample_camera(cfg: GeneratorConfig, rng: np.random.Generator, support: SupportSpec) -> CameraSpec:
    """Intrinsics from the model preset; a pose framing the workspace with the configured tilt and yaw."""
    c = cfg.camera
    W, H = cfg.image.width, cfg.image.height
    f = 0.5 * W / math.tan(math.radians(cam.CAMERA_HFOV_DEG[c.model]) / 2)
    K = cam.intrinsics(f, f, (W - 1) / 2.0, (H - 1) / 2.0)
    tilt = float(rng.uniform(*c.tilt_deg))
    yaw = math.radians(float(rng.uniform(*c.yaw_deg)))
    fill = float(rng.uniform(*c.frame_fill))
    (x0, y0), (x1, y1) = support.workspace_min, support.workspace_max
    diag = math.hypot(x1 - x0, y1 - y0)
    short_fov = 2 * math.atan(0.5 * min(W, H) / f)
    dist = diag / (fill * 2 * math.tan(short_fov / 2))
    target = np.array([(x0 + x1) / 2, (y0 + y1) / 2, support.floor_z + 0.08]) + np.r_[
        rng.normal(0, c.look_at_jitter_m, 2), 0.0]
    up_h = np.array([math.cos(yaw), math.sin(yaw), 0.0])  # image up, seen from above
    t = math.radians(tilt)
    eye = target + dist * (-math.sin(t) * up_h + math.cos(t) * np.array([0.0, 0.0, 1.0]))
    T = cam.look_at(eye, target, up=up_h + 1e-9 * np.array([0.0, 0.0, 1.0]))
    return CameraSpec(model=c.model, K=_mat(K), width=W, height=H, T_world_cam=_mat(T), tilt_deg=tilt,
                      near_m=c.near_m, far_m=c.far_m)


def sample_light(cfg: GeneratorConfig, rng: np.random.Generator) -> LightSpec:
    lc = cfg.lighting
    lumens = float(rng.uniform(*lc.lumens))
    k = lumens / lc.reference_lumens  # the coefficients scale with the bulb's output
    el = math.radians(rng.uniform(*lc.elevation_deg))
    az = rng.uniform(0, 2 * np.pi)
    direction = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    color = _f3(np.clip(1.0 - rng.uniform(0, lc.color_jitter, 3), 0, 1))
    return LightSpec(level=lc.level, lumens=lumens, direction_world=_f3(direction), color=color,
                     ambient=lc.ambient * k, diffuse=lc.diffuse * k, specular=lc.specular * k,
                     shadows=lc.shadows)


def _mat(a: np.ndarray) -> Mat:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(a))


def with_parcels(spec: SceneSpec, parcels: tuple[ParcelSpec, ...]) -> SceneSpec:
    return replace(spec, parcels=parcels)
