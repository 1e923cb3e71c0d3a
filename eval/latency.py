"""Latency and FPS protocol for the report's speed columns (seed 000 Tables 5-6, seed 001 Tables 2-3).

Protocol: batch size 1; ``warmup`` untimed calls (caches, lazy initialisation, cuDNN autotune), then
``runs`` timed calls, each timed alone with a monotonic clock (``time.perf_counter``) and, on a GPU,
with ``sync`` (e.g. ``torch.cuda.synchronize``) called before reading the clock so that queued
kernels are counted. Reported: the median (the headline figure, robust to scheduler hiccups),
mean, standard deviation, the 10th / 90th percentiles and the interquartile range, and FPS =
1 / median. The thread count, the device and the input size are recorded with the numbers, because
a CPU latency means nothing without them.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class LatencyReport:
    median_ms: float
    mean_ms: float
    std_ms: float
    p10_ms: float
    p90_ms: float
    iqr_ms: float
    fps: float  # 1000 / median_ms
    runs: int
    warmup: int
    batch_size: int
    threads: int | None
    device: str
    input_size: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["input_size"] = list(self.input_size)
        return d


def summarise_times(
    times_s: np.ndarray,
    *,
    warmup: int,
    threads: int | None,
    device: str,
    input_size: tuple[int, ...],
    batch_size: int = 1,
) -> LatencyReport:
    """Summary statistics of (N,) per-call times in seconds."""
    t = np.asarray(times_s, dtype=np.float64).reshape(-1) * 1000.0
    if t.size == 0 or not np.isfinite(t).all() or np.any(t < 0):
        raise ValueError("need at least one finite, non-negative time")
    med = float(np.median(t))
    q10, q25, q75, q90 = np.percentile(t, [10, 25, 75, 90])
    return LatencyReport(
        median_ms=med,
        mean_ms=float(t.mean()),
        std_ms=float(t.std(ddof=1)) if t.size > 1 else 0.0,
        p10_ms=float(q10),
        p90_ms=float(q90),
        iqr_ms=float(q75 - q25),
        fps=(1000.0 / med) if med > 0 else float("inf"),
        runs=int(t.size),
        warmup=warmup,
        batch_size=batch_size,
        threads=threads,
        device=device,
        input_size=tuple(input_size),
    )


def measure_latency(
    fn: Callable[[], Any],
    *,
    input_size: tuple[int, ...],
    device: str = "cpu",
    warmup: int = 5,
    runs: int = 30,
    threads: int | None = None,
    sync: Callable[[], Any] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> LatencyReport:
    """Time ``fn()`` (one batch-1 inference, inputs already prepared) by the protocol above.

    ``threads`` defaults to ``torch.get_num_threads()`` when torch is already imported (this module
    never imports it). ``clock`` is injectable so the protocol itself can be tested.
    """
    if warmup < 0 or runs < 1:
        raise ValueError("warmup must be >= 0 and runs >= 1")
    if threads is None and "torch" in sys.modules:
        threads = int(sys.modules["torch"].get_num_threads())
    for _ in range(warmup):
        fn()
    if sync is not None:
        sync()
    times = np.empty(runs)
    for i in range(runs):
        t0 = clock()
        fn()
        if sync is not None:
            sync()
        times[i] = clock() - t0
    return summarise_times(times, warmup=warmup, threads=threads, device=device, input_size=input_size)
