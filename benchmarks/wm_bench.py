"""World-model inference latency for the planner: one posterior update and one batched prior
step over N candidates (N = 8/16/32), on CPU, with the bundled (or a given) checkpoint.

    python benchmarks/wm_bench.py [--checkpoint CKPT] [--repeats 20] [--threads 1 2]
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
    ap.add_argument("--repeats", type=int, default=20)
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
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            pred.observe(obs, np.zeros(4, np.float32))
        observe_ms = 1e3 * (time.perf_counter() - t0) / args.repeats
        row = []
        for n in args.sizes:
            actions = rng.uniform(-3, 3, (n, 4)).astype(np.float32)
            pred.predict(actions)  # warm-up
            t0 = time.perf_counter()
            for _ in range(args.repeats):
                pred.predict(actions)
            row.append(1e3 * (time.perf_counter() - t0) / args.repeats)
        print(f"{threads:>7} {observe_ms:>11.2f} " + " ".join(f"{ms:>9.2f}" for ms in row))
    print("target: <= 30 ms for N = 16 (paper Table II: 20-31 ms world-model response)")


if __name__ == "__main__":
    main()
