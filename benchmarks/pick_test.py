"""Pick-test throughput: 300 picks (50 rounds x 6 parcels) with the heuristic policy (issue 10 target:
<= 5 minutes on 2 cores). Prints the wall time and the compute split (simulation, rendering, perception).

    python benchmarks/pick_test.py [--rounds 50] [--workers 2] [--policy heuristic] [--preset default]
"""
from __future__ import annotations

import argparse
import tempfile
import time

from parceldata.eval.pick_test import PickTestConfig, run_pick_test


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=50)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--policy", default="heuristic")
    ap.add_argument("--preset", default="default")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    ptc = PickTestConfig(policy=a.policy, rounds=a.rounds, seed=a.seed, preset=a.preset, parcels=(6, 6), rerun=False)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        s = run_pick_test(ptc, out, workers=a.workers)
        wall = time.perf_counter() - t0
    c = s["compute_s"]
    busy = c["simulation"] + c["rendering"] + c["perception"]
    print(f"{a.policy}, preset {a.preset}: {s['rounds']} rounds, {s['picks']} picks in {wall:.1f} s wall "
          f"({a.workers} workers; {wall / max(s['picks'], 1):.3f} s per pick); "
          f"success {100 * s['sorting_success_pick']:.1f} %")
    for k in ("simulation", "rendering", "perception"):
        print(f"  {k:<11} {c[k]:7.1f} s  {100 * c[k] / max(busy, 1e-9):5.1f} %  {c[k] / max(s['picks'], 1):.3f} s/pick")
    print(f"  target: 300 picks <= 300 s on 2 cores -> {'met' if wall <= 300 else 'missed'}")


if __name__ == "__main__":
    main()
