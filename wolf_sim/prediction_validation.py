"""A validation split for the world model: evaluation-like trajectories on TRAINING maps.

`wolf eval-prediction` scores kth and the held-out tunnel; choosing a checkpoint or fitting
the decision offsets (RSSM.decision_bias) on those scenes would make their tables optimistic.
This split is drawn the way the evaluation trajectory is (`evaluation_trajectory`: seeded
collision-free paths, steps of 1-3 m, yaw along the travel, the 40 deg mount), but on one
training map of each family, with another seed, so every choice can be made without looking
at kth or tunnel. The training data (wolf_sim.trajectory_sources) comes from other paths on
these maps, so the split measures generalisation to new trajectories, not to new maps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.observation import action, bound_action

# one training map per family of wolf_sim.scenes.registry.TRAIN_FAMILIES (no eval scene)
VALIDATION_SCENES: tuple[str, ...] = (
    "train_00", "train_01", "train_02", "train_03", "train_04", "train_05",
)  # fmt: skip
VALIDATION_SEED = 1  # kth / tunnel use seed 0


@dataclass(frozen=True)
class ValidationTrajectory:
    """One scene's trajectory: obs (T+1, 96, 96) uint8 O_0..O_T, actions (T, 4) a_t."""

    scene: str
    obs: np.ndarray
    actions: np.ndarray


def validation_split(
    scenes: tuple[str, ...] = VALIDATION_SCENES,
    steps: int = 100,
    seed: int = VALIDATION_SEED,
    cache: str | Path | None = None,
) -> list[ValidationTrajectory]:
    """Cast the split (the EvalConfig defaults of `wolf eval-prediction`); with `cache` a
    folder, each trajectory is stored there as <scene>-s<seed>-t<steps>.npz and read back."""
    from wolf_sim.prediction_eval import EvalConfig, _cast, evaluation_trajectory
    from wolf_sim.scenes import load_scene
    from wolf_sim.scenes.registry import REGISTRY
    from wolf_sim.world import SimWorld

    out = []
    for name in scenes:
        spec = REGISTRY.get(name)
        if spec is None or spec.set != "train":
            raise WolfError(f"validation scene {name!r} is not a training map")
        path = None if cache is None else Path(cache) / f"{name}-s{seed}-t{steps}.npz"
        if path is not None and path.is_file():
            with np.load(path) as z:
                out.append(ValidationTrajectory(name, z["obs"], z["actions"]))
            continue
        scene = load_scene(name)
        world = SimWorld(scene)
        poses = evaluation_trajectory(world.model, scene, steps + 1, np.random.default_rng(seed))
        obs, _ = _cast(world, poses, EvalConfig(seed=seed))
        traj = ValidationTrajectory(name, obs, action(poses[:-1], poses[1:]).astype(np.float32))
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(path, obs=traj.obs, actions=traj.actions)
        out.append(traj)
    return out


def predict_split(predictor, split: list[ValidationTrajectory]) -> list[np.ndarray]:
    """The predictor's probabilities of O_1..O_T along each trajectory, as `wolf
    eval-prediction` asks them (observe O_t with a_{t-1}, predict under bound(a_t)):
    one (T, 3, 96, 96) float32 array per trajectory."""
    out = []
    for traj in split:
        predictor.reset()
        probs = []
        for t in range(len(traj.actions)):
            predictor.observe(traj.obs[t], traj.actions[t - 1] if t else None)
            a = bound_action(np.asarray(traj.actions[t], np.float32))[None]
            probs.append(predictor.predict(a)[0])
        out.append(np.stack(probs))
    return out


def score_split(split: list[ValidationTrajectory], probs: list[np.ndarray], offsets=None) -> dict:
    """Table III figures of class maps argmax(log p + offsets) (offsets (3,), default 0):
    per scene and pooled over the split (one confusion matrix over every frame), and
    shift-last's pooled figures for reference."""
    from wolf_model.metrics import PredictionMetrics
    from wolf_planner.observation import UNKNOWN, BevConfig, shift_window

    d = np.zeros(3) if offsets is None else np.asarray(offsets, np.float64)
    pooled, shift = PredictionMetrics(), PredictionMetrics()
    scenes = {}
    bev = BevConfig()
    for traj, p in zip(split, probs, strict=True):
        m = PredictionMetrics()
        pred = (np.log(np.clip(p, 1e-12, None)) + d[None, :, None, None]).argmax(1)
        for t in range(len(traj.actions)):
            target, prev = traj.obs[t + 1], traj.obs[t]
            m.update(pred[t], target, prev=prev)
            pooled.update(pred[t], target, prev=prev)
            a = np.asarray(traj.actions[t], np.float64)
            sl = shift_window(prev, -a[:2], bev, fill=UNKNOWN)
            shift.update(sl, target, prev=prev)
        scenes[traj.scene] = m.summary()
    return {"scenes": scenes, "pooled": pooled.summary(), "shift_last": shift.summary()}


def fit_split_offsets(
    split: list[ValidationTrajectory],
    probs: list[np.ndarray],
    max_cells: int = 400_000,
    seed: int = 0,
) -> tuple[np.ndarray, float, float]:
    """The decision offsets (wolf_model.calibration.fit_decision_bias, over -2 .. 2 in steps
    of 0.1: an uncalibrated checkpoint wants offsets below -1) fitted on the split's cells
    (subsampled to `max_cells`) instead of training windows: (d, mIoU with d, with 0)."""
    import torch

    from wolf_model.calibration import fit_decision_bias

    lp = np.concatenate(
        [np.log(np.clip(p, 1e-12, None)).transpose(0, 2, 3, 1).reshape(-1, 3) for p in probs]
    )
    y = np.concatenate([traj.obs[1:].reshape(-1) for traj in split]).astype(np.int64)
    if len(y) > max_cells:
        pick = np.random.default_rng(seed).choice(len(y), max_cells, replace=False)
        lp, y = lp[pick], y[pick]
    grid = np.round(np.arange(-2.0, 2.0001, 0.1), 6)
    return fit_decision_bias(torch.from_numpy(lp), torch.from_numpy(y), grid)
