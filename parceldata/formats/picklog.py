"""The pick log (``evaluate --picks LOG.json``): the closed-loop pick test's record.

Format (``datasets/README.md``, "Pick log")::

    {"rounds": [{"n_parcels": int, "picks": [{"picked": int, "success": bool,
                  "boxes_before": {"<instance id>": [x, y, w, h], ...},
                  "boxes_after":  {"<instance id>": [x, y, w, h], ...},
                  "target": int or null, "cause": str or null, "cycle_s": float}, ...],
                 "seed": int, "end": str}, ...]}

``target``, ``cause`` and ``cycle_s`` (per pick) and ``seed`` and ``end`` (per round) are optional:
``parceldata pick-test`` writes them; any other key is refused.

:func:`read_pick_log` checks every field and raises :class:`~parceldata.errors.FormatError` naming
the file and the field (``rounds[i].picks[j].picked``) on the first problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from parceldata import io
from parceldata.errors import FormatError

PICK_KEYS = ("picked", "success", "boxes_before", "boxes_after")
PICK_OPTIONAL = ("target", "cause", "cycle_s")
ROUND_OPTIONAL = ("seed", "end")
# Why a pick failed (parceldata.synth.gripper.CAUSES) and why a round ended.
CAUSES = ("approach_blocked", "no_seal", "dropped", "wrong_parcel", "disturbance")
ROUND_ENDS = ("empty", "two_failures", "step_limit", "no_candidate")


@dataclass(frozen=True)
class Pick:
    """One pick: the instance id picked, whether it was sorted, and the boxes before and after."""

    picked: int
    success: bool
    boxes_before: dict[int, list[float]]  # instance id -> COCO [x, y, w, h], pixels
    boxes_after: dict[int, list[float]]
    target: int | None = None  # the parcel the policy chose (``picked`` is the one the cup sealed on)
    cause: str | None = None  # why it failed (CAUSES), None for a success
    cycle_s: float | None = None  # simulated robot cycle time: approach, seal, lift, transfer, place


@dataclass(frozen=True)
class Round:
    """One sorting round: how many parcels were in the stack, and the picks tried."""

    n_parcels: int
    picks: tuple[Pick, ...]
    seed: int | None = None  # the scene's seed (test stream)
    end: str | None = None  # why the round ended (ROUND_ENDS)

    @property
    def sorted(self) -> int:
        return sum(p.success for p in self.picks)


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _boxes(value: Any, *, file: Path, field: str) -> dict[int, list[float]]:
    if not isinstance(value, dict):
        raise FormatError("must map instance id -> [x, y, w, h]", file=file, field=field)
    out = {}
    for k, b in value.items():
        ok = (isinstance(b, list) and len(b) == 4
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in b)
              and all(math.isfinite(v) for v in b))
        if not ok or not str(k).isdigit():
            raise FormatError(f"entry {k!r} must be a finite [x, y, w, h] under an integer id", file=file,
                              field=field)
        out[int(k)] = [float(v) for v in b]
    return out


def parse_pick_log(data: Any, *, file: str | Path) -> list[Round]:
    """Check a parsed pick log and return its rounds."""
    file = Path(file)
    if not isinstance(data, dict) or not isinstance(data.get("rounds"), list):
        raise FormatError("a pick log is an object with a 'rounds' list", file=file, field="rounds")
    rounds = []
    for i, rnd in enumerate(data["rounds"]):
        where = f"rounds[{i}]"
        if not isinstance(rnd, dict) or not _is_int(rnd.get("n_parcels")) or not isinstance(rnd.get("picks"), list):
            raise FormatError("needs an integer 'n_parcels' and a 'picks' list", file=file, field=where)
        picks = []
        for j, pk in enumerate(rnd["picks"]):
            f = f"{where}.picks[{j}]"
            if not isinstance(pk, dict) or not set(PICK_KEYS) <= set(pk):
                raise FormatError("needs 'picked', 'success', 'boxes_before' and 'boxes_after'", file=file, field=f)
            extra = sorted(set(pk) - set(PICK_KEYS) - set(PICK_OPTIONAL))
            if extra:
                raise FormatError(f"unknown field; known: {', '.join(PICK_KEYS + PICK_OPTIONAL)}", file=file,
                                  field=f"{f}.{extra[0]}")
            target = pk.get("target")
            if target is not None and not _is_int(target):
                raise FormatError("must be an integer instance id or null", file=file, field=f + ".target")
            cause = pk.get("cause")
            if cause is not None and cause not in CAUSES:
                raise FormatError(f"must be null or one of {', '.join(CAUSES)}", file=file, field=f + ".cause")
            cycle = pk.get("cycle_s")
            if cycle is not None and (isinstance(cycle, bool) or not isinstance(cycle, (int, float))
                                      or not math.isfinite(cycle) or cycle < 0):
                raise FormatError("must be a finite number of seconds >= 0", file=file, field=f + ".cycle_s")
            if not isinstance(pk["success"], bool):
                raise FormatError("must be true or false", file=file, field=f + ".success")
            if not _is_int(pk["picked"]):
                raise FormatError(f"must be an integer instance id, got {pk['picked']!r:.40}", file=file,
                                  field=f + ".picked")
            picks.append(Pick(picked=int(pk["picked"]), success=pk["success"],
                              boxes_before=_boxes(pk["boxes_before"], file=file, field=f"{f}.boxes_before"),
                              boxes_after=_boxes(pk["boxes_after"], file=file, field=f"{f}.boxes_after"),
                              target=target, cause=cause, cycle_s=None if cycle is None else float(cycle)))
        extra = sorted(set(rnd) - {"n_parcels", "picks"} - set(ROUND_OPTIONAL))
        if extra:
            raise FormatError("unknown field; known: n_parcels, picks, seed, end", file=file,
                              field=f"{where}.{extra[0]}")
        if rnd.get("seed") is not None and not _is_int(rnd["seed"]):
            raise FormatError("must be an integer or null", file=file, field=where + ".seed")
        if rnd.get("end") is not None and rnd["end"] not in ROUND_ENDS:
            raise FormatError(f"must be null or one of {', '.join(ROUND_ENDS)}", file=file, field=where + ".end")
        r = Round(n_parcels=rnd["n_parcels"], picks=tuple(picks), seed=rnd.get("seed"), end=rnd.get("end"))
        if r.n_parcels < 0 or r.sorted > r.n_parcels:
            raise FormatError(f"inconsistent round: {r.sorted} successful picks of {r.n_parcels} parcels",
                              file=file, field=where)
        rounds.append(r)
    return rounds


def read_pick_log(path: str | Path) -> list[Round]:
    """Read and check a pick log file (see :func:`parse_pick_log`)."""
    return parse_pick_log(io.read_json(path), file=path)


def pick_log_dict(rounds: list[Round]) -> dict[str, Any]:
    """The JSON form of ``rounds`` (what :func:`write_pick_log` writes and :func:`read_pick_log` reads)."""
    def pick(p: Pick) -> dict[str, Any]:
        d: dict[str, Any] = {"picked": p.picked, "success": p.success,
                             "boxes_before": {str(k): list(v) for k, v in p.boxes_before.items()},
                             "boxes_after": {str(k): list(v) for k, v in p.boxes_after.items()}}
        if p.target is not None or p.cause is not None or p.cycle_s is not None:
            d.update(target=p.target, cause=p.cause, cycle_s=p.cycle_s)
        return d

    out = []
    for r in rounds:
        d: dict[str, Any] = {"n_parcels": r.n_parcels, "picks": [pick(p) for p in r.picks]}
        if r.seed is not None or r.end is not None:
            d.update(seed=r.seed, end=r.end)
        out.append(d)
    return {"rounds": out}


def write_pick_log(path: str | Path, rounds: list[Round]) -> None:
    """Write a pick log atomically."""
    io.atomic_write_json(path, pick_log_dict(rounds))
