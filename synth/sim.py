"""The PyBullet adapter: build a :class:`parceldata.synth.spec.SceneSpec`, drop and settle it, check it,
read poses and contacts, and render RGB, metric depth and instance ids.

Each :class:`Simulator` owns one ``DIRECT`` client (no GUI, no shared state) and disconnects it on
``close``. Rendering uses ``ER_TINY_RENDERER`` (software, headless on CPU) or, when asked, the EGL
plugin with ``ER_BULLET_HARDWARE_OPENGL``. The segmentation buffer stays int32 and is decoded into
object and link ids (never cast to uint8). ``deterministicOverlappingPairs`` is on so that the
same commands give the same simulation in any process.
"""

from __future__ import annotations

import functools
import os
import struct
import sys
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np
from parceldata.synth import assets
from parceldata.synth.config import PhysicsConfig
from parceldata.synth.spec import CameraSpec, LightSpec, ParcelSpec, SceneSpec

from parceldata.errors import ConfigError


def _import_pybullet() -> Any:
    """``import pybullet`` without its "pybullet build time: ..." banner.

    The C module prints the banner on import straight to the process's file descriptors (not through
    ``sys.stdout``), where it splits the progress bar; fds 1 and 2 point at the null device meanwhile.
    """
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, ValueError, OSError):
            pass
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        import pybullet
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)
    return pybullet


# The only module that imports pybullet: everything else goes through a Simulator.
p = _import_pybullet()


class BoundClient:
    """pybullet's API bound to one physics client: ``client.stepSimulation()`` calls
    ``pybullet.stepSimulation(physicsClientId=client.id)``.

    The client id is bound once (as kubric's PyBullet simulator and ``pybullet_utils.bullet_client``
    do), so no call can reach another client's world by a forgotten keyword. Constants
    (``p.GEOM_BOX``) are read from the module.
    """

    def __init__(self, client_id: int) -> None:
        self.id = client_id

    def __getattr__(self, name: str) -> Any:
        fn = getattr(p, name)
        if not callable(fn):
            raise AttributeError(f"pybullet.{name} is not a function; read constants from the pybullet module")
        bound = functools.partial(fn, physicsClientId=self.id)
        self.__dict__[name] = bound
        return bound

GRAVITY = -9.81
FLOOR_RGB = (0.55, 0.55, 0.52)
FLOOR_HALF_M = 4.0  # the room's floor: a square 8 m across under everything
MIN_LIGHT_DISTANCE_M, MAX_LIGHT_DISTANCE_M = 1.0, 4.0  # range of the shadow map's light position


@dataclass(frozen=True)
class Render:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float64 metres along the optical axis, 0 where nothing was hit
    instances: np.ndarray  # (H, W) uint16: parcel instance id, 0 for background and support
    object_ids: np.ndarray  # (H, W) int32 decoded PyBullet body ids, -1 = nothing
    link_ids: np.ndarray  # (H, W) int32 decoded link indices (-1 = base)


@dataclass(frozen=True)
class RayHit:
    """The first body a ray meets: ``iid`` is the parcel's instance id, 0 for the floor or a support,
    -1 when the ray hit nothing; ``fraction`` of the way from start to end; world position and normal."""

    iid: int
    fraction: float
    position: tuple[float, float, float]
    normal: tuple[float, float, float]


MAX_RAYS = 16384  # rays per rayTestBatch call (pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE)


@dataclass(frozen=True)
class SettleResult:
    steps: int
    at_rest: bool


def opengl_matrices(cam: CameraSpec, *, renderer: str = "tiny") -> tuple[list[float], list[float]]:
    """PyBullet view and projection matrices (column-major) for an OpenCV camera.

    ``ER_TINY_RENDERER`` samples its pixel (r, c) at the viewport point that a plain OpenGL
    projection puts at (u, v) = (c - 1/2, r + 1/2) (measured: with the principal point shifted by
    (-1/2, +1/2) here, the rendered mask of a box equals its exactly projected triangles,
    tests/synth/test_synth_sim.py). The shift makes pixel (r, c) show the ray through (u, v) = (c, r),
    the convention of ``parceldata.camera``. Hardware OpenGL (``renderer="egl"``) samples at pixel
    centres, so it needs no shift (measured the same way: with the shift, 4 % of a box's pixels
    were off).
    """
    K = np.asarray(cam.K)
    W, H, n, f = cam.width, cam.height, cam.near_m, cam.far_m
    cx, cy = (K[0, 2] - 0.5, K[1, 2] + 0.5) if renderer == "tiny" else (K[0, 2], K[1, 2])
    T_world_gl = np.asarray(cam.T_world_cam) @ np.diag([1.0, -1.0, -1.0, 1.0])
    view = np.linalg.inv(T_world_gl)
    P = np.zeros((4, 4))
    P[0, 0] = 2 * K[0, 0] / W
    P[0, 2] = 1 - (2 * cx + 1) / W
    P[1, 1] = 2 * K[1, 1] / H
    P[1, 2] = (2 * cy + 1) / H - 1
    P[2, 2] = -(f + n) / (f - n)
    P[2, 3] = -2 * f * n / (f - n)
    P[3, 2] = -1.0
    return view.T.ravel().tolist(), P.T.ravel().tolist()


def ground_z(spec: SceneSpec) -> float:
    """Height of the room's floor: under the lowest support box (the bin's floor and the platform
    reach below z = 0), never above 0.

    The floor must not share a plane with a support's top face: coplanar visible faces z-fight in
    the renderer (rows of the grey floor showed through the bin floor and the platform).
    """
    return min([0.0, *(b.centre[2] - b.half_extents[2] for b in spec.support.boxes)])


def shadow_light_distance(cam: CameraSpec, light_dir, points: np.ndarray, *, margin: float = 0.96,
                          lo: float = MIN_LIGHT_DISTANCE_M, hi: float = MAX_LIGHT_DISTANCE_M) -> float:
    """The smallest light distance (m, on a 5 cm grid in [lo, hi]) at which ``points`` (N, 3) lie
    inside ``margin`` of the shadow map's frame.

    ``ER_TINY_RENDERER`` renders its shadow map from ``lightDirection * lightDistance`` looking at
    the world origin, through the camera's own projection matrix and at the image's resolution
    (bullet3 examples/TinyRenderer/TinyRenderer.cpp, ``renderObjectDepth``). A fixed 4 m spread
    the map over about 5.6 x 4.2 m, about 9 mm per shadow texel: jagged shadow edges several
    pixels long. Moving the light as close as the scene allows makes the texels finer (about
    2-3x at 1.5-2 m). Points the map does not cover read its border texel (clamped), so every
    surface the camera may see has to be inside. The map's depth bias (the renderer's 0.05
    offset in clip units) shrinks with the distance but stays above 1 cm in light depth at 1.5 m
    with the default near and far planes, more than the depth change across one texel of a
    surface lit at 55 degrees from its normal.
    """
    _, proj = opengl_matrices(cam)
    P = np.asarray(proj).reshape(4, 4).T
    ld = np.asarray(light_dir, dtype=np.float64)
    ld = ld / np.linalg.norm(ld)
    X = np.c_[np.asarray(points, dtype=np.float64), np.ones(len(points))]
    f = -ld
    s = np.cross(f, [0.0, 0.0, 1.0])
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    for dist in np.arange(lo, hi + 1e-9, 0.05):
        eye = ld * dist
        V = np.eye(4)
        V[0, :3], V[1, :3], V[2, :3] = s, u, -f
        V[:3, 3] = [-s @ eye, -u @ eye, f @ eye]
        clip = X @ (P @ V).T
        w = clip[:, 3]
        if (w > cam.near_m).all() and (np.abs(clip[:, :2]) <= margin * w[:, None]).all():
            return round(float(dist), 2)
    return float(hi)


def decode_segmentation(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int32 buffer of ``ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX`` -> (object ids, link ids).

    PyBullet stores ``object + ((link + 1) << 24)``; -1 marks pixels that hit nothing.
    """
    seg = np.asarray(seg, dtype=np.int32)
    hit = seg >= 0
    obj = np.where(hit, seg & ((1 << 24) - 1), -1).astype(np.int32)
    link = np.where(hit, (seg >> 24) - 1, -1).astype(np.int32)
    return obj, link


class Simulator:
    """One PyBullet DIRECT client holding one scene."""

    def __init__(self, physics: PhysicsConfig, *, renderer: str = "tiny") -> None:
        self.physics = physics
        self.pb = BoundClient(p.connect(p.DIRECT))
        self._closed = False
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.renderer = renderer
        self._egl = None
        self._setup_world()
        if renderer == "egl":
            self._load_egl()

    def _setup_world(self) -> None:
        self.pb.setGravity(0, 0, GRAVITY)
        self.pb.setPhysicsEngineParameter(fixedTimeStep=self.physics.timestep_s,
                                    numSolverIterations=self.physics.solver_iterations,
                                    deterministicOverlappingPairs=1)
        self._body_of: dict[int, int] = {}  # instance id -> body id
        self._iid_of: dict[int, int] = {}  # body id -> instance id
        self._shape_of: dict[int, int] = {}  # instance id -> collision shape id
        self._untextured: dict[int, tuple[int, ParcelSpec, int]] = {}  # instance id -> (body, spec, tile px)
        self.static_bodies: list[int] = []
        self._abort: str | None = None  # why this world must be resampled, found before it settled

    def reset(self) -> None:
        """Empty the world (``resetSimulation``) so a scene can be rebuilt from scratch in this client."""
        self.pb.resetSimulation()
        self._setup_world()

    def _load_egl(self) -> None:
        import pkgutil

        loader = pkgutil.get_loader("eglRenderer")
        plugin = -1
        if loader is not None:
            plugin = self.pb.loadPlugin(loader.get_filename(), "_eglRendererPlugin")
        if plugin < 0:
            self.close()
            raise ConfigError("the EGL renderer plugin could not be loaded on this machine", field="renderer",
                              hint="use renderer: tiny (ER_TINY_RENDERER works headless on any CPU)")
        self._egl = plugin

    # ------------------------------------------------------------------------------- lifecycle --
    def close(self) -> None:
        if not self._closed:
            if self._egl is not None:
                self.pb.unloadPlugin(self._egl)
            self.pb.disconnect()
            self._closed = True
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------------------------- build ---
    def build(self, spec: SceneSpec, *, visuals: bool = True, texture_px: int = 128,
              poses: dict[int, np.ndarray] | None = None) -> None:
        """Floor, support and parcels; ``poses`` (instance id -> 4x4) overrides the drop poses."""
        self.floor_z = spec.support.floor_z
        plane = self.pb.createCollisionShape(p.GEOM_PLANE)
        vis = self.pb.createVisualShape(p.GEOM_BOX, halfExtents=[FLOOR_HALF_M, FLOOR_HALF_M, 0.001],
                                        rgbaColor=[*FLOOR_RGB, 1], visualFramePosition=[0, 0, -0.001]
                                        ) if visuals else -1
        self.ground_z = ground_z(spec)
        floor = self.pb.createMultiBody(0, plane, vis, basePosition=[0, 0, self.ground_z])
        self.static_bodies.append(floor)
        for b in spec.support.boxes:
            col = self.pb.createCollisionShape(p.GEOM_BOX, halfExtents=list(b.half_extents))
            v = self.pb.createVisualShape(p.GEOM_BOX, halfExtents=list(b.half_extents),
                                          rgbaColor=[*b.rgb, 1]) if visuals else -1
            body = self.pb.createMultiBody(0, col, v, basePosition=list(b.centre))
            self.pb.changeDynamics(body, -1, lateralFriction=self.physics.support_friction)
            self.static_bodies.append(body)
        dropped = []
        for ps in spec.parcels:
            if poses is not None:
                self.add_parcel(ps, visuals=visuals, texture_px=texture_px, pose=poses[ps.instance_id])
            elif ps.drop_gap_m is None:
                self.add_parcel(ps, visuals=visuals, texture_px=texture_px)
            else:
                dropped.append(ps)
        self._drop_all(dropped, visuals=visuals, texture_px=texture_px)

    def _drop_all(self, dropped: list[ParcelSpec], *, visuals: bool, texture_px: int) -> None:
        """Release ``dropped`` in order, each onto what lies under its footprint.

        A parcel is released as soon as no parcel still falling (released, and not yet slower than
        5 cm/s after at least 30 steps, nor ``drop_interval_steps`` old) is over or under its
        footprint (its AABB, 2 cm margin): parcels over different parts of the bin fall together, one
        over another lands first. The same commands in the same order give the same world in any
        process, so this stays deterministic.
        """
        ph = self.physics
        falling: list[tuple[int, int]] = []  # (body, steps since its release)
        margin = 0.02
        for ps in dropped:
            lo, hi = _footprint(ps)
            while falling:
                overlapping = False
                for body, _ in falling:
                    blo, bhi = self.pb.getAABB(body)
                    if (blo[0] - margin < hi[0] and lo[0] < bhi[0] + margin
                            and blo[1] - margin < hi[1] and lo[1] < bhi[1] + margin):
                        overlapping = True
                        break
                if not overlapping:
                    break
                falling = self._fall(falling, 10)
            body = self.drop_parcel(ps, visuals=visuals, texture_px=texture_px)
            if ph.drop_interval_steps > 0:
                falling.append((body, 0))
            if self._abort:
                return
        while falling:  # the last ones land before settling starts
            falling = self._fall(falling, 10)
            if self._abort:
                return

    def _fallen(self) -> str | None:
        """The rejection of :meth:`problems` for the first parcel (by instance id) whose centre lies more than
        ``workspace_margin_m`` below the support's surface, or None. Nothing lifts a parcel back from there
        (it fell off the pallet or out of the bin onto the ground), so the attempt is rejected at once
        instead of after its drops and settling: the accepted scenes, and the random stream, stay the same."""
        lim = self.floor_z - self.physics.workspace_margin_m
        for iid in sorted(self._body_of):
            if self.pb.getBasePositionAndOrientation(self._body_of[iid])[0][2] < lim:
                return f"out of workspace (parcel {iid})"
        return None

    def _fall(self, falling: list[tuple[int, int]], n: int) -> list[tuple[int, int]]:
        """Step ``n`` and return the parcels still falling (see :meth:`_drop_all`); none once a parcel has
        fallen off the support (:meth:`_fallen`)."""
        self.step(n)
        self._abort = self._abort or self._fallen()
        if self._abort:
            return []
        still = []
        for body, age in falling:
            age += n
            if age >= self.physics.drop_interval_steps:
                continue
            if age >= 30 and float(np.linalg.norm(self.pb.getBaseVelocity(body)[0])) < 0.05:
                continue
            still.append((body, age))
        return still

    def drop_parcel(self, ps: ParcelSpec, *, visuals: bool = True, texture_px: int = 128) -> int:
        """Release a parcel ``ps.drop_gap_m`` above the highest parcel under its footprint (or the support)."""
        body = self.add_parcel(ps, visuals=visuals, texture_px=texture_px)
        lo, hi = self.pb.getAABB(body)
        x, y = ps.position[0], ps.position[1]
        base = self.floor_z
        for other in self._iid_of:
            if other == body:
                continue
            olo, ohi = self.pb.getAABB(other)
            if olo[0] < hi[0] and lo[0] < ohi[0] and olo[1] < hi[1] and lo[1] < ohi[1]:
                base = max(base, ohi[2])
        half_z = (hi[2] - lo[2]) / 2
        self.pb.resetBasePositionAndOrientation(body, [x, y, base + ps.drop_gap_m + half_z], list(ps.quaternion_xyzw))
        return body

    def add_parcel(self, ps: ParcelSpec, *, visuals: bool = True, texture_px: int = 128,
                   pose: np.ndarray | None = None) -> int:
        geo = assets.geometry(ps.shape)
        if ps.shape.kind == "box":
            col = self.pb.createCollisionShape(p.GEOM_BOX, halfExtents=(geo.size_m / 2).tolist())
        else:
            # A convex hull of the pillow mesh: bullet's mesh collision for dynamic bodies is convex.
            col = self.pb.createCollisionShape(p.GEOM_MESH, vertices=geo.collision_vertices().tolist())
        vis = -1
        if visuals and self._egl is not None:
            # The EGL plugin draws no mesh given as vertices ("issue extracting mesh from COLLADA/STL
            # file", pybullet 3.2.7): the parcel would be invisible. It loads the same mesh from a file.
            vis = self.pb.createVisualShape(p.GEOM_MESH, fileName=self._write_obj(ps.instance_id, geo.mesh))
        elif visuals:
            m = geo.mesh
            vis = self.pb.createVisualShape(p.GEOM_MESH, vertices=m.vertices.tolist(),
                                            indices=m.faces.ravel().tolist(), uvs=m.uvs.tolist(),
                                            normals=m.normals.tolist())
        if pose is None:
            pos, orn = list(ps.position), list(ps.quaternion_xyzw)
        else:
            pos, orn = _pose_to_pq(pose)
        body = self.pb.createMultiBody(ps.mass_kg, col, vis, basePosition=pos, baseOrientation=orn)
        ph = self.physics
        self.pb.changeDynamics(body, -1, lateralFriction=ps.friction, restitution=ps.restitution,
                               spinningFriction=ph.spinning_friction, rollingFriction=ph.rolling_friction,
                               linearDamping=ph.linear_damping, angularDamping=ph.angular_damping)
        if visuals:
            self._untextured[ps.instance_id] = (body, ps, texture_px)  # textured before the next render
        self._body_of[ps.instance_id] = body
        self._iid_of[body] = ps.instance_id
        self._shape_of[ps.instance_id] = col
        return body

    def remove_parcel(self, iid: int) -> None:
        self._untextured.pop(iid, None)
        body = self._body_of.pop(iid)
        del self._iid_of[body]
        del self._shape_of[iid]
        self.pb.removeBody(body)

    def _apply_textures(self) -> None:
        """Give every parcel added since the last render its texture atlas.

        Deferred to the render so that a rejected attempt (resampled before it is rendered) draws and
        loads none. ``ER_TINY_RENDERER`` takes textures only from files (``loadTexture``;
        ``changeTexture`` leaves its copy unchanged, measured), so the atlas goes through an
        uncompressed TGA file: writing and loading it costs about a quarter of a PNG's, and it
        renders the same pixels (stb_image reads both losslessly).
        """
        for iid, (body, ps, texture_px) in sorted(self._untextured.items()):
            geo = assets.geometry(ps.shape)
            label_tiles = (4,) if ps.shape.kind == "box" else (0,)
            atlas = assets.make_texture(ps.texture, geo.mesh.atlas_tiles, texture_px, label_tiles=label_tiles)
            tid = self.pb.loadTexture(self._write_texture(iid, atlas))
            self.pb.changeVisualShape(body, -1, textureUniqueId=tid, rgbaColor=[1, 1, 1, 1])
        self._untextured.clear()

    def _write_texture(self, iid: int, rgb: np.ndarray) -> str:
        # PyBullet loads textures only from files; each client gets its own temporary folder.
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="parceldata-tex-")
        path = os.path.join(self._tmp.name, f"parcel{iid}.tga")
        h, w = rgb.shape[:2]
        # Uncompressed true-colour TGA (type 2), 24 bits BGR, rows from the top (descriptor bit 5).
        header = struct.pack("<BBBHHBHHHHBB", 0, 0, 2, 0, 0, 0, 0, 0, w, h, 24, 0x20)
        with open(path, "wb") as fh:
            fh.write(header)
            fh.write(np.ascontiguousarray(rgb[:, :, ::-1]).tobytes())
        return path

    def _write_obj(self, iid: int, m: assets.MeshData) -> str:
        """The visual mesh as a Wavefront OBJ (positions, UVs, normals; one index per vertex)."""
        if self._tmp is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="parceldata-tex-")
        path = os.path.join(self._tmp.name, f"parcel{iid}.obj")
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in m.vertices]
        lines += [f"vt {u:.9g} {v:.9g}" for u, v in m.uvs]
        lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in m.normals]
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in (m.faces.astype(np.int64) + 1)]
        with open(path, "w", encoding="ascii") as fh:
            fh.write("\n".join(lines) + "\n")
        return path

    # ------------------------------------------------------------------ parcels, for the pick trials --
    def parcel_ids(self) -> list[int]:
        """Instance ids of the parcels in the world, ascending."""
        return sorted(self._body_of)

    def base_states(self) -> dict[int, tuple[tuple[float, ...], tuple[float, ...]]]:
        """instance id -> (position, quaternion xyzw) exactly as PyBullet reports them, ascending ids."""
        return {iid: self.pb.getBasePositionAndOrientation(b) for iid, b in sorted(self._body_of.items())}

    def set_base_state(self, iid: int, pos, orn) -> None:
        """Put parcel ``iid`` at (position, quaternion) with zero velocity."""
        body = self._body_of[iid]
        self.pb.resetBasePositionAndOrientation(body, pos, orn)
        self.pb.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])

    def forget_contacts(self) -> None:
        """Drop every cached contact (the solver's warm-start impulses) without moving anything.

        Each parcel is moved far from everything else (its own spot), one collision detection pass
        removes every overlapping pair and its contact manifold, and each parcel goes back to its
        exact (position, quaternion) with zero velocity. The next step then meets every contact
        afresh, as after a reset to recorded poses in a world with no history: the pick test's
        oracle uses it so that its trial pick and the real pick start from the same state.
        """
        states = self.base_states()
        for k, iid in enumerate(states):
            self.pb.resetBasePositionAndOrientation(self._body_of[iid], [1000.0 + 10.0 * k, 1000.0, 1000.0],
                                                    [0.0, 0.0, 0.0, 1.0])
        self.pb.performCollisionDetection()
        for iid, (pos, orn) in states.items():
            self.set_base_state(iid, pos, orn)

    def velocity(self, iid: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(linear, angular) velocity of parcel ``iid``."""
        return self.pb.getBaseVelocity(self._body_of[iid])

    def shape_within(self, iid: int, shape_of: int, pos, orn, distance: float) -> bool:
        """Whether parcel ``iid`` comes within ``distance`` of parcel ``shape_of``'s collision shape
        placed at (``pos``, ``orn``) (``getClosestPoints`` against a shape at a pose; ``shape_of``'s own
        body is not involved)."""
        return bool(self.pb.getClosestPoints(bodyA=self._body_of[iid], bodyB=-1, distance=distance,
                                             collisionShapeB=self._shape_of[shape_of], collisionShapePositionB=pos,
                                             collisionShapeOrientationB=orn))

    def attach_suction(self, iid: int, pos, orn, *, pivot_world=None) -> int:
        """A fixed constraint between parcel ``iid`` and the world: the suction cup. Without
        ``pivot_world`` it holds the parcel's origin at (``pos``, ``orn``); with it, it holds the parcel's
        point now at ``pivot_world`` there (the cup's contact), the parcel keeping orientation ``orn``.
        Returns its id for :meth:`move_suction`, :meth:`suction_load` and :meth:`release_suction`."""
        body = self._body_of[iid]
        local = [0.0, 0.0, 0.0]
        if pivot_world is not None:
            bpos, born = self.pb.getBasePositionAndOrientation(body)
            R = np.asarray(p.getMatrixFromQuaternion(born)).reshape(3, 3)
            local = (R.T @ (np.asarray(pivot_world, dtype=np.float64) - np.asarray(bpos))).tolist()
            pos = list(pivot_world)
        return self.pb.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], local, pos,
                                        childFrameOrientation=orn)

    def move_suction(self, constraint: int, pivot, orn, max_force_n: float) -> None:
        self.pb.changeConstraint(constraint, jointChildPivot=pivot, jointChildFrameOrientation=orn,
                                 maxForce=max_force_n)

    def release_suction(self, constraint: int) -> None:
        self.pb.removeConstraint(constraint)

    # ------------------------------------------------------------------------- for the gripper --
    def ray_batch(self, starts: np.ndarray, ends: np.ndarray) -> list[RayHit]:
        """Cast the rays ``starts[i] -> ends[i]`` ((N, 3) world points) against the collision shapes.

        One ``rayTestBatch`` call; each ray reports the first body it meets (as :class:`RayHit`:
        the parcel's instance id, 0 for the floor and the supports, -1 for nothing).
        """
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 3)
        ends = np.asarray(ends, dtype=np.float64).reshape(-1, 3)
        out: list[RayHit] = []
        for k in range(0, len(starts), MAX_RAYS):  # pybullet's batch limit
            res = self.pb.rayTestBatch(starts[k:k + MAX_RAYS].tolist(), ends[k:k + MAX_RAYS].tolist())
            for body, _link, frac, pos, normal in res:
                iid = -1 if body < 0 else self._iid_of.get(body, 0)
                out.append(RayHit(iid, float(frac), tuple(float(x) for x in pos), tuple(float(x) for x in normal)))
        return out

    def near_parcels(self, iid: int, distance: float) -> list[tuple[int, tuple[float, float, float]]]:
        """Parcels within ``distance`` of parcel ``iid`` (``getClosestPoints``, no step needed), as
        (instance id, unit normal from ``iid`` towards it), one entry per closest-point pair, sorted."""
        body = self._body_of[iid]
        out = []
        for other, o_body in sorted(self._body_of.items()):
            if other == iid:
                continue
            for cp in self.pb.getClosestPoints(bodyA=body, bodyB=o_body, distance=distance):
                # contactNormalOnB points from B towards A: from the other parcel towards iid.
                n = cp[7]
                out.append((other, (-float(n[0]), -float(n[1]), -float(n[2]))))
        return out

    def mass(self, iid: int) -> float:
        """Mass of parcel ``iid`` in kg (its centre of mass is the base position: ``createMultiBody``
        puts the inertial frame at the base frame)."""
        return float(self.pb.getDynamicsInfo(self._body_of[iid], -1)[0])

    def constraint_state(self, constraint: int) -> tuple[float, ...]:
        """The raw ``getConstraintState`` of the last step: (fx, fy, fz, mx, my, mz), world axes (the
        floats :meth:`suction_load` wraps in arrays; the pick trials read it every step)."""
        return self.pb.getConstraintState(constraint)

    def suction_load(self, constraint: int) -> tuple[np.ndarray, np.ndarray]:
        """(force (3,) N, moment (3,) N m) the suction constraint applied in the last step, world axes
        (``getConstraintState``; the moment is about the cup's pivot)."""
        s = self.pb.getConstraintState(constraint)
        return np.array(s[:3], dtype=np.float64), np.array(s[3:6], dtype=np.float64)

    def add_static_box(self, centre, half_extents, rgb=(0.2, 0.2, 0.22), *, visuals: bool = True) -> int:
        """A fixed box (a conveyor section, an obstacle); it counts as support (id 0) for rays and contacts."""
        col = self.pb.createCollisionShape(p.GEOM_BOX, halfExtents=list(half_extents))
        vis = self.pb.createVisualShape(p.GEOM_BOX, halfExtents=list(half_extents),
                                        rgbaColor=[*rgb, 1]) if visuals else -1
        body = self.pb.createMultiBody(0, col, vis, basePosition=list(centre))
        self.pb.changeDynamics(body, -1, lateralFriction=self.physics.support_friction)
        self.static_bodies.append(body)
        return body

    # -------------------------------------------------------------------------------- physics ---
    def set_solver_iterations(self, n: int) -> None:
        """Change the solver's iteration count from now on (the pick trials run fewer than the settle)."""
        self.pb.setPhysicsEngineParameter(numSolverIterations=int(n))

    def step(self, n: int) -> None:
        for _ in range(n):
            self.pb.stepSimulation()

    def settle(self) -> SettleResult:
        """Step until every parcel is at rest for ``rest_checks`` checks in a row, or the step cap."""
        ph = self.physics
        steps, calm = 0, 0
        while steps < ph.max_settle_steps:
            if self._abort:  # rejected already (problems() says why): no point settling it
                return SettleResult(steps, False)
            self.step(ph.check_every)
            steps += ph.check_every
            self._abort = self._fallen()
            lin, ang = self.max_speeds()
            calm = calm + 1 if (lin < ph.rest_linear_mps and ang < ph.rest_angular_rps) else 0
            if calm >= ph.rest_checks:
                return SettleResult(steps, True)
        return SettleResult(steps, False)

    def max_speeds(self) -> tuple[float, float]:
        lin = ang = 0.0
        for body in self._iid_of:
            v, w = self.pb.getBaseVelocity(body)
            lin, ang = max(lin, float(np.linalg.norm(v))), max(ang, float(np.linalg.norm(w)))
        return lin, ang

    def poses(self) -> dict[int, np.ndarray]:
        """instance id -> 4x4 T_world_parcel."""
        out = {}
        for iid, body in self._body_of.items():
            pos, orn = self.pb.getBasePositionAndOrientation(body)
            out[iid] = pq_to_pose(pos, orn)
        return out

    def problems(self, spec: SceneSpec, settle: SettleResult) -> list[str]:
        """Why a settled scene must be resampled: exploded, interpenetrating, out of workspace, unsettled."""
        if self._abort:
            return [self._abort]
        ph = self.physics
        reasons = []
        lin, _ = self.max_speeds()
        poses = self.poses()
        if not np.isfinite(lin) or lin > ph.explode_speed_mps or any(
                not np.isfinite(T).all() or T[2, 3] > 5.0 for T in poses.values()):
            reasons.append("exploded")
        sup = spec.support
        (x0, y0), (x1, y1) = sup.workspace_min, sup.workspace_max
        m = ph.workspace_margin_m
        for iid, T in sorted(poses.items()):
            x, y, z = T[:3, 3]
            if not (x0 - m <= x <= x1 + m and y0 - m <= y <= y1 + m) or z < sup.floor_z - m:
                reasons.append(f"out of workspace (parcel {iid})")
                break
        deepest = min((c[8] for c in self.pb.getContactPoints()), default=0.0)
        if deepest < -ph.penetration_tol_m:
            reasons.append(f"interpenetrating ({-deepest * 1000:.1f} mm)")
        if not settle.at_rest:
            reasons.append(f"not at rest after {settle.steps} steps")
        return reasons

    def supports(self, min_force_n: float = 1e-3, min_normal_z: float = 0.3) -> dict[int, tuple[int, ...]]:
        """instance id -> sorted ids of what it rests on, from the last step's contact points.

        B supports A when they touch with a normal force above ``min_force_n`` and the contact
        normal (from B towards A) points upwards (z > ``min_normal_z``). The floor, bin and pallet
        count as id 0.
        """
        out: dict[int, set[int]] = {iid: set() for iid in self._body_of}
        for cp in self.pb.getContactPoints():
            a, b, normal_on_b, force = cp[1], cp[2], cp[7], cp[9]
            if force < min_force_n:
                continue
            for top, bottom, nz in ((a, b, normal_on_b[2]), (b, a, -normal_on_b[2])):
                if top in self._iid_of and nz > min_normal_z:
                    out[self._iid_of[top]].add(self._iid_of.get(bottom, 0))
        return {iid: tuple(sorted(s)) for iid, s in out.items()}

    # ------------------------------------------------------------------------------- rendering --
    def _shadow_points(self, cam: CameraSpec) -> np.ndarray:
        """(N, 3) world points the shadow map must cover: the corners of every body's AABB but the
        floor's, and where the image's corner rays meet the floor (at most ``far_m`` away)."""
        pts = []
        floor = self.static_bodies[0] if self.static_bodies else None
        for body in [*self.static_bodies, *self._iid_of]:
            if body == floor:
                continue
            lo, hi = self.pb.getAABB(body)
            pts.extend([(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        T = np.asarray(cam.T_world_cam)
        Kinv = np.linalg.inv(np.asarray(cam.K))
        for u, v in ((0, 0), (cam.width, 0), (0, cam.height), (cam.width, cam.height)):
            d = T[:3, :3] @ Kinv @ np.array([u, v, 1.0])
            d /= np.linalg.norm(d)
            t = (self.ground_z - T[2, 3]) / d[2] if d[2] < -1e-6 else np.inf
            pts.append(T[:3, 3] + d * min(t, cam.far_m))
        return np.asarray(pts, dtype=np.float64)

    def render(self, cam: CameraSpec, light: LightSpec | None, *, segmentation: bool = True) -> Render:
        self._apply_textures()
        view, proj = opengl_matrices(cam, renderer="egl" if self._egl is not None else "tiny")
        kw = {}
        if light is not None:
            dist = MAX_LIGHT_DISTANCE_M
            if light.shadows:
                dist = shadow_light_distance(cam, light.direction_world, self._shadow_points(cam))
            kw = dict(lightDirection=list(light.direction_world), lightColor=list(light.color),
                      lightDistance=dist, shadow=int(light.shadows), lightAmbientCoeff=light.ambient,
                      lightDiffuseCoeff=light.diffuse, lightSpecularCoeff=light.specular)
        renderer = p.ER_BULLET_HARDWARE_OPENGL if self._egl is not None else p.ER_TINY_RENDERER
        flags = p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX if segmentation else p.ER_NO_SEGMENTATION_MASK
        w, h, rgba, zbuf, seg = self.pb.getCameraImage(cam.width, cam.height, view, proj, renderer=renderer,
                                                 flags=flags, **kw)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        d = np.asarray(zbuf, dtype=np.float64).reshape(h, w)
        n, f = cam.near_m, cam.far_m
        depth = f * n / (f - (f - n) * d)
        depth[d >= 1.0 - 1e-7] = 0.0  # nothing hit within the far plane: no reading
        if segmentation:
            obj, link = decode_segmentation(np.asarray(seg).reshape(h, w))
            lut = np.zeros(max([*self._iid_of, *self.static_bodies, 0]) + 1, np.uint16)
            for body, iid in self._iid_of.items():
                lut[body] = iid
            inst = np.where(obj >= 0, lut[np.clip(obj, 0, len(lut) - 1)], 0).astype(np.uint16)
        else:
            obj = link = np.full((h, w), -1, np.int32)
            inst = np.zeros((h, w), np.uint16)
        return Render(rgb=rgb, depth_m=depth, instances=inst, object_ids=obj, link_ids=link)


def _footprint(ps: ParcelSpec) -> tuple[np.ndarray, np.ndarray]:
    """World xy (min, max) of a parcel's collision hull at its spec pose."""
    R = np.asarray(p.getMatrixFromQuaternion(ps.quaternion_xyzw)).reshape(3, 3)
    pts = assets.geometry(ps.shape).collision_vertices() @ R.T
    c = np.asarray(ps.position[:2])
    return pts[:, :2].min(axis=0) + c, pts[:, :2].max(axis=0) + c


def pq_to_pose(pos, orn) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
    T[:3, 3] = pos
    return T


def _pose_to_pq(T: np.ndarray) -> tuple[list[float], list[float]]:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
    return np.asarray(T)[:3, 3].tolist(), q.tolist()
