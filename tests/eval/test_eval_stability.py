"""Stability (seed 001 section 3.3), sorting success and the latency protocol."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from parceldata.eval import latency, stability
from pycocotools import mask as mask_utils


def test_paired_iou_is_the_diagonal_of_pycocotools_iou():
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0, 50, (20, 2)), rng.uniform(1, 30, (20, 2))]
    b = a + rng.normal(0, 4, a.shape)
    b[:, 2:] = np.abs(b[:, 2:]) + 0.5
    ref = np.diag(mask_utils.iou(a, b, np.zeros(len(b), np.uint8)))
    np.testing.assert_allclose(stability.paired_box_iou(a, b), ref, atol=1e-12)


def test_pick_stability_hand_case():
    before = {1: [0, 0, 10, 10], 2: [20, 0, 10, 10], 3: [40, 0, 10, 10], 4: [60, 0, 10, 10]}
    after = {
        2: [20, 0, 10, 10],  # unmoved: IoU 1
        3: [41, 0, 10, 10],  # shifted 1 px: IoU 90/110 = 0.818 >= 0.7, stable
        4: [63, 0, 10, 10],
    }  # shifted 3 px: IoU 70/130 = 0.538, moved
    assert stability.pick_stability(before, after, picked=1) == pytest.approx(2 / 3)
    del after[2]  # a parcel that vanished from view counts as moved
    assert stability.pick_stability(before, after, picked=1) == pytest.approx(1 / 3)
    assert stability.pick_stability({1: [0, 0, 5, 5]}, {}, picked=1) is None
    assert stability.pick_stability_naive(before, after, picked=1) == pytest.approx(1 / 3)
    s = stability.stability_summary([2 / 3, 1.0, None, 1.0])
    assert s["stability_map"] == pytest.approx((2 / 3 + 2) / 3) and s["stable_pick_rate"] == pytest.approx(
        2 / 3
    )


def test_sorting_success_per_pick_and_round():
    rounds = [
        stability.RoundOutcome(n_parcels=6, attempts=6, sorted=6),
        stability.RoundOutcome(n_parcels=7, attempts=8, sorted=6),
        stability.RoundOutcome(n_parcels=8, attempts=8, sorted=8),
    ]
    out = stability.sorting_success(rounds)
    assert out["sorting_success_pick"] == pytest.approx(20 / 22)
    assert out["sorting_success_round"] == pytest.approx(2 / 3)
    with pytest.raises(ValueError):
        stability.RoundOutcome(n_parcels=3, attempts=2, sorted=3)


def test_latency_protocol_with_a_fake_clock():
    ticks = itertools.count()
    durations = iter([0.010, 0.030, 0.020, 0.040, 0.020])
    clock_state = {"t": 0.0}
    calls = []

    def clock() -> float:
        next(ticks)
        return clock_state["t"]

    def fn() -> None:
        calls.append(1)
        if len(calls) > 2:  # the 2 warm-up calls take no (fake) time
            clock_state["t"] += next(durations)

    rep = latency.measure_latency(fn, input_size=(1, 3, 480, 640), warmup=2, runs=5, threads=2, clock=clock)
    assert len(calls) == 7
    assert rep.median_ms == pytest.approx(20.0) and rep.fps == pytest.approx(50.0)
    assert rep.mean_ms == pytest.approx(24.0)
    assert (
        rep.threads == 2
        and rep.device == "cpu"
        and rep.batch_size == 1
        and rep.input_size == (1, 3, 480, 640)
    )
    assert rep.to_dict()["input_size"] == [1, 3, 480, 640]


def test_batched_stability_equals_per_pick():
    rng = np.random.default_rng(2)
    p, m = 50, 7
    before = np.c_[rng.uniform(0, 600, (p * m, 2)), rng.uniform(10, 120, (p * m, 2))].reshape(p, m, 4)
    after = before + rng.normal(0, 6, before.shape) * (rng.random((p, m, 1)) < 0.4)
    others = rng.random((p, m)) < 0.85
    others[0] = False  # a pick with no other parcel
    present = rng.random((p, m)) < 0.9
    got = stability.pick_stability_batch(before, after, others, present)
    for i in range(p):
        b = {j: before[i, j].tolist() for j in range(m) if others[i, j]}
        b[99] = [0, 0, 1, 1]  # the picked parcel itself
        a = {j: after[i, j].tolist() for j in range(m) if others[i, j] and present[i, j]}
        want = stability.pick_stability(b, a, picked=99)
        assert (np.isnan(got[i]) and want is None) or got[i] == pytest.approx(want)
