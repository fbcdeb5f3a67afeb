"""Property-based bad input for the `wolf` command line (issue 19): generated bad command lines
for every command and malformed files for every reader (datasets, checkpoints, MJCF scenes,
benchmark manifests) must end in exit 2 with one line on stderr and no traceback.

The CLI runs in-process (`wolf_cli.main.main`), so a few hundred cases take seconds.
`benchmarks/cli_campaign.py` reruns the issue's cases and more generated ones in subprocesses
with time and memory limits.
"""

from __future__ import annotations

import contextlib
import io
import json
import math

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wolf_cli.main import main

FUZZ = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,  # the same cases on every run (CI must not flake on a new draw)
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def run_cli(argv: list[str]) -> tuple[int, str]:
    """(exit code, stderr) of `wolf ARGV` run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def assert_one_line_error(argv: list[str]) -> None:
    code, err = run_cli(argv)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and "error" in lines[0], (argv, err)
    assert "Traceback" not in err, (argv, err)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Plain files and folders the command lines name (module scope: hypothesis reuses it)."""
    d = tmp_path_factory.mktemp("fuzz")
    (d / "afile").write_text("a file\n")
    (d / "full").mkdir()
    (d / "full" / "old.txt").write_text("an earlier run\n")
    (d / "folder.pt").mkdir()
    from wolf_model.data import write_synthetic_dataset
    from wolf_sim.world import box_room_scene

    write_synthetic_dataset(d / "data" / "d.h5", episodes=1, length=4)
    (d / "room.xml").write_text(box_room_scene((6.0, 6.0, 3.0)).mjcf)
    return d


# ----------------------------------------------------------------------------- command lines
NON_FINITE = st.sampled_from(["nan", "inf", "-inf", "NaN", "+inf", "1e400", "-1e999"])
NOT_A_NUMBER = st.text(
    alphabet=st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"),
    min_size=0,
    max_size=8,
).filter(lambda t: not _is_float(t))


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _is_int(text: str) -> bool:
    try:
        int(text)
    except ValueError:
        return False
    return True


def bad_float(lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    """Strings no float option in [lo, hi] may accept: non-finite, non-numeric, out of range."""
    options = [NON_FINITE, NOT_A_NUMBER]
    if lo is not None:
        below = st.floats(max_value=lo, allow_nan=False, allow_infinity=False)
        options.append((below if lo_open else below.filter(lambda v: v < lo)).map(repr))
    if hi is not None:
        above = st.floats(min_value=hi, allow_nan=False, allow_infinity=False)
        options.append(above.filter(lambda v: v > hi).map(repr))
    return st.one_of(options)


def bad_int(lo: int):
    return st.one_of(
        st.integers(max_value=lo - 1).map(str),
        st.floats(allow_nan=True)
        .filter(lambda v: not (math.isfinite(v) and v == int(v)))
        .map(repr),
        NOT_A_NUMBER.filter(lambda t: not _is_int(t)),
    )


def bad_out(files):
    return st.sampled_from(
        [str(files / "afile"), str(files / "afile" / "x"), "/proc/wolf", "/sys/wolf", ""]
    )


# command -> (valid argv that needs no work before the bad option is found, {option: strategy})
def command_table(files) -> dict[str, tuple[list[str], dict]]:
    data, room = str(files / "data"), str(files / "room.xml")
    out = bad_out(files)
    ckpt = st.sampled_from(
        [str(files / "full"), str(files / "missing.pt"), str(files / "folder.pt"), ""]
    )
    return {
        "explore": (["--scene", room], {
            "--seed": bad_int(0), "--max-time": bad_float(0, 1e6, True),
            "--vmax": bad_float(0, 20, True), "--stuck-timeout": bad_float(0, None, True),
            "--lidar-pitch": bad_float(-90, 90, True), "--out": out, "--checkpoint": ckpt,
            "--start": st.sampled_from(["1,2", "nan,1,1", "1,inf,1", "a,b,c", "1,2,3,4,5"]),
            "--scene": st.just(""),
        }),
        "benchmark": (["--out", str(files / "bench")], {
            "--runs": bad_int(1), "--workers": bad_int(1), "--max-time": bad_float(0, 1e6, True),
            "--vmax": bad_float(0, 20, True), "--out": out, "--checkpoint": ckpt,
        }),
        "dataset generate": (["--episodes", "1", "--out", str(files / "gen")], {
            "--episodes": bad_int(1), "--workers": bad_int(1), "--seed": bad_int(0),
            "--max-time": bad_float(0, 1e6, True), "--period": bad_float(0, None, True),
            "--transitions-per-episode": bad_int(1), "--rays": bad_int(1),
            "--lidar-rate": bad_float(0, 1000, True), "--out": out,
            "--shard": st.sampled_from(["1/1", "2/1", "-1/3", "a/b", "3", "", "0/0", "1/2/3"]),
            "--vmax-range": st.sampled_from(["1", "2,1", "nan,2", "0,1", "1,inf", "1,30"]),
        }),
        "dataset inspect": ([data], {"--out": out}),
        "train": (["--data", data], {
            "--steps": bad_int(1), "--batch": bad_int(1), "--seq": bad_int(1),
            "--lr": bad_float(0, 1, True), "--warmup": bad_int(0), "--seed": bad_int(0),
            "--workers": bad_int(0), "--threads": bad_int(0), "--ckpt-every": bad_int(1),
            "--class-weight-power": bad_float(0), "--pred-scale": bad_float(0),
            "--head-lr-mult": bad_float(0, None, True), "--recon-every": bad_int(1),
            "--out": out, "--data": st.sampled_from([str(files / "none"), ""]),
        }),
        "eval-prediction": (["--scene", room], {
            "--steps": bad_int(1), "--seed": bad_int(0), "--threads": bad_int(1),
            "--lidar-dropout": bad_float(0, 1), "--lidar-noise": bad_float(0, 10),
            "--checkpoint": ckpt, "--noact-checkpoint": ckpt, "--out": out,
        }),
        "export": (["--checkpoint", str(files / "afile"), "--out", str(files / "m.pt")], {
            "--checkpoint": ckpt,
            "--out": st.sampled_from([str(files / "afile" / "m.pt"), "/proc/m.pt",
                                      str(files / "folder.pt"), str(files / "m.txt"), ""]),
        }),
        "sitl": (["--scene", "box_room"], {
            "--seed": bad_int(0), "--duration": bad_float(0, None, True),
            "--lidar-rpm": bad_float(300, 1200), "--drop-acks": bad_float(0, 1),
            "--heartbeat-stop-after": bad_float(0), "--lidar-stop-after": bad_float(0),
            "--mavlink-target": st.sampled_from(["x", ":1", "h:99999", "h:-1", "", "a:b"]),
            "--log": st.sampled_from([str(files / "afile" / "log"), "/proc/log", "",
                                      str(files / "full")]),
            "--param": st.sampled_from(["X", "=1", "A=nan", "A=b", "A=inf"]),
        }),
        "fly": (["--box=0,0,0,5,5,3", "--dry-run"], {
            "--connect": st.sampled_from([
                "udpin://:14540", "udpin://0.0.0.0", "udpin://0.0.0.0:x", "udpin://h:99999",
                "tcp://a:1", "serial://", "serial:///dev/ttyS0:0", ""]),
            "--vmax": bad_float(0, 20, True), "--takeoff-alt": bad_float(0, 100, True),
            "--max-time": bad_float(0, 1e6, True), "--seed": bad_int(0), "--out": out,
            "--checkpoint": ckpt,
            "--box": st.sampled_from(["0,0,0,1,1", "1,1,1,0,0,0", "nan,0,0,1,1,1", "a", ""]),
        }),
        "scene build": (["kth", "--out", str(files / "k.xml")], {
            "--out": st.sampled_from([str(files / "afile" / "x.xml"), "/proc/x.xml",
                                      str(files / "k.png"), str(files / "full"), ""]),
        }),
        "scene show": (["kth", "--out", str(files / "k.png")], {
            "--z": bad_float(), "--out": st.sampled_from([str(files / "k.xml"), "/sys/k.png"]),
        }),
        "scene import": (["map.pcd", "--out", str(files / "i.xml")], {
            "--voxel": bad_float(0, None, True),
            "--out": st.sampled_from([str(files / "afile" / "i.xml"), str(files / "i.png")]),
        }),
    }  # fmt: skip


@st.composite
def bad_command_line(draw, table):
    name = draw(st.sampled_from(sorted(table)))
    argv, options = table[name]
    argv = list(argv)
    for opt in draw(
        st.lists(st.sampled_from(sorted(options)), min_size=1, max_size=2, unique=True)
    ):
        value = draw(options[opt])
        if opt in argv:
            argv.pop(argv.index(opt) + 1)
            argv.remove(opt)
        argv.append(f"{opt}={value}")  # '=' keeps values that start with '-' values
    return [*name.split(), *argv]


def test_generated_bad_command_lines_are_one_line_errors(files):
    table = command_table(files)

    @settings(FUZZ, max_examples=300)
    @given(bad_command_line(table))
    def check(argv):
        assert_one_line_error(argv)

    check()


# ----------------------------------------------------------------------------- datasets
DATASET_MUTATIONS = (
    "drop_format", "drop_scene", "drop_cell_size", "drop_class_counts", "drop_frame",
    "wrong_format", "text_cell_size", "short_class_counts", "episodes_dataset",
    "drop_obs", "drop_action", "obs_shape", "obs_dtype", "action_shape", "truncate", "garbage",
)  # fmt: skip


def write_mutated_dataset(path, mutations: list[str], cut: float) -> None:
    """A valid one-episode dataset file with the given mutations applied."""
    from wolf_model.data import write_synthetic_dataset

    write_synthetic_dataset(path, episodes=1, length=4)
    with h5py.File(path, "a") as f:
        g = f["episodes"]["00000"]
        for m in mutations:
            kind, _, key = m.partition("_")
            if kind == "drop" and key in ("obs", "action"):
                if key in g:
                    del g[key]
            elif kind == "drop" and key in f.attrs:
                del f.attrs[key]
            elif m == "wrong_format":
                f.attrs["format"] = "other-dataset/9"
            elif m == "text_cell_size":
                f.attrs["cell_size"] = "wide"
            elif m == "short_class_counts":
                f.attrs["class_counts"] = np.ones(2)
            elif m == "episodes_dataset":
                del f["episodes"]
                f["episodes"] = np.zeros(3)
                break
            elif m == "obs_shape" and "obs" in g:
                del g["obs"]
                g["obs"] = np.zeros((4, 7, 7), np.uint8)
            elif m == "obs_dtype" and "obs" in g:
                obs = g["obs"][()]
                del g["obs"]
                g["obs"] = obs.astype(np.float32)
            elif m == "action_shape" and "action" in g:
                del g["action"]
                g["action"] = np.zeros((4, 2))
    data = path.read_bytes()
    if "truncate" in mutations:
        path.write_bytes(data[: int(cut * len(data))])
    if "garbage" in mutations:
        path.write_bytes(bytes(int(255 * cut) ^ b for b in data[:512]))


@FUZZ
@given(
    st.lists(st.sampled_from(DATASET_MUTATIONS), min_size=1, max_size=3, unique=True),
    st.floats(0.0, 0.95),
)
def test_malformed_datasets_are_one_line_errors(tmp_path_factory, mutations, cut):
    path = tmp_path_factory.mktemp("ds") / "bad.h5"
    write_mutated_dataset(path, mutations, cut)
    assert_one_line_error(["dataset", "inspect", str(path)])
    assert_one_line_error(["train", "--data", str(path), "--out", str(path.parent / "run"),
                           "--steps", "1", "--no-progress"])  # fmt: skip
    assert not (path.parent / "run" / "metrics.json").exists()


# ----------------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def bundled():
    import torch

    from wolf_model.loading import BUNDLED_CHECKPOINT

    return torch.load(BUNDLED_CHECKPOINT, map_location="cpu", weights_only=False)


CHECKPOINT_MUTATIONS = (
    "nan_weight", "inf_weight", "drop_model", "drop_model_config", "drop_format",
    "old_format", "bogus_config_key", "config_not_dict", "missing_weight", "not_a_dict",
    "truncate", "garbage",
)  # fmt: skip


@settings(FUZZ, max_examples=30)
@given(
    st.lists(st.sampled_from(CHECKPOINT_MUTATIONS), min_size=1, max_size=2, unique=True),
    st.floats(0.05, 0.95),
)
def test_malformed_checkpoints_are_one_line_errors(tmp_path_factory, bundled, mutations, cut):
    import torch

    d = tmp_path_factory.mktemp("ck")
    ck = dict(bundled, model=dict(bundled["model"]))
    floats = [k for k, v in ck["model"].items() if v.is_floating_point()]
    key = floats[int(cut * (len(floats) - 1))]
    for m in mutations:
        if m in ("nan_weight", "inf_weight") and key in ck.get("model", {}):
            w = ck["model"][key].clone()
            w.view(-1)[int(cut * (w.numel() - 1))] = float("nan" if m == "nan_weight" else "inf")
            ck["model"][key] = w
        elif m.startswith("drop_"):
            ck.pop(m[5:], None)
        elif m == "old_format":
            ck["format"] = "wolf-checkpoint/1"
        elif m == "bogus_config_key" and isinstance(ck.get("model_config"), dict):
            ck["model_config"] = dict(ck["model_config"], bogus=1)
        elif m == "config_not_dict":
            ck["model_config"] = "tiny"
        elif m == "missing_weight" and isinstance(ck.get("model"), dict):
            ck["model"].pop(key, None)
    path = d / "ck.pt"
    torch.save([1, 2] if "not_a_dict" in mutations else ck, path)
    data = path.read_bytes()
    if "truncate" in mutations:
        path.write_bytes(data[: int(cut * len(data))])
    if "garbage" in mutations:
        path.write_bytes(b"\x80\x02garbage" + data[:64])
    assert_one_line_error(["export", "--checkpoint", str(path), "--out", str(d / "m.pt")])
    assert not (d / "m.pt").exists()


# ----------------------------------------------------------------------------- MJCF scenes
ROOM_META = (
    "<mujoco><custom><numeric name='wolf_box' data='{box}'/>"
    "<numeric name='wolf_start' data='{start}'/></custom><worldbody>"
    "<geom type='box' pos='0 0 -0.1' size='6 6 0.1'/>"
    "<geom type='box' pos='2 2 1' size='{size}'/></worldbody></mujoco>"
)


@st.composite
def bad_mjcf(draw) -> str:
    """An MJCF text that must be refused: broken XML, a bad stored box or start, bad sizes."""
    kind = draw(st.sampled_from(["truncate", "insert", "box", "start", "size", "far"]))
    good = ROOM_META.format(box="-5 -5 0 5 5 3", start="-2 -2 1.2 0", size="1 1 1")
    if kind == "truncate":
        return good[: draw(st.integers(0, len(good) - len("</mujoco>") - 1))]
    if kind == "insert":
        at = draw(st.integers(0, len(good)))
        return good[:at] + draw(st.sampled_from(["<", "&", "<<>", "</a>", '"'])) + good[at:]
    if kind == "box":
        lo = draw(st.lists(st.floats(-10, 10), min_size=3, max_size=3))
        box = lo + [v - draw(st.floats(0, 5)) for v in lo]  # max <= min on every axis
        if draw(st.booleans()):
            box[draw(st.integers(0, 5))] = draw(st.sampled_from([math.nan, math.inf]))
        return ROOM_META.format(box=" ".join(map(str, box)), start="0 0 1 0", size="1 1 1")
    if kind == "start":  # inside the block at (2, 2, 1) or outside the box
        start = draw(st.sampled_from(["2 2 1 0", "2.5 1.5 0.5 0", "50 0 1 0", "0 0 -3 0",
                                      "0 0 10 0", "nan 0 1 0"]))  # fmt: skip
        return ROOM_META.format(box="-5 -5 0 5 5 3", start=start, size="1 1 1")
    if kind == "size":
        size = draw(st.sampled_from(["a b c", "1 1", "-1 1 1", "1 1 1 1 1", "nan 1 1"]))
        return ROOM_META.format(box="-5 -5 0 5 5 3", start="-2 -2 1.2 0", size=size)
    return (  # two boxes kilometres apart, no stored box: a map too large to explore
        "<mujoco><worldbody><geom type='box' pos='0 0 1' size='1 1 1'/>"
        f"<geom type='box' pos='{draw(st.integers(3000, 90000))} 0 1' size='1 1 1'/>"
        "</worldbody></mujoco>"
    )


@FUZZ
@given(bad_mjcf())
def test_malformed_mjcf_files_are_one_line_errors(tmp_path_factory, text):
    d = tmp_path_factory.mktemp("mjcf")
    (d / "bad.xml").write_text(text)
    assert_one_line_error(["scene", "build", str(d / "bad.xml"), "--out", str(d / "out.xml")])
    assert not (d / "out.xml").exists()


# ----------------------------------------------------------------------------- benchmark manifest
@settings(FUZZ, max_examples=20)
@given(st.one_of(st.binary(max_size=64).map(lambda b: b.decode("latin-1")),
                 st.dictionaries(st.text(max_size=5), st.integers(), max_size=3).map(json.dumps)))  # fmt: skip
def test_foreign_benchmark_folders_are_refused(files, tmp_path_factory, manifest):
    d = tmp_path_factory.mktemp("bench")
    (d / "benchmark.json").write_text(manifest)
    argv = ["benchmark", "--scenes", str(files / "room.xml"), "--planners", "epic", "--runs", "1",
            "--out", str(d), "--quiet"]  # fmt: skip
    assert_one_line_error(argv)
    assert sorted(p.name for p in d.iterdir()) == ["benchmark.json"]  # untouched
