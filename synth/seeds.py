"""Per-scene seeds and split assignment for generation runs.

Every scene of a run is a pure function of ``(config, seed)``; this module decides the seed and the
split of scene ``index`` from the run's base seed alone, so the result does not depend on how the
scenes are sharded, how many workers run them or in which order they finish.

- :func:`scene_seed` derives the seed of ``(base_seed, split, index)``. The streams of the splits are
  disjoint *by construction* (ravens keeps train seeds even and test seeds odd; we keep the split in
  the two low bits), and within a split the seeds come from numpy's ``SeedSequence`` hashing of
  ``(base_seed, split, index)``.
- :func:`assign_splits` gives each index a split from the split fractions. The rule is prefix-stable:
  the split of index ``i`` does not depend on the total number of scenes, so a run extended from 100 to
  1000 scenes keeps its first 100 scenes (and their bytes) unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from parceldata.errors import ConfigError
from parceldata.schema import SPLITS

# Low two bits of every scene seed: the split's stream. 0 is left unused so that a seed of 0 (or any
# small hand-typed seed) never coincides with a derived one of any split.
SPLIT_CODES: dict[str, int] = {"train": 1, "val": 2, "test": 3}
_HASH_BITS = 61  # seeds stay below 2**63, so they fit a signed 64-bit integer in any JSON reader


def scene_seed(base_seed: int, split: str, index: int) -> int:
    """The seed of scene ``index`` of ``split`` in a run with ``base_seed``.

    Returns an int in ``[0, 2**63)`` whose two low bits are the split's code (so seeds of different
    splits never coincide) and whose high bits are a 61-bit hash of ``(base_seed, split, index)`` from
    ``numpy.random.SeedSequence`` (collision probability within a split of one million scenes ~2e-7).
    """
    if split not in SPLIT_CODES:
        raise ConfigError(f"unknown split {split!r}; known: {', '.join(SPLIT_CODES)}", field="splits")
    if not isinstance(base_seed, int | np.integer) or base_seed < 0:
        raise ConfigError(f"the seed must be a non-negative integer, got {base_seed!r}", field="seed")
    if index < 0:
        raise ValueError(f"scene index must be >= 0, got {index}")
    code = SPLIT_CODES[split]
    ss = np.random.SeedSequence(entropy=int(base_seed), spawn_key=(code, int(index)))
    lo, hi = (int(x) for x in ss.generate_state(2, dtype=np.uint32))
    h = ((hi << 32) | lo) & ((1 << _HASH_BITS) - 1)
    return (h << 2) | code


def split_of_seed(seed: int) -> str:
    """The split whose stream ``seed`` (from :func:`scene_seed`) belongs to."""
    code = int(seed) & 3
    for name, c in SPLIT_CODES.items():
        if c == code:
            return name
    raise ValueError(f"seed {seed} belongs to no split stream")


def check_fractions(fractions: Mapping[str, float], *, field: str = "splits") -> dict[str, float]:
    """Normalised split fractions in ``SPLITS`` order; refuses unknown names, negatives and all-zero."""
    out: dict[str, float] = {}
    for name, f in fractions.items():
        if name not in SPLIT_CODES:
            raise ConfigError(f"unknown split {name!r}; known: {', '.join(SPLITS)}", field=f"{field}.{name}")
        if isinstance(f, bool) or not isinstance(f, int | float) or not np.isfinite(f) or f < 0:
            raise ConfigError(f"split fraction must be a number >= 0, got {f!r}", field=f"{field}.{name}")
    total = float(sum(fractions.values()))
    if total <= 0:
        raise ConfigError("the split fractions sum to 0; give at least one split a positive share", field=field)
    for name in SPLITS:
        if fractions.get(name, 0) > 0:
            out[name] = float(fractions[name]) / total
    return out


def assign_splits(n: int, fractions: Mapping[str, float]) -> list[str]:
    """The split of each of the first ``n`` scene indices.

    Largest-deficit apportionment: index ``i`` goes to the split whose count lags furthest behind
    ``(i + 1) * fraction`` (ties to the earlier split in train, val, test order). After any prefix of
    ``k`` scenes, each split's count is within 1 of ``k * fraction``; the split of an index never
    depends on ``n``. No randomness is involved, so no generator is needed.
    """
    fr = check_fractions(fractions)
    names = list(fr)
    counts = dict.fromkeys(names, 0)
    out: list[str] = []
    for i in range(n):
        best = max(names, key=lambda s: ((i + 1) * fr[s] - counts[s], -names.index(s)))
        counts[best] += 1
        out.append(best)
    return out
