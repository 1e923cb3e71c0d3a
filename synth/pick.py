"""Physics-checked pick labels: lift each parcel with a suction model and measure how far the
others move (``disturbance_if_removed``, ``safe_to_pick``), and a ``pick_order`` that removes
parcels one after another without disturbing the rest.

The suction model is a fixed constraint between the parcel and the world whose pivot rises
``lift_height_m`` over ``lift_steps`` steps with a force limit of ``max_force_n`` (as ravens'
suction gripper attaches a fixed constraint). Every trial rebuilds the collision-only scene from
the settled poses in a fresh world (``resetSimulation``) instead of restoring a saved state
(bullet3 #3993, #4387), lets it resettle for ``resettle_steps`` steps, records the others' poses,
lifts, holds for ``hold_steps`` and measures. A pick is safe when every other parcel moved at most
``max_translation_mm`` and rotated at most ``max_rotation_deg`` (10 mm and 10 degrees by default,
as uoc-wim/palletizing_stability_benchmark counts an item stable).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from parceldata.schema import Disturbance
from synth.config import GeneratorConfig
from synth.sim import Simulator
from synth.spec import SceneSpec, with_parcels


@dataclass(frozen=True)
class PickLabels:
    disturbance: dict[int, Disturbance]  # instance id -> others' motion when it is lifted from the full scene
    safe: dict[int, bool]
    order: tuple[int, ...]  # a removal sequence, each step safe; stops when no remaining parcel is safe
    trials: int  # lift trials simulated


def rotation_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    """Angle in degrees of the rotation taking Ra to Rb."""
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def disturbance(before: dict[int, np.ndarray], after: dict[int, np.ndarray], target: int) -> Disturbance:
    """Largest translation (mm) and rotation (deg) of any parcel but ``target`` between two pose sets."""
    tr, rot = 0.0, 0.0
    for iid, Tb in before.items():
        if iid == target:
            continue
        Ta = after[iid]
        tr = max(tr, float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) * 1000.0)
        rot = max(rot, rotation_deg(Tb[:3, :3], Ta[:3, :3]))
    return Disturbance(max_translation_mm=round(tr, 3), max_rotation_deg=round(rot, 3))


def is_safe(d: Disturbance, cfg: GeneratorConfig) -> bool:
    return d.max_translation_mm <= cfg.pick.max_translation_mm and d.max_rotation_deg <= cfg.pick.max_rotation_deg


class _Trials:
    def __init__(self, spec: SceneSpec, cfg: GeneratorConfig) -> None:
        self.spec, self.cfg = spec, cfg
        self.sim = Simulator(cfg.physics)
        self.count = 0

    def lift(self, state: dict[int, np.ndarray], target: int) -> tuple[Disturbance, dict[int, np.ndarray]]:
        """Lift ``target`` from the scene made of the parcels in ``state`` (instance id -> pose)."""
        pk, s = self.cfg.pick, self.sim
        s.reset()
        s.build(with_parcels(self.spec, tuple(q for q in self.spec.parcels if q.instance_id in state)),
                visuals=False, poses=state)
        s.step(pk.resettle_steps)
        ref = s.poses()
        body = s.body_of[target]
        pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=s.cid)
        con = p.createConstraint(body, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0], [0, 0, 0], list(pos),
                                 childFrameOrientation=list(orn), physicsClientId=s.cid)
        for k in range(1, pk.lift_steps + 1):
            pivot = [pos[0], pos[1], pos[2] + pk.lift_height_m * k / pk.lift_steps]
            p.changeConstraint(con, jointChildPivot=pivot, jointChildFrameOrientation=list(orn),
                               maxForce=pk.max_force_n, physicsClientId=s.cid)
            s.step(1)
        s.step(pk.hold_steps)
        after = s.poses()
        self.count += 1
        return disturbance(ref, after, target), {i: T for i, T in after.items() if i != target}

    def close(self) -> None:
        self.sim.close()


def pick_labels(spec: SceneSpec, poses: dict[int, np.ndarray], cfg: GeneratorConfig) -> PickLabels:
    """Disturbance and safety of lifting each parcel from the settled scene, and a safe pick order.

    pick_order (greedy): from the current scene, try the remaining parcels, those found safe in the
    last scene first and higher ones first among equals; the first safe lift is taken, that parcel
    is removed and the others keep the poses the trial left them in. The order stops when no
    remaining parcel lifts safely or ``pick.max_order_trials`` extra trials are spent.
    """
    trials = _Trials(spec, cfg)
    try:
        ids = [q.instance_id for q in spec.parcels]
        first: dict[int, tuple[Disturbance, dict[int, np.ndarray]]] = {i: trials.lift(poses, i) for i in ids}
        dist = {i: first[i][0] for i in ids}
        safe = {i: is_safe(dist[i], cfg) for i in ids}
        order: list[int] = []
        if cfg.pick.pick_order:
            state = dict(poses)
            known = dict(first)  # results valid for the current state
            last_safe = dict(safe)
            budget = cfg.pick.max_order_trials
            while state:
                cands = sorted(state, key=lambda i: (not last_safe.get(i, False), -state[i][2, 3], i))
                chosen = None
                for c in cands:
                    if c not in known:
                        if budget <= 0:
                            break
                        budget -= 1
                        known[c] = trials.lift(state, c)
                        last_safe[c] = is_safe(known[c][0], cfg)
                    if is_safe(known[c][0], cfg):
                        chosen = c
                        break
                if chosen is None:
                    break
                order.append(chosen)
                state = known[chosen][1]
                known = {}
        return PickLabels(disturbance=dist, safe=safe, order=tuple(order), trials=trials.count)
    finally:
        trials.close()
