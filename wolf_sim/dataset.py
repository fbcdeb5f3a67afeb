"""World-model datasets: many exploration episodes recorded as HDF5 shards (wolf_model.data layout).

An episode is one exploration flight on a training map with a planner (epic / fuel / nearest),
a maximum speed, a seed and a random collision-free start drawn from a generator seeded by
(dataset seed, episode index): episode k is the same whatever machine, shard or worker runs it.
A transition is recorded at the first scan at or after every `period` s of sim time:
obs = wolf_planner.observation.rasterize(scan, position) (96, 96) uint8, pose (x, y, z, yaw)
and is_first; action[t] is the increment t -> t+1 (actions_from_poses), so with the default
0.5 s and vmax <= 4 m/s the increments stay <= 2 m, inside the 3 m candidate bound (eq. 12).

Modes: "fast" flies a KinematicBackend (the pose is the setpoint; no physics), "full" the
SimBackend (rigid-body quadrotor + SE(3) controller). Both run the same Explorer loop below.

Shards: episodes are split into `parts` partitions, k % parts == p, one file per partition,
``DIR/shard-PPP-of-NNN.h5``. `--shard i/n` with `--workers W` gives partitions p = i + n * w
(w < W) of n * W, so one machine with 8 workers and 8 machines with 1 worker write the same
files. Files use the layout of wolf_model.data (written with `write_episode`).

Resumability: an episode group is written, flushed, and then marked with attribute
``complete = True``, and the shard is closed after every episode. On restart, complete episodes
are skipped, groups without the mark are deleted and the file's class counts recomputed; a
shard that no longer opens as HDF5 (killed inside a write) is moved aside to ``*.corrupt`` and
regenerated. A sidecar ``shard-PPP-of-NNN.json`` (replaced atomically) lists the complete
episode ids for progress monitoring without opening the HDF5 file.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wolf_planner.errors import WolfError
from wolf_planner.loop import ExplorationLoop
from wolf_planner.observation import BevConfig, actions_from_poses, rasterize
from wolf_planner.planner import ExplorerConfig
from wolf_planner.planners import PLANNERS
from wolf_planner.stream import SetpointStream
from wolf_sim.lidar import LidarConfig
from wolf_sim.scenes.scene import Scene
from wolf_sim.sensor import sensor_model
from wolf_sim.trajectory_sources import ExplorationPathConfig

MODES = ("fast", "full")
SOURCES = ("mission", "paths")
GENERATOR_VERSION = "wolf-dataset-generate/1"
TERMINATIONS = ("finished", "time_limit", "transitions", "collision", "stuck", "error")


@dataclass(frozen=True)
class DatasetConfig:
    """What episodes a dataset holds; everything here except `episodes` fixes episode k.

    maps: scene names or MJCF paths the episodes draw from (uniformly).
    episodes: total episode count (indices 0..episodes-1 over all shards).
    mode: "fast" (KinematicBackend) or "full" (SimBackend).
    max_time: s of sim time per episode (keep short: the planner runs at ~0.5x real time).
    transitions_per_episode: stop an episode after this many transitions (None: no limit).
    period: s of sim time between recorded transitions (each planning step or 0.5-1 s).
    planners: names from wolf_planner.planners.PLANNERS drawn uniformly (no predictor ones).
    vmax_range: (lo, hi) m/s, vmax drawn uniformly.
    stuck_timeout: s without measured-map growth of stuck_min_growth cells ends the episode.
    control_dt: s, setpoint period of the loop (100 Hz).
    start_clearance: m of clearance a random start keeps to all geometry.
    compression: "gzip" (level 1) or "lzf" for obs.
    source: "mission" (the planner flies the mode's backend, `run_episode`) or "paths"
        (wolf_sim.trajectory_sources: exploration-like poses drawn without the planner, one
        scan each; ~30x cheaper, increments 0-3 m and yaw turns up to +-pi; mode, planners,
        vmax, max_time and period do not apply). Episode length: transitions_per_episode
        (default trajectory_sources.PATH_EPISODE_LENGTH).
    paths: the path source's settings.
    """

    maps: tuple[str, ...] = ("train_00",)
    episodes: int = 1
    mode: str = "fast"
    max_time: float = 200.0  # s
    transitions_per_episode: int | None = None
    period: float = 0.5  # s
    planners: tuple[str, ...] = ("epic", "fuel", "nearest")
    vmax_range: tuple[float, float] = (1.5, 4.0)  # m/s
    seed: int = 0
    stuck_timeout: float = 60.0  # s
    stuck_min_growth: int = 50  # measured-map cells
    control_dt: float = 0.01  # s
    start_clearance: float = 1.0  # m
    compression: str = "gzip"
    lidar: LidarConfig = field(default_factory=LidarConfig)
    bev: BevConfig = field(default_factory=BevConfig)
    explorer: ExplorerConfig = field(default_factory=ExplorerConfig)
    source: str = "mission"
    paths: ExplorationPathConfig = field(default_factory=ExplorationPathConfig)

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise WolfError(f"--source must be one of {', '.join(SOURCES)}, got '{self.source}'")
        if not self.maps:
            raise WolfError("--maps selects no scene")
        if self.episodes < 1:
            raise WolfError(f"--episodes must be >= 1, got {self.episodes}")
        if self.mode not in MODES:
            raise WolfError(f"--mode must be one of {', '.join(MODES)}, got '{self.mode}'")
        if not (math.isfinite(self.max_time) and self.max_time > 0):
            raise WolfError(f"--max-time must be a finite number > 0 s, got {self.max_time}")
        if self.seed < 0:
            raise WolfError(f"--seed must be >= 0, got {self.seed}")
        if self.transitions_per_episode is not None and self.transitions_per_episode < 1:
            raise WolfError(
                f"--transitions-per-episode must be >= 1, got {self.transitions_per_episode}"
            )
        if not (math.isfinite(self.period) and self.period > 0):
            raise WolfError(f"--period must be a finite number > 0 s, got {self.period}")
        if not self.planners:
            raise WolfError("--planners selects no planner")
        for name in self.planners:
            if name not in PLANNERS:
                raise WolfError(f"unknown planner '{name}' (choose from {', '.join(PLANNERS)})")
            if PLANNERS[name].needs_predictor:
                raise WolfError(f"planner '{name}' needs a world model; not for datasets")
        lo, hi = self.vmax_range
        if not (math.isfinite(hi) and 0 < lo <= hi):
            raise WolfError(f"--vmax-range must be 0 < lo <= hi m/s, got {lo},{hi}")
        if self.compression not in ("gzip", "lzf"):
            raise WolfError(f"compression must be gzip or lzf, got '{self.compression}'")

    def identity(self) -> str:
        """JSON of every field that determines episode content (all but `episodes`)."""
        d = dataclasses.asdict(self)
        d.pop("episodes")
        return json.dumps({"version": GENERATOR_VERSION, **d}, sort_keys=True, default=_json)


def _json(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def resolve_maps(text: str) -> tuple[str, ...]:
    """'train' / 'eval' (a scene set) or a comma list of scene names and MJCF paths."""
    from wolf_sim.scenes import REGISTRY, SCENE_SETS

    if text in SCENE_SETS:
        return tuple(SCENE_SETS[text])
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise WolfError("--maps is empty (use 'train' or a comma list of scene names)")
    for n in names:
        if n in REGISTRY:
            continue
        p = Path(n)
        if p.suffix.lower() == ".xml" and p.is_file():
            continue
        raise WolfError(f"unknown scene '{n}' in --maps (see `wolf scene list`, or an .xml path)")
    return names


# ----------------------------------------------------------------------------- episode specs
@dataclass(frozen=True)
class EpisodeSpec:
    """Episode k of a dataset: map, planner, vmax (m/s), seed, start (x, y, z, yaw)."""

    index: int
    scene: str
    planner: str
    vmax: float
    seed: int
    start: tuple[float, float, float, float]

    @property
    def episode_id(self) -> str:
        """Group name in the shard (zero-padded global index, unique over all shards)."""
        return f"{self.index:06d}"


class SceneCache:
    """Scenes and their compiled models by name, built once per process."""

    def __init__(self) -> None:
        self._scenes: dict[str, Scene] = {}
        self._models: dict[str, object] = {}

    def scene(self, name: str) -> Scene:
        if name not in self._scenes:
            from wolf_sim.scenes import load_scene

            self._scenes[name] = load_scene(name)
        return self._scenes[name]

    def model(self, name: str):
        """MjModel of the scene with the drone attached (drone geoms in group 3)."""
        if name not in self._models:
            from wolf_sim.world import compose_model

            self._models[name] = compose_model(self.scene(name))
        return self._models[name]


def random_start(
    scene: Scene, model, rng: np.random.Generator, clearance: float = 1.0, tries: int = 64
) -> np.ndarray:
    """(4,) random collision-free start x, y, z (m), yaw (rad) in the scene's free space.

    Candidates are cells of the flood fill at the scene start's height (so the start is in the
    region the drone can reach from the registered start, not in a sealed pocket), inside the
    box by `clearance`, each checked with `points_clear` (>= clearance m to all geometry).
    Falls back to the scene's own start if `tries` candidates fail.
    """
    import mujoco

    from wolf_sim.scenes.free_space import points_clear, reachable_slice

    z = float(scene.start[2])
    reach, _, origin = reachable_slice(model, scene.start[:3], scene.box_min, scene.box_max)
    res = 0.2  # reachable_slice's default cell, m
    ij = np.argwhere(reach)
    xy = origin + (ij + 0.5) * res
    inside = np.all(
        (xy > scene.box_min[:2] + clearance) & (xy < scene.box_max[:2] - clearance), axis=1
    )
    xy = xy[inside]
    yaw = float(rng.uniform(-np.pi, np.pi))
    if len(xy):
        data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)
        picks = rng.choice(len(xy), size=min(tries, len(xy)), replace=False)
        for i in picks:
            p = np.array([xy[i, 0], xy[i, 1], z])
            if points_clear(model, data, p[None], clearance)[0]:
                return np.array([*p, yaw])
    return np.asarray(scene.start, dtype=float).copy()


def episode_spec(config: DatasetConfig, k: int, cache: SceneCache) -> EpisodeSpec:
    """Episode k's settings, drawn from default_rng((config.seed, k)) (deterministic)."""
    rng = np.random.default_rng([int(config.seed), int(k)])
    scene = config.maps[int(rng.integers(len(config.maps)))]
    planner = config.planners[int(rng.integers(len(config.planners)))]
    vmax = float(rng.uniform(*config.vmax_range))
    seed = int(rng.integers(0, 2**31 - 1))
    start = random_start(
        cache.scene(scene), cache.model(scene), rng, clearance=config.start_clearance
    )
    return EpisodeSpec(k, scene, planner, round(vmax, 4), seed, tuple(float(v) for v in start))


# ----------------------------------------------------------------------------- one episode
@dataclass
class EpisodeResult:
    """Recorded transitions of one episode.

    obs (T, 96, 96) uint8, pose (T, 4) float64 (x, y, z, yaw; m, rad, world ENU),
    action (T, 4) float32 (dataset convention), attrs for the HDF5 group, wall_s.
    """

    spec: EpisodeSpec
    obs: np.ndarray
    pose: np.ndarray
    action: np.ndarray
    attrs: dict
    wall_s: float

    @property
    def transitions(self) -> int:
        return int(self.obs.shape[0])


def make_backend(mode: str, scene: Scene, lidar: LidarConfig, seed: int):
    """A Backend for the mode: KinematicBackend ("fast") or SimBackend ("full")."""
    if mode == "fast":
        from wolf_sim.kinematic import KinematicBackend, KinematicConfig

        return KinematicBackend(scene, KinematicConfig(lidar=lidar), seed=seed)
    if mode == "full":
        from wolf_sim.backend import SimBackend, SimConfig

        return SimBackend(scene, SimConfig(lidar=lidar), seed=seed)
    raise WolfError(f"unknown mode '{mode}' (choose from {', '.join(MODES)})")


def run_episode(
    config: DatasetConfig,
    spec: EpisodeSpec,
    cache: SceneCache,
    abort: Callable[[], None] | None = None,
) -> EpisodeResult:
    """Fly one episode with the planner on the mode's backend and record its transitions.

    The shared `ExplorationLoop` (as in wolf_sim.mission._fly: a tick per control_dt, new
    scans passed on, termination on finish / collision / time limit / stuck / planner error)
    plus the recording; it uses only the Backend protocol. `abort` is called once per scan
    (it may raise to stop, e.g. when the parent process died).
    """
    wall0 = time.perf_counter()
    scene = dataclasses.replace(cache.scene(spec.scene), start=np.asarray(spec.start))
    backend = make_backend(config.mode, scene, config.lidar, spec.seed)
    explorer_cfg = dataclasses.replace(
        config.explorer,
        vmax=spec.vmax,
        control_dt=config.control_dt,
        sensor=sensor_model(config.lidar),
    )
    explorer = SetpointStream(
        scene.box_min,
        scene.box_max,
        spec.planner,
        explorer_cfg,
        rng=np.random.default_rng(spec.seed),
    )
    loop = ExplorationLoop(explorer, config.stuck_timeout, config.stuck_min_growth)
    obs: list[np.ndarray] = []
    poses: list[list[float]] = []
    next_record = 0.0
    termination, reason = "time_limit", ""
    limit = config.transitions_per_episode
    while True:
        now = backend.time()
        if backend.collided():
            termination, reason = "collision", f"contact at t={now:.2f} s"
            break
        if now >= config.max_time:
            break
        state = backend.state()
        scan = loop.new_scan(backend)
        if scan is not None:
            if abort is not None:
                abort()
            if scan.time + 1e-9 >= next_record:
                while next_record <= scan.time + 1e-9:
                    next_record += config.period
                obs.append(rasterize(scan, state.position, config.bev))
                poses.append([*state.position, state.yaw])
                if limit is not None and len(obs) >= limit:
                    termination = "transitions"
                    break
        setpoint = loop.tick(now, state, scan)
        if setpoint is None:  # finished, or a planner bug: keep what was recorded, say why
            termination, reason = loop.termination, loop.reason.partition("\n")[0]
            break
        backend.send_setpoint(setpoint)
        if loop.done:  # stuck
            termination, reason = loop.termination, loop.reason
            break
        backend.spin(config.control_dt)
    if not obs:  # ended before the first scan (collision at the start): record the start pose
        backend_scan = backend.latest_scan()
        state = backend.state()
        grid = (
            rasterize(backend_scan, state.position, config.bev)
            if backend_scan is not None
            else np.zeros((config.bev.size, config.bev.size), np.uint8)
        )
        obs.append(grid)
        poses.append([*state.position, state.yaw])
    pose = np.asarray(poses, dtype=np.float64)
    attrs = {
        "scene": scene.name,
        "scene_source": spec.scene,
        "seed": spec.seed,
        "planner": spec.planner,
        "vmax": spec.vmax,
        "mode": config.mode,
        "episode_index": spec.index,
        "start": np.asarray(spec.start, dtype=np.float64),
        "period": config.period,
        "termination": termination,
        "termination_reason": reason,
        "sim_time": round(float(backend.time()), 4),
        "cell_size": config.bev.cell,
        "extent": config.bev.extent,
    }
    return EpisodeResult(
        spec=spec,
        obs=np.stack(obs).astype(np.uint8),
        pose=pose,
        action=actions_from_poses(pose),
        attrs=attrs,
        wall_s=time.perf_counter() - wall0,
    )


# ----------------------------------------------------------------------------- shards
def shard_name(part: int, parts: int) -> str:
    """File stem of partition `part` of `parts` (zero-padded to 3 digits)."""
    return f"shard-{part:03d}-of-{parts:03d}"


def partition_episodes(episodes: int, part: int, parts: int) -> list[int]:
    """Episode indices k < episodes with k % parts == part."""
    return list(range(part, episodes, parts))


def parse_shard(text: str) -> tuple[int, int]:
    """'i/n' -> (i, n) with 0 <= i < n."""
    try:
        i_text, n_text = text.split("/")
        i, n = int(i_text), int(n_text)
    except ValueError:
        raise WolfError(f"--shard must be i/n (e.g. 0/4), got '{text}'") from None
    if not 0 <= i < n:
        raise WolfError(f"--shard i/n needs 0 <= i < n, got '{text}'")
    return i, n


def _file_scene_label(maps: Sequence[str]) -> str:
    """File-level 'scene' attr: the map's name for a one-map dataset, else 'mixed' (per-episode
    groups carry their own scene)."""
    return Path(maps[0]).stem if len(maps) == 1 else "mixed"


def _write_progress(path: Path, complete: Sequence[str], transitions: int, assigned: int) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(
        json.dumps(
            {
                "complete": sorted(complete),
                "transitions": int(transitions),
                "assigned": int(assigned),
            }
        )
    )
    os.replace(tmp, path)


def _check_and_stamp(f, path: Path, config: DatasetConfig, part: int, parts: int) -> None:
    """Refuse a shard made by other settings or another tool; write the generator attrs."""
    identity = config.identity()
    stored = f.attrs.get("generator_config")
    if stored is None and len(f.keys()) + len(f.attrs.keys()) > 0:
        raise WolfError(f"{path} exists and is not a `wolf dataset generate` shard")
    if stored is not None and str(stored) != identity:
        raise WolfError(
            f"{path} was generated with other settings (maps, mode, seed, times, planners, "
            "sensor); use the same options or another --out"
        )
    if stored is None:
        f.attrs["generator_config"] = identity
        f.attrs["generator"] = GENERATOR_VERSION
        f.attrs["mode"] = config.mode
        f.attrs["maps"] = ",".join(config.maps)
        f.attrs["partition"] = f"{part}/{parts}"
        f.attrs["period"] = config.period


def prepare_shard(path: Path, config: DatasetConfig, part: int, parts: int) -> dict[str, int]:
    """Make an existing shard ready for resuming; return {episode id: length} of its complete
    episodes (empty if the file does not exist yet: it is created with the first episode).

    Deletes incomplete episode groups and recomputes the class counts; moves an unreadable
    file aside. Raises WolfError if the file was made with other settings or by another tool.
    """
    import h5py

    if not path.exists():
        return {}
    try:
        f = h5py.File(path, "a")
    except OSError:
        aside = path.with_suffix(f".corrupt-{int(time.time())}")
        os.replace(path, aside)
        print(
            f"wolf dataset: {path.name} was unreadable (killed mid-write?); moved to {aside.name}",
            file=sys.stderr,
        )
        return {}
    with f:
        _check_and_stamp(f, path, config, part, parts)
        eps = f.require_group("episodes")
        complete: dict[str, int] = {}
        for name in list(eps.keys()):
            g = eps[name]
            if bool(g.attrs.get("complete", False)):
                complete[name] = int(g.attrs["length"])
            else:
                del eps[name]
        if "format" in f.attrs:
            counts = np.zeros(3, dtype=np.int64)
            for name in complete:
                counts += np.asarray(eps[name].attrs["class_counts"], dtype=np.int64)
            f.attrs["class_counts"] = counts
            f.attrs["class_frequencies"] = counts / max(int(counts.sum()), 1)
        f.flush()
    return complete


def append_episode(
    path: Path, result: EpisodeResult, config: DatasetConfig, part: int = 0, parts: int = 1
) -> None:
    """Write one episode with wolf_model.data.write_episode, flush, then mark it complete."""
    import h5py

    from wolf_model.data import write_episode

    with h5py.File(path, "a") as f:
        _check_and_stamp(f, path, config, part, parts)
        write_episode(
            f,
            result.spec.episode_id,
            result.obs,
            result.action,
            result.pose,
            attrs=result.attrs,
            compression=config.compression,
        )
        f.attrs["scene"] = _file_scene_label(config.maps)
        f.flush()
        f["episodes"][result.spec.episode_id].attrs["complete"] = True
        f.flush()


Report = Callable[[str, int, int], None]  # (event, part, value)


def generate_partition(
    config: DatasetConfig,
    out_dir: Path,
    part: int,
    parts: int,
    report: Report | None = None,
    abort: Callable[[], None] | None = None,
) -> dict:
    """Generate (or finish) one shard file; returns counts and timings.

    report(event, part, value): "skipped" (episodes already complete), "skipped_transitions",
    "todo" (episodes to run), "episode" (transitions of a finished episode).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = shard_name(part, parts)
    path = out_dir / f"{stem}.h5"
    progress_path = out_dir / f"{stem}.json"
    ks = partition_episodes(config.episodes, part, parts)
    complete = prepare_shard(path, config, part, parts)
    todo = [k for k in ks if f"{k:06d}" not in complete]
    transitions = int(sum(complete.values()))
    _write_progress(progress_path, list(complete), transitions, len(ks))
    if report is not None:
        report("skipped", part, len(ks) - len(todo))
        report("skipped_transitions", part, transitions)
        report("todo", part, len(todo))
    cache = SceneCache()
    new_transitions, wall = 0, 0.0
    for k in todo:
        spec = episode_spec(config, k, cache)
        if config.source == "paths":
            from wolf_sim.trajectory_sources import run_path_episode

            result = run_path_episode(config, spec, cache, abort=abort)
        else:
            result = run_episode(config, spec, cache, abort=abort)
        if result.attrs["termination"] == "error":
            print(
                f"wolf dataset: episode {spec.episode_id} ({spec.planner} on {spec.scene}) ended "
                f"by a planner error at t={result.attrs['sim_time']:.2f} s: "
                f"{result.attrs['termination_reason']}",
                file=sys.stderr,
            )
        append_episode(path, result, config, part, parts)
        complete[spec.episode_id] = result.transitions
        transitions += result.transitions
        new_transitions += result.transitions
        wall += result.wall_s
        _write_progress(progress_path, list(complete), transitions, len(ks))
        if report is not None:
            report("episode", part, result.transitions)
    return {
        "path": str(path),
        "episodes": len(complete),
        "transitions": transitions,
        "new_episodes": len(todo),
        "new_transitions": new_transitions,
        "episode_wall_s": wall,
    }


def _worker(config, out_dir, part, parts, queue, parent_pid) -> None:
    """Process entry point (spawn): one shard; events and errors go to the parent's queue."""

    def report(event: str, p: int, value: int) -> None:
        queue.put((event, p, value))

    def abort() -> None:
        if os.getppid() != parent_pid:  # parent killed: stop now instead of running on as an
            os._exit(3)  # orphan (no shard is open between episodes, so nothing is left half)

    try:
        summary = generate_partition(config, out_dir, part, parts, report, abort)
        queue.put(("done", part, json.dumps(summary)))
    except BaseException as exc:  # report everything, then exit nonzero
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        queue.put(("error", part, f"{type(exc).__name__}: {msg}"))
        raise SystemExit(1) from None


# files `generate` writes into its folder (shards, their progress, unreadable shards moved aside)
OWN_FILES = re.compile(r"shard-\d+-of-\d+(\.h5|\.json|\.json\.tmp|\.corrupt-\d+)")


def check_out_dir(out_dir: Path, parts: int, overwrite: bool = False) -> None:
    """Refuse a directory holding shards of a different partition count (no duplicates), or
    anything but this generator's files (unless `overwrite`: then it is emptied first)."""
    import shutil

    out = Path(out_dir)
    if overwrite and any(out.iterdir()):
        shutil.rmtree(out)
        out.mkdir(parents=True)
        return
    for p in out.glob("shard-*-of-*.h5"):
        try:
            n = int(p.stem.rsplit("-of-", 1)[1])
        except (IndexError, ValueError):
            continue
        if n != parts:
            raise WolfError(
                f"{out_dir} holds shards of {n} partitions ({p.name}) but this run makes {parts} "
                "(--shard n x --workers); rerun with the same --shard/--workers or another --out"
            )
    foreign = sorted(p.name for p in out.iterdir() if not OWN_FILES.fullmatch(p.name))
    if foreign:
        raise WolfError(
            f"--out {out} holds files that are not dataset shards ({foreign[0]}"
            f"{', ...' if len(foreign) > 1 else ''}); choose another folder or pass --overwrite"
        )


def generate(
    config: DatasetConfig,
    out_dir: str | os.PathLike,
    shard: tuple[int, int] = (0, 1),
    workers: int = 1,
    progress: bool = True,
    overwrite: bool = False,
) -> dict:
    """Generate this machine's shard(s) of the dataset (resuming what exists); return a summary.

    shard (i, n): this machine's share, episodes k % n == i; workers W: processes, each writing
    partition i + n * w of n * W. W = 1 runs in this process.
    """
    from tqdm import tqdm

    i, n = shard
    if not 0 <= i < n:
        raise WolfError(f"--shard i/n needs 0 <= i < n, got {i}/{n}")
    if workers < 1:
        raise WolfError(f"--workers must be >= 1, got {workers}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise WolfError(f"--out {out} is a file, expected a directory")
    out.mkdir(parents=True, exist_ok=True)
    parts = n * workers
    check_out_dir(out, parts, overwrite)
    my_parts = [i + n * w for w in range(workers)]
    total = sum(len(partition_episodes(config.episodes, p, parts)) for p in my_parts)
    bar = tqdm(total=total, unit="ep", disable=not progress, dynamic_ncols=True, desc="episodes")
    counts = {"transitions": 0, "new_transitions": 0, "new_episodes": 0}

    def on_event(event: str, part: int, value) -> None:
        done = 0
        if event == "skipped":
            done = int(value)
        elif event == "skipped_transitions":
            counts["transitions"] += int(value)
        elif event == "episode":
            counts["transitions"] += int(value)
            counts["new_transitions"] += int(value)
            counts["new_episodes"] += 1
            done = 1
        bar.set_postfix_str(f"{counts['transitions']} transitions", refresh=False)
        bar.update(done)

    wall0 = time.perf_counter()
    try:
        if workers == 1:
            generate_partition(config, out, my_parts[0], parts, on_event)
        else:
            _run_workers(config, out, my_parts, parts, on_event)
    finally:
        bar.close()
    wall = time.perf_counter() - wall0
    return {
        "out": str(out),
        "partitions": [shard_name(p, parts) for p in my_parts],
        "episodes": total,
        "transitions": counts["transitions"],
        "new_episodes": counts["new_episodes"],
        "new_transitions": counts["new_transitions"],
        "wall_s": wall,
        "transitions_per_s": counts["new_transitions"] / wall if wall > 0 else 0.0,
    }


def _run_workers(config, out, my_parts, parts, on_event) -> None:
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    procs = {
        p: ctx.Process(
            target=_worker, args=(config, out, p, parts, q, os.getpid()), name=shard_name(p, parts)
        )
        for p in my_parts
    }
    for proc in procs.values():
        proc.start()
    done: set[int] = set()
    errors: list[str] = []
    try:
        while len(done) < len(procs):
            try:
                event, part, value = q.get(timeout=0.5)
            except queue_mod.Empty:
                for p, proc in procs.items():
                    if p not in done and not proc.is_alive():
                        done.add(p)
                        if proc.exitcode != 0 and not errors:
                            errors.append(f"{proc.name}: worker exited with {proc.exitcode}")
                continue
            if event == "done":
                done.add(part)
            elif event == "error":
                done.add(part)
                errors.append(f"{shard_name(part, parts)}: {value}")
            else:
                on_event(event, part, value)
    finally:
        for proc in procs.values():
            if proc.is_alive() and errors:
                proc.terminate()
            proc.join(timeout=5.0)
    if errors:
        raise WolfError("; ".join(errors))


# ----------------------------------------------------------------------------- inspection
def _complete_groups(f) -> tuple[list, int]:
    """Episode groups to count: all, except unmarked ones in generator shards (in progress)."""
    generated = "generator_config" in f.attrs
    out, incomplete = [], 0
    for name, g in f["episodes"].items():
        if generated and not bool(g.attrs.get("complete", False)):
            incomplete += 1
            continue
        out.append((name, g))
    return out, incomplete


def inspect_dataset(path: str | os.PathLike) -> dict:
    """Counts, class frequencies and action statistics of a dataset file or directory.

    Raises WolfError (one line) for a missing path, a non-HDF5 file or a foreign layout.
    Action statistics skip each episode's last row (zeros by convention).
    """
    import h5py

    from wolf_model.data import find_dataset_files, validate_dataset_file
    from wolf_model.errors import ModelError

    try:
        files = find_dataset_files(path)
        for p in files:
            validate_dataset_file(p)
    except ModelError as exc:
        raise WolfError(str(exc).splitlines()[0]) from None
    per_scene: dict[str, list[int]] = {}
    per_planner: dict[str, list[int]] = {}
    per_mode: dict[str, list[int]] = {}
    terminations: dict[str, int] = {}
    counts = np.zeros(3, dtype=np.int64)
    actions, lengths = [], []
    episodes = transitions = incomplete = 0
    for p in files:
        with h5py.File(p, "r") as f:
            groups, n_inc = _complete_groups(f)
            incomplete += n_inc
            for _, g in groups:
                t = int(g["obs"].shape[0])
                episodes += 1
                transitions += t
                lengths.append(t)
                for table, key in (
                    (per_scene, "scene"),
                    (per_planner, "planner"),
                    (per_mode, "mode"),
                ):
                    k = str(g.attrs.get(key, f.attrs.get(key, "unknown")))
                    row = table.setdefault(k, [0, 0])
                    row[0] += 1
                    row[1] += t
                term = str(g.attrs.get("termination", "unknown"))
                terminations[term] = terminations.get(term, 0) + 1
                counts += np.asarray(
                    g.attrs.get("class_counts", np.bincount(g["obs"][()].ravel(), minlength=3)),
                    dtype=np.int64,
                )
                if t > 1:
                    actions.append(np.asarray(g["action"][: t - 1], dtype=np.float64))
    a = np.concatenate(actions) if actions else np.zeros((0, 4))
    dp = np.linalg.norm(a[:, :3], axis=1)
    names = ("dx", "dy", "dz", "dyaw")
    stats = {}
    if len(a):
        for j, nm in enumerate(names):
            col = a[:, j]
            stats[nm] = {
                "mean": float(col.mean()),
                "std": float(col.std()),
                "min": float(col.min()),
                "max": float(col.max()),
            }
    pct = (5, 25, 50, 75, 95, 99, 100)
    return {
        "files": [str(p) for p in files],
        "episodes": episodes,
        "incomplete_episodes": incomplete,
        "transitions": transitions,
        "episode_length": {
            "min": int(min(lengths)) if lengths else 0,
            "mean": float(np.mean(lengths)) if lengths else 0.0,
            "max": int(max(lengths)) if lengths else 0,
        },
        "per_scene": per_scene,
        "per_planner": per_planner,
        "per_mode": per_mode,
        "terminations": terminations,
        "class_counts": counts.tolist(),
        "class_frequencies": (counts / max(int(counts.sum()), 1)).tolist(),
        "action_stats": stats,
        "dp_percentiles": {f"p{q}": float(np.percentile(dp, q)) for q in pct} if len(dp) else {},
        "dp_fraction_le_3m": float(np.mean(dp <= 3.0)) if len(dp) else 0.0,
        "dp_histogram": _histogram(dp, DP_EDGES),
        "dyaw_histogram": _histogram(np.abs(a[:, 3]), DYAW_EDGES),
        "bytes": int(sum(Path(p).stat().st_size for p in files)),
    }


DP_EDGES = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, np.inf)  # m, increment histogram bins
DYAW_EDGES = (0.0, 0.1, 0.3, 0.75, 1.5, 2.25, np.pi + 1e-6)  # rad


def _histogram(values: np.ndarray, edges) -> list[dict]:
    """[{"lo", "hi", "count"}] of values over the bins [edges[i], edges[i + 1])."""
    counts, _ = np.histogram(values, bins=np.asarray(edges, dtype=np.float64))
    return [
        {"lo": float(lo), "hi": float(hi), "count": int(c)}
        for lo, hi, c in zip(edges[:-1], edges[1:], counts)
    ]


def sample_frames(path: str | os.PathLike, n: int = 16) -> list[tuple[str, int, np.ndarray]]:
    """Up to n (label, t, obs (96, 96)) frames spread evenly over all transitions."""
    import h5py

    from wolf_model.data import find_dataset_files

    index = []
    files = find_dataset_files(path)
    for fi, p in enumerate(files):
        with h5py.File(p, "r") as f:
            groups, _ = _complete_groups(f)
            for name, g in groups:
                index += [(fi, name, t) for t in range(int(g["obs"].shape[0]))]
    if not index:
        return []
    picks = np.unique(np.linspace(0, len(index) - 1, min(n, len(index))).round().astype(int))
    out = []
    for k in picks:
        fi, name, t = index[k]
        with h5py.File(files[fi], "r") as f:
            g = f["episodes"][name]
            label = f"{g.attrs.get('scene', f.attrs.get('scene', '?'))} ep {name}"
            out.append((label, t, np.asarray(g["obs"][t])))
    return out


def write_inspection_figures(path: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """samples.png (grid of obs frames: unknown grey, free white, occupied black; east right,
    north up) and actions.png (histograms of dx, dy, dz, dyaw and |dp|). Returns the paths."""
    import h5py
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from wolf_model.data import find_dataset_files

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise WolfError(f"--out {out} is a file, expected a directory")
    out.mkdir(parents=True, exist_ok=True)
    written = []
    frames = sample_frames(path)
    cmap = ListedColormap([(0.6, 0.6, 0.6), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)])
    cols = 4
    rows = max(1, int(np.ceil(len(frames) / cols)))
    fig, axes = plt.subplots(rows, cols, figsize=(3 * cols, 3.2 * rows), dpi=100, squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (label, t, grid) in zip(axes.ravel(), frames):
        ax.imshow(grid.T, origin="lower", cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
        ax.set_title(f"{label} t={t}", fontsize=8)
    fig.suptitle("obs frames: grey unknown, white free, black occupied")
    fig.tight_layout()
    p = out / "samples.png"
    fig.savefig(p)
    plt.close(fig)
    written.append(p)

    acts = []
    for f_path in find_dataset_files(path):
        with h5py.File(f_path, "r") as f:
            groups, _ = _complete_groups(f)
            for _, g in groups:
                t = int(g["obs"].shape[0])
                if t > 1:
                    acts.append(np.asarray(g["action"][: t - 1], dtype=np.float64))
    a = np.concatenate(acts) if acts else np.zeros((0, 4))
    fig, axes = plt.subplots(1, 5, figsize=(16, 3), dpi=100)
    labels = ("dx [m]", "dy [m]", "dz [m]", "dyaw [rad]", "|dp| [m]")
    columns = [a[:, 0], a[:, 1], a[:, 2], a[:, 3], np.linalg.norm(a[:, :3], axis=1)]
    for ax, col, lab in zip(axes, columns, labels):
        ax.hist(col, bins=50, color="tab:blue")
        ax.set_xlabel(lab)
        ax.grid(alpha=0.3)
    axes[4].axvline(3.0, color="tab:red", lw=1, label="d_max 3 m")
    axes[4].legend(fontsize=7)
    fig.suptitle(f"action increments ({len(a)} transitions)")
    fig.tight_layout()
    p = out / "actions.png"
    fig.savefig(p)
    plt.close(fig)
    written.append(p)
    return written
