"""How often a predictive frontier cell is really free: the world model against the truth.

Flies `wolf` with the world model (bundled checkpoint by default) while an `OraclePredictor`
renders, for the same candidate motions, the scans the drone would really take there. For every
predictive frontier the planner receives, each cell is checked against the oracle's raster of
the branches that proposed it (aligned the same way as the predictions):

    python benchmarks/predictive_precision.py --scenes kth garage --max-time 90 [--planner wolf-literal]

Prints per scene: planning steps, predictive frontiers and cells, and the fraction of cells the
real next scans see free (precision), see occupied (the model put free space inside a wall), or
do not see at all. Raw branch predictions are scored the same way (cells predicted free with
s_free >= tau_free inside never-observed space).
"""

from __future__ import annotations

import argparse

import numpy as np

import wolf_planner.predictive as predictive
from wolf_planner.observation import FREE, OCCUPIED, UNKNOWN


class AuditedPredictor:
    """Forwards to the model and keeps the oracle's rendering of the same candidates."""

    def __init__(self, model, oracle):
        self.model, self.oracle = model, oracle
        self.last_truth: np.ndarray | None = None

    def reset(self) -> None:
        self.model.reset()
        self.oracle.reset()

    def observe(self, obs, prev_action) -> None:
        self.model.observe(obs, prev_action)
        self.oracle.observe(obs, prev_action)

    def predict(self, actions):
        self.last_truth = self.oracle.predict(actions)
        return self.model.predict(actions)


def _score(step, truth_probs, bev, tau_free: float, counts: dict) -> None:
    """Accumulate frontier-cell and raw-branch outcomes of one planning step into counts."""
    truth, tvalid = predictive.align_predictions(truth_probs, step.actions, bev)
    tcls = truth.argmax(axis=1)  # (N, S, S)
    for pf in step.frontiers:
        i, j = pf.cells[:, 0], pf.cells[:, 1]
        seen_free = np.zeros(len(i), dtype=bool)
        seen_occ = np.zeros(len(i), dtype=bool)
        for b in pf.branches:
            ok = tvalid[b, i, j]
            seen_free |= ok & (tcls[b, i, j] == FREE)
            seen_occ |= ok & (tcls[b, i, j] == OCCUPIED)
        counts["frontiers"] += 1
        counts["cells"] += len(i)
        counts["free"] += int(seen_free.sum())
        counts["occupied"] += int((seen_occ & ~seen_free).sum())
        counts["unseen"] += int((~seen_free & ~seen_occ).sum())
    # raw branches: confident free predictions where the local observation knows nothing
    pred_free = (step.aligned[:, FREE] >= tau_free) & step.valid
    unknown_truth = tcls == UNKNOWN
    counts["raw_cells"] += int(pred_free.sum())
    counts["raw_free"] += int((pred_free & (tcls == FREE) & tvalid).sum())
    counts["raw_occupied"] += int((pred_free & (tcls == OCCUPIED) & tvalid).sum())
    counts["raw_unseen"] += int((pred_free & (unknown_truth | ~tvalid)).sum())


def audit(
    scene: str, max_time: float, checkpoint: str | None, seed: int, planner: str = "wolf"
) -> dict:
    """Fly `planner` (wolf or wolf-literal: the world-model planners) on `scene` for max_time
    sim s and score its predictive frontiers."""
    import wolf_sim.mission as mission
    import wolf_sim.predictor as predictor_module
    from wolf_sim.oracle import OraclePredictor

    counts = dict.fromkeys(
        ["steps", "frontiers", "cells", "free", "occupied", "unseen"]
        + ["raw_cells", "raw_free", "raw_occupied", "raw_unseen"],
        0,
    )
    model = None if checkpoint == "oracle" else predictor_module.load_predictor(checkpoint)
    holder: dict = {}
    original_backend = mission.SimBackend
    original_step = predictive.PredictiveFrontierGenerator.step

    def backend_factory(*args, **kwargs):
        backend = original_backend(*args, **kwargs)
        oracle = OraclePredictor(backend, seed=seed)
        # checkpoint "oracle": score the oracle against itself (the check of this script)
        flown = oracle if checkpoint == "oracle" else model
        holder["audited"] = AuditedPredictor(flown, oracle)
        return backend

    def scored_step(self, predictor, *args, **kwargs):
        step = original_step(self, predictor, *args, **kwargs)
        if step.actions.shape[0] and predictor.last_truth is not None:
            counts["steps"] += 1
            _score(step, predictor.last_truth, self.bev_config, self.config.tau_free, counts)
        return step

    mission.SimBackend = backend_factory
    predictive.PredictiveFrontierGenerator.step = scored_step
    original_load = predictor_module.load_predictor
    predictor_module.load_predictor = lambda *a, **k: holder["audited"]
    try:
        mission.run_mission(
            mission.MissionConfig(  # in-process planner: the patches above must reach it
                scene=scene, planner=planner, max_time=max_time, seed=seed, planner_process=False
            ),
            progress=False,
        )
    finally:
        mission.SimBackend = original_backend
        predictive.PredictiveFrontierGenerator.step = original_step
        predictor_module.load_predictor = original_load
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", nargs="+", default=["kth", "garage"])
    parser.add_argument("--max-time", type=float, default=90.0, help="sim s per scene")
    parser.add_argument(
        "--checkpoint", default=None, help="default: the bundled model; 'oracle' checks the script"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--planner", default="wolf", choices=["wolf", "wolf-literal"],
        help="wolf-literal: Algorithm 1 read word for word (PAPER_READINGS)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    print(
        "scene    steps frontiers  cells  free%  occupied%  unseen%  | raw cells  free%  "
        "occupied%  unseen%"
    )
    for scene in args.scenes:
        c = audit(scene, args.max_time, args.checkpoint, args.seed, args.planner)
        cells, raw = max(1, c["cells"]), max(1, c["raw_cells"])
        print(
            f"{scene:<8} {c['steps']:5d} {c['frontiers']:9d} {c['cells']:6d} "
            f"{100 * c['free'] / cells:6.1f} {100 * c['occupied'] / cells:10.1f} "
            f"{100 * c['unseen'] / cells:8.1f}  | {c['raw_cells']:9d} "
            f"{100 * c['raw_free'] / raw:6.1f} {100 * c['raw_occupied'] / raw:10.1f} "
            f"{100 * c['raw_unseen'] / raw:8.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
