"""World-model inference latency for the planner: one posterior update and one batched prior
step + decode over N candidates (N = 8/16/32), on CPU, with the bundled (or a given) checkpoint.

    python benchmarks/wm_bench.py [--checkpoint CKPT] [--repeats 50] [--threads 1 2]

Each figure is the median of `repeats` calls (and the minimum, which a busy shared machine
disturbs least). Target (issue 14): N = 16 in <= 20 ms on one CPU thread.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--checkpoint", default=None, help="default: assets/models/wolf_tiny.pt")
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    args = ap.parse_args()

    import torch

    from wolf_sim.predictor import BUNDLED_CHECKPOINT, load_predictor

    ckpt = args.checkpoint or BUNDLED_CHECKPOINT
    rng = np.random.default_rng(0)
    print(
        f"checkpoint {ckpt}  torch {torch.__version__}  cpus {os.cpu_count()}  load {os.getloadavg()}"
    )
    print(
        f"{'threads':>7} {'observe ms':>11} "
        + " ".join(f"{'N=' + str(n) + ' ms':>9}" for n in args.sizes)
    )
    for threads in args.threads:
        pred = load_predictor(ckpt, threads=threads)
        obs = rng.integers(0, 3, (96, 96), dtype=np.uint8)
        pred.observe(obs, None)
        zero = np.zeros(4, np.float32)
        observe_ms = _timed(pred.observe, args.repeats, obs, zero)
        row = []
        for n in args.sizes:
            actions = rng.uniform(-3, 3, (n, 4)).astype(np.float32)
            pred.predict(actions)  # warm-up
            row.append(_timed(pred.predict, args.repeats, actions))
        cells = " ".join(f"{med:>6.2f}/{lo:<5.2f}" for med, lo in row)
        print(f"{threads:>7} {observe_ms[0]:>6.2f}/{observe_ms[1]:<4.2f} " + cells)
        if threads == 1 and 16 in args.sizes:
            med = row[args.sizes.index(16)][0]
            verdict = "met" if med <= 20.0 else "MISSED"
            print(f"N = 16 on 1 thread: median {med:.2f} ms, target <= 20 ms: {verdict}")
    print("(median/min ms; paper Table II: 20-31 ms world-model response)")


def _timed(fn, repeats: int, *args) -> tuple[float, float]:
    """(median, min) wall ms of `repeats` calls fn(*args)."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        ts.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(ts)), float(np.min(ts))


if __name__ == "__main__":
    main()
