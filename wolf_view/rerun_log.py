"""Stream a mission into Rerun: measured map, scan, frontiers, viewpoints, tour, trajectory, pose.

Entity paths (world ENU, m; timeline `time`, s of backend time):

- `world/box`: the exploration box (static);
- `world/map/occupied/<k>`: occupied cells of the measured map (points one voxel wide, coloured
  by height); part k holds the cells that became occupied in the k-th `map_period`;
- `world/scan`: the newest LiDAR returns (decimated), every `scan_period`;
- `world/frontiers/measured`, `world/frontiers/predictive`: frontier cells (orange, magenta);
- `world/viewpoints/measured`, `world/viewpoints/predictive`: candidate poses as arrows;
- `world/tour`: the solved visiting order from the vehicle; `world/goal`: the chosen viewpoint;
- `world/trajectory`: the planned trajectory being flown; `world/path`: the flown path;
- `world/drone`: the vehicle's pose (a transform with a body box below it);
- `stats/<name>`: scalars (known cells; coverage in simulation).

Everything is logged at reduced rates (`ViewConfig`) so a recording stays small and the
mission's time overhead stays within a few percent (measured in docs/RESULTS.md).
"""

from __future__ import annotations

import dataclasses
import datetime
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wolf_planner.cells import OCCUPIED
from wolf_planner.cycle import ACTION_BRAKE, ACTION_FOLLOW
from wolf_planner.errors import WolfError
from wolf_planner.types import Scan, VehicleState

MEASURED_FRONTIER = (255, 140, 0)
PREDICTIVE_FRONTIER = (220, 40, 220)
MEASURED_VIEWPOINT = (40, 200, 80)
PREDICTIVE_VIEWPOINT = (150, 80, 255)
TOUR = (255, 220, 0)
TRAJECTORY = (0, 200, 255)
PATH = (230, 230, 230)
SCAN = (255, 60, 60)


@dataclass(frozen=True)
class ViewConfig:
    """Where a recording goes and how often each thing is logged (s of backend time).

    path: the .rrd file to save (None: none); spawn: also stream to a Rerun viewer it starts.
    """

    path: str | None = None
    spawn: bool = False
    map_period: float = 1.0  # newly occupied voxels, the flown path, scalars
    scan_period: float = 0.5
    scan_max_points: int = 3000
    pose_period: float = 0.2
    plan_period: float = 1.0  # planner views (frontiers, viewpoints, tour) asked for this often
    frontier_max_points: int = 3000
    trajectory_samples: int = 60
    flush_period: float = 1.0  # s of wall time Rerun batches messages before writing them


def require_rerun():
    """The rerun module, or a one-line WolfError naming the extra to install."""
    try:
        import rerun
    except ImportError:
        raise WolfError("--rerun needs the 'rerun' extra (pip install -e \".[rerun]\")") from None
    return rerun


def open_recording(name: str, config: ViewConfig):
    """A Rerun recording stream saving to `config.path` and/or streaming to a spawned viewer."""
    rr = require_rerun()
    if config.path is None and not config.spawn:
        raise WolfError("a Rerun recording needs a file or a viewer")
    # batch a second of messages into each chunk: half the logging CPU of the default (0.2 s,
    # measured in docs/RESULTS.md, "Rerun recording overhead"), and a second is live enough here
    batcher = rr.ChunkBatcherConfig(
        flush_tick=datetime.timedelta(seconds=config.flush_period),
        flush_num_bytes=32 * 2**20,
        flush_num_rows=2**20,
    )
    rec = rr.RecordingStream(f"wolf_{name}", batcher_config=batcher)
    sinks = []
    if config.spawn:
        rec.spawn(connect=False)
        sinks.append(rr.GrpcSink())
    if config.path is not None:
        Path(config.path).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(config.path)))
    rec.set_sinks(*sinks)
    return rec


def _thin(points: np.ndarray, cap: int) -> np.ndarray:
    """Every k-th point so that at most about `cap` remain (a view, not a measurement)."""
    return points if len(points) <= cap else points[:: int(np.ceil(len(points) / cap))]


def _height_colors(z: np.ndarray, z0: float, z1: float) -> np.ndarray:
    """(N, 3) uint8 colours from blue (z0) to yellow (z1): the map's heights at a glance."""
    t = np.clip((z - z0) / max(z1 - z0, 1e-6), 0.0, 1.0)[:, None]
    low, high = np.array([40, 70, 200]), np.array([250, 230, 60])
    return (low + t * (high - low)).astype(np.uint8)


class MissionView:
    """Logs one mission or flight; call `update` after each loop tick, `close` at the end.

    box_min, box_max: the exploration box; name: the recording's name (the run).
    """

    def __init__(self, config: ViewConfig, name: str, box_min, box_max) -> None:
        self.config = config
        self.rr = require_rerun()
        self.rec = open_recording(name, config)
        self.box_min = np.asarray(box_min, dtype=float)
        self.box_max = np.asarray(box_max, dtype=float)
        self._next = {"map": -np.inf, "scan": -np.inf, "pose": -np.inf}
        self._path: list[np.ndarray] = []
        self._reply = None
        self._logged: np.ndarray | None = None  # map cells already logged as occupied
        self._map_parts = 0
        rr = self.rr
        self.rec.log(
            "world/box",
            rr.Boxes3D(mins=[self.box_min], sizes=[self.box_max - self.box_min],
                       colors=[(200, 200, 200)]),
            static=True,
        )  # fmt: skip
        self.rec.log(
            "world/drone/body",
            rr.Boxes3D(half_sizes=[(0.25, 0.25, 0.06)], colors=[(255, 80, 80)], fill_mode="solid"),
            static=True,
        )

    def attach(self, stream) -> None:
        """Ask `stream` (a `SetpointStream`) for planner views every `plan_period` s."""
        stream.view_period = self.config.plan_period

    def _due(self, key: str, now: float, period: float) -> bool:
        if now < self._next[key]:
            return False
        self._next[key] = now + period
        return True

    def update(self, now: float, state: VehicleState, scan: Scan | None, stream) -> None:
        """Log what is due at backend time `now` (s): pose, scan, map, the newest plan. Most
        ticks log nothing and cost a few comparisons."""
        cfg, rr, rec = self.config, self.rr, self.rec
        if stream.view_period is None:  # a stream made after attach (a flight's restart)
            self.attach(stream)
        pose = self._due("pose", now, cfg.pose_period)
        scan_due = scan is not None and self._due("scan", now, cfg.scan_period)
        reply = stream.last_reply
        new_reply = reply is not None and reply is not self._reply
        map_due = self._due("map", now, cfg.map_period)
        if not (pose or scan_due or new_reply or map_due):
            return
        rec.set_time("time", duration=now)
        if pose:
            q = np.asarray(state.quaternion, dtype=float)  # wxyz
            rec.log(
                "world/drone",
                rr.Transform3D(translation=state.position, quaternion=[q[1], q[2], q[3], q[0]]),
            )
            self._path.append(np.asarray(state.position, dtype=np.float32).copy())
        if scan_due:
            pts = _thin(scan.points_world, cfg.scan_max_points)
            rec.log("world/scan", rr.Points3D(pts, colors=[SCAN], radii=[0.03]))
        if new_reply:
            self._reply = reply
            self._log_reply(reply)
        if map_due:
            self._log_map(stream.map)
            if len(self._path) > 1:
                rec.log("world/path", rr.LineStrips3D([np.array(self._path)], colors=[PATH]))
            rec.log("stats/known_cells", rr.Scalars([float(stream.known_cells)]))

    def scalar(self, now: float, name: str, value: float) -> None:
        """One scalar at `now` under `stats/<name>` (coverage, speed, ...)."""
        self.rec.set_time("time", duration=now)
        self.rec.log(f"stats/{name}", self.rr.Scalars([float(value)]))

    def _log_map(self, voxel_map) -> None:
        """Log the cells that became OCCUPIED since the last call as one more part under
        `world/map/occupied/` (each cell once: a recording grows with the map, not with
        time); if a logged cell was freed, clear the parts and log the whole map again."""
        occ = voxel_map.state == OCCUPIED
        if self._logged is None or self._logged.shape != occ.shape:
            self._logged = np.zeros_like(occ)
        if np.any(self._logged & ~occ):
            self.rec.log("world/map/occupied", self.rr.Clear(recursive=True))
            self._logged[:] = False
        new = occ & ~self._logged
        idx = np.flatnonzero(new.ravel())
        if idx.size == 0:
            return
        self._logged |= new
        ijk = np.column_stack(np.unravel_index(idx, voxel_map.shape))
        centres = voxel_map.index_to_world(ijk).astype(np.float32)
        colors = _height_colors(centres[:, 2], self.box_min[2], self.box_max[2])
        self.rec.log(
            f"world/map/occupied/{self._map_parts}",
            self.rr.Points3D(centres, colors=colors, radii=[0.5 * voxel_map.resolution]),
        )
        self._map_parts += 1

    def _log_reply(self, reply) -> None:
        rr, rec = self.rr, self.rec
        command = reply.command
        if command.action == ACTION_FOLLOW and command.trajectory is not None:
            traj = command.trajectory  # a new trajectory (a kept one comes as ACTION_KEEP)
            t = np.linspace(0.0, traj.duration, self.config.trajectory_samples)
            rec.log(
                "world/trajectory",
                rr.LineStrips3D([traj.sample(t)[0]], colors=[TRAJECTORY], radii=[0.04]),
            )
        elif command.action == ACTION_BRAKE:
            rec.log("world/trajectory", rr.Clear(recursive=False))
        view = reply.view
        if view is None:
            return
        cap = self.config.frontier_max_points
        rec.log(
            "world/frontiers/measured",
            rr.Points3D(_thin(view.frontier_cells, cap), colors=[MEASURED_FRONTIER], radii=[0.08]),
        )
        rec.log(
            "world/frontiers/predictive",
            rr.Points3D(_thin(view.predictive_cells, cap), colors=[PREDICTIVE_FRONTIER],
                        radii=[0.1]),
        )  # fmt: skip
        for kind, mask, color in (
            ("measured", ~view.predictive, MEASURED_VIEWPOINT),
            ("predictive", view.predictive, PREDICTIVE_VIEWPOINT),
        ):
            vps = view.viewpoints[mask]
            heading = np.column_stack([np.cos(vps[:, 3]), np.sin(vps[:, 3]), np.zeros(len(vps))])
            rec.log(
                f"world/viewpoints/{kind}",
                rr.Arrows3D(origins=vps[:, :3], vectors=0.8 * heading, colors=[color]),
            )
        rec.log("world/tour", rr.LineStrips3D([view.tour], colors=[TOUR], radii=[0.03]))
        if view.goal is not None:
            rec.log("world/goal", rr.Points3D([view.goal], colors=[TOUR], radii=[0.25]))
        else:
            rec.log("world/goal", rr.Clear(recursive=False))

    def close(self) -> None:
        """Flush and close the recording (the .rrd is complete after this)."""
        self.rec.flush()
        self.rec.disconnect()


def open_mission_view(
    view: ViewConfig | None, out_dir, name: str, box_min, box_max, stream
) -> MissionView | None:
    """The run's `MissionView` (None without `view`), attached to `stream`; the recording goes
    to `out_dir/recording.rrd` unless `view.path` says otherwise."""
    if view is None:
        return None
    if view.path is None and out_dir is not None:
        view = dataclasses.replace(view, path=str(Path(out_dir) / "recording.rrd"))
    live = MissionView(view, name, box_min, box_max)
    live.attach(stream)
    return live


class VehicleView:
    """Logs the `wolf sitl` vehicle: the scene's boxes (static), the true pose and the LiDAR's
    returns, from the simulator's side (what `wolf fly` measures is its own recording)."""

    def __init__(self, config: ViewConfig, name: str, boxes: np.ndarray, box_min, box_max):
        """boxes: (K, 10) centre (3), half sizes (3), quaternion wxyz (4) of the scene's boxes."""
        self.config = config
        self.rr = rr = require_rerun()
        self.rec = open_recording(name, config)
        self._next = {"pose": -np.inf, "scan": -np.inf}
        self._path: list[np.ndarray] = []
        b = np.asarray(boxes, dtype=np.float32).reshape(-1, 10)
        self.rec.log(
            "world/scene",
            rr.Boxes3D(centers=b[:, :3], half_sizes=b[:, 3:6], quaternions=b[:, [7, 8, 9, 6]],
                       colors=[(150, 150, 160)]),
            static=True,
        )  # fmt: skip
        lo, hi = np.asarray(box_min, float), np.asarray(box_max, float)
        self.rec.log("world/box", rr.Boxes3D(mins=[lo], sizes=[hi - lo]), static=True)
        self.rec.log(
            "world/drone/body",
            rr.Boxes3D(half_sizes=[(0.25, 0.25, 0.06)], colors=[(255, 80, 80)], fill_mode="solid"),
            static=True,
        )

    def update(self, now: float, position, quaternion, points: np.ndarray | None) -> None:
        """Log the true pose (wxyz quaternion) and, when given, a sweep's world points (N, 3)."""
        cfg, rr, rec = self.config, self.rr, self.rec
        rec.set_time("time", duration=now)
        if now >= self._next["pose"]:
            self._next["pose"] = now + cfg.pose_period
            q = np.asarray(quaternion, dtype=float)
            rec.log(
                "world/drone",
                rr.Transform3D(translation=position, quaternion=[q[1], q[2], q[3], q[0]]),
            )
            self._path.append(np.asarray(position, dtype=np.float32).copy())
            if len(self._path) % 10 == 0:
                rec.log("world/path", rr.LineStrips3D([np.array(self._path)], colors=[PATH]))
        if points is not None and now >= self._next["scan"]:
            self._next["scan"] = now + cfg.scan_period
            pts = _thin(points[np.all(np.isfinite(points), axis=1)], cfg.scan_max_points)
            rec.log("world/scan", rr.Points3D(pts, colors=[SCAN], radii=[0.03]))

    def close(self) -> None:
        """Flush and close the recording."""
        self.rec.flush()
        self.rec.disconnect()


def entity_paths(path: str | Path) -> dict[str, int]:
    """Entity path -> number of logged rows in a .rrd recording (for tests and checks)."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts
