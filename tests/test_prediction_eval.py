"""Table III evaluation (wolf_sim/prediction_eval.py, `wolf eval-prediction`)."""

import json
from dataclasses import replace

import h5py
import numpy as np
import pytest
import torch

from wolf_cli.main import main
from wolf_model.config import ModelConfig
from wolf_model.data import write_synthetic_dataset
from wolf_model.errors import ModelError
from wolf_model.inference import WorldModelPredictor
from wolf_model.metrics import confusion_matrix, mean_iou
from wolf_model.train import TrainConfig, list_checkpoints, train
from wolf_planner.errors import WolfError
from wolf_planner.observation import OCCUPIED, UNKNOWN, BevConfig, cell_centers, shift_window
from wolf_sim import prediction_eval as pe
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes import load_scene
from wolf_sim.scenes.free_space import points_clear
from wolf_sim.scenes.scene import Scene
from wolf_sim.world import SimWorld, box_room_scene

torch.set_num_threads(1)
MICRO = ModelConfig(name="micro", deter=64, hidden=16, stoch=8, classes=4, depth=4)
# Noise-free, repetitive pattern: two scans from one pose are identical.
STATIC = pe.EvalConfig(lidar=LidarConfig(pattern="vlp16", range_noise_std=0.0, dropout=0.0))
METRIC_KEYS = {"miou", "iou_per_class", "known_miou", "changed_iou"}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    """(full, no-action) checkpoints of a micro model trained 2 steps (untrained weights)."""
    d = tmp_path_factory.mktemp("pe")
    write_synthetic_dataset(d / "data" / "d.h5", episodes=1, length=6)
    out = {}
    for key, cfg in (
        ("full", MICRO),
        ("noact", replace(MICRO, name="micro-noact", action_input=False)),
    ):
        train(
            TrainConfig(
                data=str(d / "data"),
                out=str(d / key),
                model_config=cfg,
                steps=2,
                batch=1,
                seq=4,
                lr=1e-3,
                warmup=0,
                device="cpu",
                progress=False,
            )  # fmt: skip
        )
        out[key] = str(list_checkpoints(d / key)[-1])
    return out


def _room(extra=()) -> Scene:
    """16 x 12 x 3 m room (x in [-8, 8], y in [-6, 6]) with optional extra boxes."""
    sx, sy, sz, w = 16.0, 12.0, 3.0, 0.2
    h = w / 2
    boxes = [
        ("floor", (0, 0, -h), (sx / 2 + w, sy / 2 + w, h)),
        ("ceiling", (0, 0, sz + h), (sx / 2 + w, sy / 2 + w, h)),
        ("wall_e", (sx / 2 + h, 0, sz / 2), (h, sy / 2 + w, sz / 2)),
        ("wall_w", (-sx / 2 - h, 0, sz / 2), (h, sy / 2 + w, sz / 2)),
        ("wall_n", (0, sy / 2 + h, sz / 2), (sx / 2, h, sz / 2)),
        ("wall_s", (0, -sy / 2 - h, sz / 2), (sx / 2, h, sz / 2)),
        *extra,
    ]
    geoms = "".join(
        f'<geom name="{n}" type="box" group="0" pos="{p[0]} {p[1]} {p[2]}" '
        f'size="{s[0]} {s[1]} {s[2]}"/>'
        for n, p, s in boxes
    )
    return Scene(
        name="room",
        family="test",
        seed=0,
        mjcf=f'<mujoco><worldbody><body name="room">{geoms}</body></worldbody></mujoco>',
        box_min=np.array([-sx / 2, -sy / 2, 0.0]),
        box_max=np.array([sx / 2, sy / 2, sz]),
        start=np.array([-4.0, 0.0, 1.2, 0.0]),
    )


def test_copy_last_is_perfect_on_identical_poses():
    scene = box_room_scene()
    poses = np.tile([1.0, -2.0, 1.5, 0.3], (4, 1))
    r = pe.evaluate_prediction(
        scene, poses, {"copy_last": pe.CopyLast(), "shift_last": pe.ShiftLast()}, STATIC
    )
    assert np.array_equal(r.obs[0], r.obs[-1])
    assert (r.obs[0] == OCCUPIED).sum() > 100  # the walls are in the window
    for k in ("copy_last", "shift_last"):
        assert r.metrics[k]["miou"] == 1.0
        assert r.metrics[k]["changed_cells"] == 0
    table = pe.table3_dict(r, ("copy_last", "shift_last"))
    assert table["methods"]["copy_last"]["changed_iou"] is None  # no changed cell: undefined


def test_shift_last_beats_copy_last_on_a_straight_translation():
    scene = box_room_scene(size=(24.0, 16.0, 4.0))
    poses = np.array([[x, 0.0, 1.5, 0.0] for x in np.arange(-8.0, 8.1, 2.0)])
    r = pe.evaluate_prediction(
        scene, poses, {"copy_last": pe.CopyLast(), "shift_last": pe.ShiftLast()}, STATIC
    )
    assert np.allclose(r.actions[:, 0], 2.0) and np.allclose(r.actions[:, 1:], 0.0)
    # shift-last is O_t re-centred on the next position, unknown where nothing was seen.
    for t in range(len(r.actions)):
        expect = shift_window(r.obs[t], (-2.0, 0.0), BevConfig(), fill=UNKNOWN)
        assert np.array_equal(r.predictions["shift_last"][t], expect)
    copy, shift = r.metrics["copy_last"], r.metrics["shift_last"]
    assert shift["miou"] > copy["miou"] + 0.1, (shift["miou"], copy["miou"])
    assert shift["miou_changed"] > copy["miou_changed"]


def _behind_rate(grid: np.ndarray, n_rays: int = 3600, gap: float = 2.0) -> float:
    """Fraction of rays from the window centre along which an OCCUPIED cell lies more than
    `gap` cells behind the ray's first OCCUPIED cell (something seen through a wall)."""
    n = grid.shape[0]
    o = np.full(2, n / 2.0)
    r = np.arange(0.0, 0.75 * n, 0.05)
    bad = 0
    for th in (np.arange(n_rays) + 0.5) * (2 * np.pi / n_rays):
        c = np.floor(o + r[:, None] * [np.cos(th), np.sin(th)]).astype(int)
        ok = np.all((c >= 0) & (c < n), axis=1)
        occ = grid[c[ok, 0], c[ok, 1]] == OCCUPIED
        if occ.any():
            d1 = r[ok][np.argmax(occ)]
            bad += bool(np.any(occ & (r[ok] > d1 + gap)))
    return bad / n_rays


def test_map_completion_projects_with_sensor_visibility():
    # A 4 m partition at x = 3 hides the east wall's middle from (-4, 0); the two side poses
    # see that wall and the space behind the partition first.
    scene = _room([("partition", (3.0, 0.0, 1.5), (0.1, 2.0, 1.5))])
    cfg = replace(STATIC, lidar=LidarConfig(range_noise_std=0.0, dropout=0.0))
    poses = np.array([[0, 5, 1.2, 0], [0, -5, 1.2, 0], [-2, 0, 1.2, 0], [-4, 0, 1.2, 0.0]])
    obs, scans = pe.cast_observations(scene, poses, cfg)
    mc = pe.MapCompletionBaseline(scene, cfg.bev)
    for s in scans[:3]:
        mc.integrate(s)
    completed = mc.completed()
    p = poses[3, :2]
    pred = mc.project(completed, p)
    cc = cell_centers(p, cfg.bev)

    def global_class(mask):  # completed-map class at the window cell centres (unknown outside)
        g = np.floor((cc[mask] - mc.origin) / mc.res).astype(int)
        inside = np.all((g >= 0) & (g < mc.size), axis=1)
        out = np.full(len(g), UNKNOWN, np.uint8)
        out[inside] = completed[g[inside, 0], g[inside, 1]]
        return out

    behind = (np.abs(cc[..., 1]) < 1.5) & (cc[..., 0] > 4.0) & (cc[..., 0] < 7.5)
    wall = (np.abs(cc[..., 1]) < 2.5) & (cc[..., 0] > 8.0) & (cc[..., 0] < 8.5)
    assert np.all(global_class(behind) == 1) and np.all(global_class(wall) == OCCUPIED)
    assert np.all(pred[behind] == UNKNOWN) and np.all(pred[wall] == UNKNOWN)
    assert np.all(obs[3][wall] == UNKNOWN)  # the sensor agrees
    # Nothing behind a wall along rays (up to the grid's grazing cases, as in O_t itself),
    # unlike the completed map pasted into the window.
    naive = global_class(np.ones(cc.shape[:2], bool)).reshape(pred.shape)
    assert _behind_rate(pred) <= min(0.05, _behind_rate(obs[3]) + 0.02)
    assert _behind_rate(naive) > 0.3
    assert mean_iou(confusion_matrix(obs[3], pred)) > 0.8
    # Range: nothing known beyond max_range (+ half a cell diagonal).
    short = pe.MapCompletionBaseline(scene, cfg.bev, pe.MapCompletionConfig(max_range=5.0))
    d = np.linalg.norm(cc - p, axis=-1)
    assert d[short.project(completed, p) != UNKNOWN].max() <= 5.0 + cfg.bev.cell * 0.71


def test_every_method_meets_the_protocol(checkpoints):
    scene = box_room_scene()
    full = pe.WorldModelMethod(WorldModelPredictor.load(checkpoints["full"]))
    methods = [full, pe.MapCompletionBaseline(scene), pe.CopyLast(), pe.ShiftLast()]
    poses = np.array([[0.0, 0.0, 1.5, 0.0], [1.5, 1.0, 1.5, 0.5]])
    obs, scans = pe.cast_observations(scene, poses, STATIC)
    a = pe.action(poses[0], poses[1])
    for m in methods:
        assert isinstance(m, pe.NextObservationMethod), m
        m.reset()
        out = m.step(obs[0], scans[0], poses[0], None, a)
        assert out.shape == (96, 96) and out.dtype == np.uint8 and out.max() <= 2, m.name


def test_world_model_alignment_matches_a_manual_replay(checkpoints):
    """full: observe(O_t, a_{t-1}) then predict(a_t), the class map with the model's decision
    offsets (argmax(log p + d)): replayed by hand."""
    scene = box_room_scene()
    poses = np.array([[0, 0, 1.5, 0], [2, 0, 1.5, 0.4], [2, 2.5, 1.5, 1.0], [0, 2, 1.5, 2.0]])
    method = pe.WorldModelMethod(WorldModelPredictor.load(checkpoints["full"]))
    r = pe.evaluate_prediction(scene, poses, {"full": method}, STATIC)
    ref = WorldModelPredictor.load(checkpoints["full"])
    for t in range(len(r.actions)):
        ref.observe(r.obs[t], r.actions[t - 1] if t else None)
        probs = ref.predict(r.actions[t][None])[0]
        d = ref.model.decision_bias.numpy()[:, None, None]
        expect = (np.log(np.maximum(probs, 1e-12)) + d).argmax(0)
        assert np.array_equal(r.predictions["full"][t], expect)
        assert np.array_equal(ref.decide(probs), expect)
        assert np.array_equal(r.reconstructions[t], ref.reconstruct().argmax(0))
    assert r.metrics["full"]["frames"] == 3


def test_evaluation_trajectory_is_seeded_bounded_and_clear():
    scene = load_scene("kth")
    world = SimWorld(scene)
    a = pe.evaluation_trajectory(world.model, scene, 25, np.random.default_rng(3))
    b = pe.evaluation_trajectory(world.model, scene, 25, np.random.default_rng(3))
    c = pe.evaluation_trajectory(world.model, scene, 25, np.random.default_rng(4))
    assert a.shape == (25, 4) and np.array_equal(a, b) and not np.array_equal(a, c)
    steps = np.linalg.norm(np.diff(a[:, :3], axis=0), axis=1)
    assert steps.max() <= 3.0 + 1e-9 and steps.mean() > 1.0
    assert np.ptp(a[:, 3]) > 0.5  # the heading changes
    assert np.all(a[:, 2] == scene.start[2])
    assert points_clear(world.model, world.data, a[:, :3], clearance=0.5).all()
    assert np.all((a[:, :2] > scene.box_min[:2]) & (a[:, :2] < scene.box_max[:2]))


def test_mission_trajectory_subsamples_recorded_poses(checkpoints, tmp_path):
    path = tmp_path / "mission.h5"
    x = np.arange(15.0, 35.0, 0.4)  # along kth's east-west corridor (y = 12.8 m)
    pose = np.column_stack([x, np.full_like(x, 12.8), np.full_like(x, 1.2), np.zeros((len(x), 4))])
    with h5py.File(path, "w") as f:
        f.attrs["scene"] = "kth"
        f.create_dataset("pose", data=pose)
    poses = pe.mission_trajectory(path, "kth", spacing=2.0)
    steps = np.diff(poses[:, 0])
    assert poses.shape[1] == 4 and np.all(steps >= 2.0 - 1e-9) and np.all(steps <= 2.4 + 1e-9)
    table = pe.run_table3(checkpoints["full"], scene="kth", steps=3, trajectory=path)
    assert table["steps"] == 3 and table["trajectory"]["source"] == str(path)
    assert table["trajectory"]["step_m"]["min"] >= 2.0 - 1e-9
    with pytest.raises(WolfError, match="recorded in scene"):
        pe.mission_trajectory(path, "garage")
    with pytest.raises(WolfError, match="not found"):
        pe.mission_trajectory(tmp_path / "nope.h5")


def _check_method(entry):
    assert set(entry) >= METRIC_KEYS
    assert isinstance(entry["iou_per_class"], list) and len(entry["iou_per_class"]) == 3
    for v in [entry["miou"], entry["known_miou"], *entry["iou_per_class"]]:
        assert isinstance(v, float) and 0.0 <= v <= 1.0
    assert entry["changed_iou"] is None or 0.0 <= entry["changed_iou"] <= 1.0


def test_cli_writes_table3_on_kth(checkpoints, tmp_path, capsys):
    out = tmp_path / "t3"
    argv = ["eval-prediction", "--checkpoint", checkpoints["full"], "--scene", "kth"]
    rc = main(
        [*argv, "--noact-checkpoint", checkpoints["noact"], "--steps", "5", "--out", str(out)]
    )
    assert rc == 0
    assert "Ours (full)" in capsys.readouterr().out
    table = json.loads((out / "table3.json").read_text())
    assert set(table["methods"]) == set(pe.METHODS) and table["steps"] == 5
    for k in pe.METHODS:
        _check_method(table["methods"][k])
    mc = table["methods"]["map_completion"]["miou"]
    full = table["methods"]["full"]
    assert full["improvement_over_map_completion_pp"] == pytest.approx(100 * (full["miou"] - mc))
    md = (out / "table3.md").read_text()
    assert "| Method | Action-conditioned | mIoU (%) |" in md and "Ours w/o action" in md
    assert (out / "prediction.png").stat().st_size > 10_000

    # Without the ablation checkpoint it is reported missing, not faked; runs are repeatable.
    t1 = pe.run_table3(checkpoints["full"], scene="kth", steps=2)
    t2 = pe.run_table3(checkpoints["full"], scene="kth", steps=2)
    assert t1["methods"]["no_action"] is None and "noact" in t1["missing"]["no_action"]
    assert t1["methods"] == t2["methods"]


def test_cli_bad_input_gives_one_line_errors(checkpoints, tmp_path, capsys):
    import torch

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    old = tmp_path / "old.pt"  # a checkpoint of the previous architecture (pure decoder)
    torch.save({"format": "wolf-checkpoint/1", "model": {}, "model_config": {}}, old)
    cases = [
        (["--checkpoint", str(tmp_path / "missing.pt"), "--scene", "kth"], "checkpoint not found"),
        (["--checkpoint", str(bad), "--scene", "kth"], "not a readable checkpoint"),
        (["--checkpoint", checkpoints["full"], "--scene", "atlantis"], "unknown scene"),
        (["--checkpoint", checkpoints["noact"], "--scene", "kth"], "no-action ablation"),
        (
            ["--checkpoint", checkpoints["full"], "--noact-checkpoint", checkpoints["full"]],
            "action-conditioned",
        ),
        (["--checkpoint", checkpoints["full"], "--steps", "0"], "--steps"),
        (["--checkpoint", str(old), "--scene", "kth"], "older world-model architecture"),
    ]
    for args, msg in cases:
        assert main(["eval-prediction", *args]) == 2, args
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1, (args, err)
    with pytest.raises(ModelError):
        pe.load_world_model(bad)


def test_default_run_evaluates_the_bundled_models_with_calibration(tmp_path):
    """`wolf eval-prediction --scene kth --out DIR` with no checkpoint flags fills every row."""
    assert main(["eval-prediction", "--scene", "kth", "--steps", "2", "--out", str(tmp_path)]) == 0
    table = json.loads((tmp_path / "table3.json").read_text())
    assert all(table["methods"][k] is not None for k in pe.METHODS), table["missing"]
    for k in ("full", "no_action"):
        cal = table["methods"][k]["calibration"]
        assert 0.0 <= cal["free"]["ece"] <= 1.0 and 0.0 <= cal["occupied"]["ece"] <= 1.0
        assert sum(cal["free"]["count"]) == 2 * 96 * 96
    assert "ECE free" in (tmp_path / "table3.md").read_text()
    assert (tmp_path / "reliability.png").stat().st_size > 5_000
