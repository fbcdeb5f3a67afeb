"""Score world-model checkpoints on the validation split (wolf_sim/prediction_validation.py:
evaluation-like trajectories on six TRAINING maps), to pick a checkpoint and fit its decision
offsets without looking at kth or tunnel.

    python benchmarks/wm_validation.py --checkpoints A.pt B.pt [--cache DIR] [--fit-offsets]
        [--write-offsets DIR] [--json OUT]

Per checkpoint: the pooled mIoU / known-cell / changed-cell (%) with the checkpoint's own
offsets, with none (plain argmax) and, with --fit-offsets, with offsets fitted on the split;
shift-last's pooled figures once. --write-offsets DIR writes a copy of each checkpoint with
the split-fitted offsets in its decision_bias (the probabilities are unchanged).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def _fig(s: dict) -> str:
    return f"{100 * s['miou']:.2f} / {100 * s['miou_known']:.2f} / {100 * s['miou_changed']:.2f}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoints", nargs="+", required=True)
    p.add_argument("--cache", default=None, help="folder for the cast trajectories (npz)")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--fit-offsets", action="store_true")
    p.add_argument("--write-offsets", default=None)
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import torch

    from wolf_model.loading import load_predictor
    from wolf_model.train import load_checkpoint
    from wolf_sim.prediction_validation import (
        fit_split_offsets,
        predict_split,
        score_split,
        validation_split,
    )

    t0 = time.perf_counter()
    split = validation_split(steps=args.steps, cache=args.cache)
    print(f"split: {len(split)} trajectories, {time.perf_counter() - t0:.0f} s", flush=True)
    results = {}
    for ck in args.checkpoints:
        t0 = time.perf_counter()
        pred = load_predictor(ck, threads=1)
        probs = predict_split(pred, split)
        own = pred.model.decision_bias.numpy().astype(np.float64)
        r = {"own_offsets": own.tolist(), "own": score_split(split, probs, own)}
        r["plain"] = score_split(split, probs)
        line = f"{ck}: own d {np.round(own, 2).tolist()} {_fig(r['own']['pooled'])}"
        line += f" | d=0 {_fig(r['plain']['pooled'])}"
        if args.fit_offsets or args.write_offsets:
            d, _, _ = fit_split_offsets(split, probs)
            r["fitted_offsets"] = d.tolist()
            r["fitted"] = score_split(split, probs, d)
            line += f" | fitted d {np.round(d, 2).tolist()} {_fig(r['fitted']['pooled'])}"
            if args.write_offsets:
                c = load_checkpoint(ck)
                c = {k: v for k, v in c.items() if k != "optimizer"}
                c["model"] = dict(c["model"], decision_bias=torch.from_numpy(d.astype(np.float32)))
                c["decision_offsets_from"] = "validation split (wolf_sim/prediction_validation.py)"
                out = Path(args.write_offsets) / Path(ck).name
                out.parent.mkdir(parents=True, exist_ok=True)
                torch.save(c, out)
                r["written"] = str(out)
        results[ck] = r
        print(line + f" ({time.perf_counter() - t0:.0f} s)", flush=True)
    print(f"shift-last: {_fig(r['plain']['shift_last'])}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
