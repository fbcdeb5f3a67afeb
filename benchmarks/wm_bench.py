"""World-model inference latency for the planner: one posterior update and one batched prior
step + decode over N candidates (N = 8/16/32), on CPU, with the bundled (or a given) checkpoint.

    python benchmarks/wm_bench.py [--checkpoint CKPT] [--repeats 50] [--threads 1 2] [--reference]

Each figure is the median of `repeats` calls (and the minimum, which a busy shared machine
disturbs least). Target (issue 14): N = 16 in <= 20 ms on one CPU thread. The timed call is
the planner's, `WorldModelPredictor.predict` (RSSM.predict_branches). --reference also times,
interleaved call by call with it, the same prediction by the training-time path (img_step,
skip_input, the decoder's forward, calibrated softmax: what predict ran before issue 14's
inference work), and the largest difference of the two outputs.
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
    ap.add_argument(
        "--reference", action="store_true", help="also time the training-time decode path"
    )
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
        row, ref_row = [], []
        for n in args.sizes:
            actions = rng.uniform(-3, 3, (n, 4)).astype(np.float32)
            pred.predict(actions)  # warm-up
            if args.reference:
                diff = float(np.abs(_reference(pred, actions) - pred.predict(actions)).max())
                fast, ref = _timed_pair(pred.predict, _reference, pred, args.repeats, actions)
                row.append(fast)
                ref_row.append((*ref, diff))
            else:
                row.append(_timed(pred.predict, args.repeats, actions))
        cells = " ".join(f"{med:>6.2f}/{lo:<5.2f}" for med, lo in row)
        print(f"{threads:>7} {observe_ms[0]:>6.2f}/{observe_ms[1]:<4.2f} " + cells)
        if ref_row:
            cells = " ".join(f"{med:>6.2f}/{lo:<5.2f}" for med, lo, _ in ref_row)
            print(f"{'ref':>7} {'':>11} " + cells)
            print(f"   max |predict - reference| {max(d for *_, d in ref_row):.2e}")
        if threads == 1 and 16 in args.sizes:
            med = row[args.sizes.index(16)][0]
            verdict = "met" if med <= 20.0 else "MISSED"
            print(f"N = 16 on 1 thread: median {med:.2f} ms, target <= 20 ms: {verdict}")
    print("(median/min ms; paper Table II: 20-31 ms world-model response)")


def _reference(pred, actions: np.ndarray) -> np.ndarray:
    """predict's numbers by the training-time path (the decoder's forward with the
    calibration folded in, then the softmax), as WorldModelPredictor.predict computed them
    before issue 14's inference work (dce0aaf)."""
    import torch

    from wolf_model.rssm import State

    m, n = pred.model, actions.shape[0]
    with torch.no_grad():
        state = State(pred._state.h.expand(n, -1), pred._state.z.expand(n, -1, -1))
        a = torch.from_numpy(actions)
        nxt, _ = m.img_step(state, a, sample=False)
        if not m.uses_skip:
            return m.calibrated_probs(m.decode(nxt)).numpy()
        memory = None  # a memory model's (ModelConfig.memory)
        if pred._memory is not None:
            memory = (pred._memory[0].expand(n, -1, -1), pred._memory[1].expand(n, -1))
        skip = m.skip_input(pred._last_obs.expand(n, -1, -1), a, memory=memory)
        z = nxt.z.reshape(n, -1)
        logits = m.decoder(nxt.h, z, skip, 1.0 / m.calib_temperature, m.calib_bias)
        return torch.softmax(logits.float(), dim=1).numpy()


def _timed_pair(fn, ref, pred, repeats: int, actions) -> tuple[tuple, tuple]:
    """(median, min) wall ms of fn(actions) and of ref(pred, actions), alternated call by call
    so that both see the same machine load."""
    ts, rs = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(actions)
        t1 = time.perf_counter()
        ref(pred, actions)
        rs.append(1e3 * (time.perf_counter() - t1))
        ts.append(1e3 * (t1 - t0))
    return (float(np.median(ts)), float(np.min(ts))), (float(np.median(rs)), float(np.min(rs)))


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
