"""The planner side of exploration: scans in, one `PlanCommand` per planning cycle out.

`ExplorationPlanner.run_cycle(CycleRequest)` updates the measured map G_t and observation
quality from the cycle's scans, then frontiers and the navigation graph, samples viewpoints,
orders them with an open ATSP (or picks the cheapest), and for the chosen goal plans an osqp
trajectory inside a safe corridor (`wolf_planner.trajectory`). With a world model (the `wolf`
planner) it also proposes predictive frontiers (Algorithm 1 of the paper, `predictive.py`).

Each cycle plans from the stream's reference one replan period ahead; its command takes effect
at the next cycle's tick (EPIC/FUEL plan from a future state so that planning time does not
stall the stream). The planner owns no setpoint stream (that is `wolf_planner.stream`), so it
can run in its own process (`wolf_planner.runners`); it never sees the simulator.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field

import numpy as np

from wolf_planner.cycle import (
    ACTION_BRAKE,
    ACTION_FOLLOW,
    CycleReply,
    CycleRequest,
    PlanCommand,
    PlanView,
)
from wolf_planner.errors import WolfError
from wolf_planner.frontiers import FrontierCluster, FrontierConfig, FrontierManager
from wolf_planner.graph import GraphConfig, GridAStar, NavigationGraph
from wolf_planner.int_sets import unique_ints
from wolf_planner.observation import BevConfig, action, rasterize
from wolf_planner.planners import PlannerStrategy, planner_strategy
from wolf_planner.predictive import (
    FrontierIdentities,
    PredictiveFrontierConfig,
    PredictiveFrontierGenerator,
    box_window_mask,
    history_unknown_mask,
    measured_frontier_mask,
    new_area_cells,
    poor_mask,
    to_frontier_cluster,
)
from wolf_planner.quality import ObservationQuality, QualityConfig
from wolf_planner.scan_fusion import MapUpdate, ScanFuser
from wolf_planner.sensor import MID360, SensorModel
from wolf_planner.timing import ModuleTimer
from wolf_planner.tour import build_cost_matrix, make_tour_solver
from wolf_planner.trajectory import (
    CorridorConfig,
    MinJerkQP,
    SafeCells,
    SafeCorridor,
    TrajectoryConfig,
)
from wolf_planner.types import Scan, Setpoint, VehicleState, wrap_angle
from wolf_planner.viewpoints import Viewpoint, ViewpointGenerator
from wolf_planner.voxel_map import FREE, UNKNOWN, MapConfig, VoxelMap


@dataclass(frozen=True)
class ExplorerConfig:
    """Exploration loop settings (paper/EPIC defaults: vmax 4 m/s, replan 5 Hz, keep 1.5x)."""

    vmax: float = 4.0  # m/s
    amax: float = 3.0  # m/s^2
    jmax: float = 10.0  # m/s^3
    control_dt: float = 0.01  # s, setpoint period (100 Hz)
    # s (5 Hz, EPIC); each cycle plans from the reference this far ahead, where its command
    # takes over (the next cycle's tick)
    replan_period: float = 0.2
    goal_keep_ratio: float = 1.5  # keep the current goal unless its cost grows by more than this
    # m: a candidate this close to the goal stands for it in the hysteresis, as does one whose
    # cluster shares frontier cells with the goal's: a frontier that is re-clustered after a
    # scan gets new ids and resampled viewpoints, and matching ids only made the goal switch
    # every 0.85 s on garage (480 goals in 408 s, 40 % of the switches shorter than 1.5 m)
    goal_match_radius: float = 1.5
    goal_reached_radius: float = 0.6  # m: a goal this close counts as visited
    visited_radius: float = 1.0  # m: viewpoints this close to a visited goal are dropped
    unreachable_timeout: float = 10.0  # s a viewpoint that failed path planning is skipped
    finish_grace: float = 2.0  # s without any viewpoint before exploration is declared finished
    min_finish_time: float = 3.0  # s: never finish before this (the first scans build the map)
    tour_solver: str = "ortools"
    cost_cache_period: float = 1.0  # s, viewpoint-to-viewpoint path lengths are reused this long
    empty_viewpoint_retry: float = 2.0  # s before a cluster without viewpoints is resampled
    # m: unknown cells within this radius of the vehicle become FREE at each scan. The vehicle
    # occupies that space, but a LiDAR whose FOV stops above the nadir (a Mid-360 at
    # elevation >= -7 deg) never sees the cells just below it, so without this the start pose
    # sits in an unknown bubble the planner cannot leave.
    self_clear_radius: float = 0.7
    # the LiDAR as the planner models it (FOV, mount pitch, ranges): missions and datasets
    # convert the simulator's `LidarConfig` (`wolf_sim.lidar.sensor_model`), `wolf fly` its
    # LiDAR and extrinsic; viewpoints and observation quality ask it what the sensor sees
    sensor: SensorModel = MID360
    trajectory_margins: tuple[float, ...] = (0.6, 0.45, 0.3)  # m, corridor margins tried in turn
    # s: while the goal is kept and the flown trajectory stays safe on the updated map, a new
    # local trajectory is planned at most this often (the goal/tour is still revised at 5 Hz)
    trajectory_replan_period: float = 1.0
    trajectory_check_margin: float = 0.3  # m, clearance the remaining trajectory must keep
    # m: a reference start closer to an occupied cell than the smallest trajectory margin (a
    # vehicle that braked in a doorway when its jambs came into view: every corridor failed at
    # its first box and it braked in place until the mission ended 'stuck', stress_03) first
    # hops to the nearest cell within this radius that keeps that margin, along a box that
    # keeps the clearance the vehicle has where it stands (`_escape_hop`)
    escape_radius: float = 0.6
    # m/s: when the QP fails in every corridor, the tightest corridor that was built is flown
    # at this speed (door passage): a tight path's boxes through a door can be one cell wide
    # with right-angle turns, which the 4 m/s time allocation cannot take even stretched
    # 2.25x (stress_07: 42 s braking in place before a door, QP 'primal infeasible' at 4 m/s,
    # OK at 1 m/s on the same corridor). The boxes keep the corridor margin as ever.
    passage_vmax: float = 1.0
    # planning cycles in a row that found a path to the goal but no safe trajectory before the
    # goal counts as unreachable: a goal whose corridor always fails must not hold the vehicle
    # braking in place until the mission ends 'stuck'
    max_brakes_per_goal: int = 5
    # Finish only when done: when the regular sampling leaves no viewpoint, every cluster left
    # (dormant ones too) is searched again before the mission may end (`_search_harder`): flight
    # levels every `search_height_step` from 0.5 m above the box floor to 0.3 m under its top
    # (under decks, near ceilings), `search_radii`, `search_azimuths` azimuths and yaw bins,
    # and `search_clearance` instead of the viewpoints' 0.9 m; a goal without a graph route
    # (the graph keeps 0.6 m: no 1 m door passes) gets a grid A* at `tight_margin` (the airframe
    # reaches 0.284 m, a wall cell's centre lies up to 0.1 m behind its surface)
    search_height_step: float = 0.4  # m
    search_radii: tuple[float, ...] = (0.8, 1.2, 1.5, 2.33, 3.17, 4.0)  # m
    search_azimuths: int = 16
    search_clearance: float = 0.5  # m
    tight_margin: float = 0.4  # m
    # the corridor's and the tight path's box tests read a block of the map's cells around the
    # path (`SafeCells`, one compiled call per box) instead of querying every sample of each
    # box: the same answers, so the same missions; False samples them, as before (the
    # comparison of benchmarks/trajectory_bench.py)
    cell_tables: bool = True
    search_retry: float = 5.0  # s before a cluster whose search found nothing is searched again
    # clusters sampled afresh by the thorough search per cycle (nearest first; ~20-60 ms each):
    # a cycle stays short, and the mission finishes only once every cluster has been searched
    search_per_cycle: int = 4
    # world model (wolf planner): posterior update period and candidate budget
    wm_observe_period: float = 0.5  # s between posterior updates (the dataset transition period)
    max_prediction_candidates: int = 16  # viewpoint candidates + directional samples, N
    # m: add predictive viewpoints only while no measured viewpoint is this close (0: always, as
    # the paper). An experiment knob: with perfect predictions (wolf-oracle) nearby predictive
    # targets made the tour slower, so foresight may pay only when measured targets are far.
    predictive_gate_distance: float = 0.0
    # m, `AlgorithmReadings.distinct_viewpoints`: predictive viewpoints this close to a measured
    # one are dropped
    predictive_distinct_radius: float = 3.0
    # `AlgorithmReadings.goal_on_way`: a predictive viewpoint may be the next goal only when
    # its start cost is at most this times the cheapest measured viewpoint's (0: never)
    predictive_goal_ratio: float = 1.0
    # `AlgorithmReadings.measured_tour`: the detour a predictive viewpoint on the way to the
    # measured tour's first node may add, as a fraction of the direct cost
    predictive_detour: float = 0.25
    # `AlgorithmReadings.predicted_finish`: the thorough search runs while the latest
    # predictions show at least this many new-area cells (in-box, unknown in G_t, predicted
    # known; 10 cells of 0.52 m: 2.7 m^2)
    predicted_finish_cells: int = 10
    predictive: PredictiveFrontierConfig = field(default_factory=PredictiveFrontierConfig)
    bev: BevConfig = field(default_factory=BevConfig)
    map: MapConfig = field(default_factory=MapConfig)
    quality: QualityConfig = field(default_factory=QualityConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    corridor: CorridorConfig = field(default_factory=CorridorConfig)


@dataclass(frozen=True)
class _Shown:
    """What the last cycle planned with, kept for `ExplorationPlanner.plan_view`: the reference
    position, the predictive frontiers, the candidates (measured first), how many were measured,
    and the tour's order over the candidates."""

    start: np.ndarray
    predictive: tuple[FrontierCluster, ...]
    candidates: tuple[Viewpoint, ...]
    n_measured: int
    order: tuple[int, ...]


@dataclass
class Goal:
    """The viewpoint being flown to and its cost when it was chosen."""

    viewpoint: Viewpoint
    cost: float
    chosen_at: float
    cells: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # cluster cells


class ExplorationPlanner:
    """Planning on a measured map built from scans (planner side of the boundary): one
    `run_cycle` per replan period, scans in, a `PlanCommand` out. It owns no setpoint stream,
    so it can run in another process (`wolf_planner.runners.PlannerProcess`)."""

    EVENT_COLUMNS = (
        "time", "goal_x", "goal_y", "goal_z", "goal_yaw", "n_clusters", "n_viewpoints",
        "status", "known_cells",
    )  # fmt: skip
    STATUS_CODES = {"plan": 0, "keep": 1, "no_target": 2, "no_path": 3, "brake": 4, "idle": 5}

    def __init__(
        self,
        box_min,
        box_max,
        planner: str | PlannerStrategy = "epic",
        config: ExplorerConfig | None = None,
        rng: np.random.Generator | None = None,
        predictor=None,
    ):
        self.config = config or ExplorerConfig()
        cfg = self.config
        strategy = planner_strategy(planner)
        if strategy.needs_predictor and predictor is None:
            raise WolfError(f"planner '{strategy.name}' needs a world-model predictor")
        self.strategy = strategy
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.predictor = predictor
        self.box_min = np.asarray(box_min, dtype=float).reshape(3)
        self.box_max = np.asarray(box_max, dtype=float).reshape(3)
        self.map = VoxelMap(self.box_min, self.box_max, cfg.map)
        self.quality = ObservationQuality(cfg.quality, cfg.sensor)
        self.fuser = ScanFuser(self.map, cfg.self_clear_radius, self.quality)
        self.frontiers = FrontierManager(cfg.frontier)
        self.graph = NavigationGraph(cfg.graph)
        # dormancy is the planner's rule (`skip_dormant` of the strategy), not the generator's
        vp_config = dataclasses.replace(strategy.viewpoints, skip_dormant=False)
        self.viewpoints = ViewpointGenerator(vp_config, cfg.sensor)
        top = float(self.box_max[2] - self.box_min[2]) - 0.3
        levels = np.arange(0.5, max(top, 0.5) + 1e-9, cfg.search_height_step)
        self.thorough_viewpoints = ViewpointGenerator(
            dataclasses.replace(
                vp_config, layout="cylinders", height_reference="floor",
                heights=tuple(sorted({*vp_config.heights, *np.round(levels, 3).tolist()})),
                radii=cfg.search_radii, n_azimuths=cfg.search_azimuths,
                n_yaw_bins=cfg.search_azimuths, clearance=cfg.search_clearance,
            ),
            cfg.sensor,
        )  # fmt: skip
        self._thorough_cache: dict[int, tuple[list[Viewpoint], float]] = {}
        self._search_pending = False  # the last thorough search left clusters for later cycles
        self.tour_cost = dataclasses.replace(strategy.tour_cost, vmax=cfg.vmax)
        self.tour_solver = make_tour_solver(cfg.tour_solver)
        self.qp = MinJerkQP(TrajectoryConfig(vmax=cfg.vmax, amax=cfg.amax))
        self.passage_qp = MinJerkQP(
            TrajectoryConfig(vmax=min(cfg.passage_vmax, cfg.vmax), amax=cfg.amax)
        )
        self.timer = ModuleTimer()
        self.events: list[list[float]] = []
        self.cycles = 0
        self.finished = False
        self.finish_reason = ""
        self.finish_diagnostics: dict = {}
        self._changed: list[np.ndarray] = []
        self._goal: Goal | None = None
        self._via: Goal | None = None  # readings.via_point: the measured goal after a detour
        self._measured_first: int | None = None  # this cycle's measured-tour first node
        self._visited: list[np.ndarray] = []
        self._unreachable: list[tuple[np.ndarray, float]] = []
        self._goal_brakes = 0  # cycles in a row the current goal got no safe trajectory
        self._no_target_since: float | None = None
        self._start_time: float | None = None
        self._known = 0
        # world model state: the raster and pose of the last posterior update
        self.predictive = (
            PredictiveFrontierGenerator(cfg.predictive, cfg.bev, strategy.readings)
            if strategy.needs_predictor
            else None
        )
        self.predictive_viewpoints = ViewpointGenerator(
            dataclasses.replace(vp_config, rays_through_unknown=True), cfg.sensor
        )
        self._pf_ids = FrontierIdentities(cfg.bev.cell) if strategy.readings.stable_ids else None
        self._wm_raster: np.ndarray | None = None
        self._wm_pose: np.ndarray | None = None  # x, y, z, yaw of the last observe
        self._wm_time = -np.inf
        self.predicted_frontiers = 0  # total predictive frontiers proposed (for diagnostics)
        self.predicted_goals = 0  # goals chosen from predictive viewpoints
        # readings.predicted_finish: new-area cells of the latest prediction step (None: none
        # yet) and the cycles whose thorough search it skipped
        self._new_area: int | None = None
        self.searches_skipped = 0
        self._pf_confidence: dict[int, float] = {}  # this cycle's predictive frontier id -> conf
        self._vp_cache: dict[int, tuple[list[Viewpoint], float]] = {}
        self._now = 0.0
        self._t_start = 0.0  # when this cycle's command takes effect (the next cycle's tick)
        self._tracking = False  # the stream tracks a trajectory at _t_start
        self._command = PlanCommand()
        self._pair_cache: dict = {}
        self._pair_cache_time = -np.inf
        self._traj = None  # PolyTrajectory being tracked
        self._traj_t0 = 0.0
        self._traj_planned_at = -np.inf
        self.clusters: list[FrontierCluster] = []
        self._shown = _Shown(np.zeros(3), (), (), 0, ())  # for plan_view

    # ------------------------------------------------------------------ public loop
    @property
    def known_cells(self) -> int:
        """Measured cells that are FREE or OCCUPIED (progress measure for 'stuck')."""
        return self._known

    def run_cycle(self, request: CycleRequest) -> CycleReply:
        """Integrate the request's scans, plan once (unless finished), return the command."""
        if self._start_time is None:
            self._start_time = request.now
        if request.reset:
            self._traj = None
        updates = request.map_updates or (None,) * len(request.scans)
        scans = request.scans or (None,) * len(updates)  # with updates, only a world model's
        for scan, update in zip(scans, updates):
            self._integrate(scan, update)
        self._command = PlanCommand()
        if not self.finished:
            self._t_start = request.now + self.config.replan_period
            self._tracking = request.tracking
            self._plan(request.now, request.state, request.start)
        return CycleReply(
            self._command, self._known, self.finished, self.finish_reason,
            self.finish_diagnostics, self.cycles, self.predicted_frontiers, self.predicted_goals,
            self.plan_view() if request.want_view else None,
        )  # fmt: skip

    def plan_view(self) -> PlanView:
        """The last cycle's frontiers, candidates, tour and goal (for a viewer)."""
        shown = self._shown
        cells = [c.cells for c in self.clusters]
        pcells = [c.cells for c in shown.predictive]
        vps = np.array([[*vp.position, vp.yaw] for vp in shown.candidates]).reshape(-1, 4)
        tour = np.array([shown.start, *(vps[i, :3] for i in shown.order)]).reshape(-1, 3)
        goal = None if self._goal is None else self._goal.viewpoint.position.copy()
        return PlanView(
            np.concatenate(cells).astype(np.float32) if cells else np.zeros((0, 3), np.float32),
            np.concatenate(pcells).astype(np.float32) if pcells else np.zeros((0, 3), np.float32),
            vps,
            np.arange(len(vps)) >= shown.n_measured,
            tour,
            goal,
        )

    def summary(self) -> dict:
        """End-of-mission figures: per-module timing means (wall and CPU) and the planning
        events."""
        return {
            "timing_ms": self.timer.means(),
            "timing_cpu_ms": self.timer.cpu_means(),
            "events": self.events_array(),
        }

    def events_array(self) -> np.ndarray:
        """(K, len(EVENT_COLUMNS)) planning events."""
        return np.asarray(self.events, dtype=np.float64).reshape(-1, len(self.EVENT_COLUMNS))

    # ------------------------------------------------------------------ mapping
    def _integrate(self, scan: Scan | None, update: MapUpdate | None = None) -> None:
        """Fuse a scan (or replay its `update`, cast by the caller's mirror of the map; the
        scan is then None unless a world model observes it)."""
        with self.timer.section("mapping"):
            if update is None:
                changed = self.fuser.fuse(scan)[1]
            else:
                changed = self.fuser.replay(update)
        if (
            self.predictor is not None
            and scan is not None
            and scan.time - self._wm_time >= self.config.wm_observe_period - 1e-9
        ):
            self._observe_world_model(scan)
        if changed.size:
            self._changed.append(changed)
        self._known = int(self.map.state.size - self.map.count(UNKNOWN))

    def _observe_world_model(self, scan: Scan) -> None:
        """Posterior update with O_t = R(o_t, x_t) and the realized increment a_{t-1}."""
        with self.timer.section("world_model"):
            pose = np.array([*np.asarray(scan.origin, dtype=float), scan.yaw])
            # the compiled painter when the map's kernels are (the numpy reference's raster)
            raster = rasterize(scan, pose[:3], self.config.bev, self.config.map.backend)
            prev = None if self._wm_pose is None else action(self._wm_pose, pose)
            observe_scan = getattr(self.predictor, "observe_scan", None)
            if observe_scan is not None:  # a predictor that renders from the scan's own pose
                observe_scan(scan)
            self.predictor.observe(raster, prev)
        self._wm_raster, self._wm_pose, self._wm_time = raster, pose, scan.time

    def _predictive_wanted(self, measured: list[Viewpoint], position: np.ndarray) -> bool:
        """Predictive frontiers join the tour unless a measured viewpoint lies closer than
        `predictive_gate_distance` (0, the paper's rule: always)."""
        gate = self.config.predictive_gate_distance
        if gate <= 0.0 or not measured:
            return True
        nearest = min(float(np.linalg.norm(vp.position - position)) for vp in measured)
        return nearest > gate

    def _predictive_candidates(self, measured: list[Viewpoint]) -> list[Viewpoint]:
        """WOLF: one batched prior step over candidate motions -> predictive frontiers ->
        viewpoints on the measured map (Algorithm 1 + Closed-Loop Exploration Planning)."""
        if self.predictive is None or self._wm_raster is None:
            return []
        cfg = self.config
        pose = self._wm_pose
        n_dir = cfg.predictive.n_directional
        if measured:
            vp_pos = np.array([vp.position for vp in measured])
            order = np.argsort(np.linalg.norm(vp_pos - pose[:3], axis=1))
            keep = order[: max(0, cfg.max_prediction_candidates - n_dir)]
            vp_pos = vp_pos[keep]
            vp_yaw = np.array([measured[i].yaw for i in keep])
        else:
            vp_pos, vp_yaw = np.zeros((0, 3)), np.zeros(0)
        with self.timer.section("world_model"):
            H = history_unknown_mask(self.map, pose[:3], cfg.bev)
            R = poor_mask(self.quality.poorly_observed_cells(), pose[:3], cfg.bev)
            F = measured_frontier_mask(self.clusters, pose[:3], cfg.bev)
            step = self.predictive.step(
                self.predictor, self._wm_raster, pose[:3], pose[3], vp_pos, vp_yaw, H, R, F
            )
            if self.strategy.readings.predicted_finish:
                inside = box_window_mask(pose[:3], self.box_min, self.box_max, cfg.bev)
                self._new_area = new_area_cells(step.fusion, H, inside)
        with self.timer.section("predictive_viewpoints"):
            self.predicted_frontiers += len(step.frontiers)
            taken = [vp.position for vp in measured] + list(self._visited)
            taken_arr = np.asarray(taken).reshape(-1, 3)
            measured_arr = np.asarray([vp.position for vp in measured]).reshape(-1, 3)
            distinct = self.strategy.readings.distinct_viewpoints
            out: list[Viewpoint] = []
            if self._pf_ids is not None:
                ids = self._pf_ids.assign(step.frontiers)
            else:
                ids = [-(k + 1) for k in range(len(step.frontiers))]
            shown = []
            self._pf_confidence = {
                int(i): float(pf.confidence) for pf, i in zip(step.frontiers, ids)
            }
            for pf, pf_id in zip(step.frontiers, ids):
                cluster = to_frontier_cluster(pf, pf_id)
                shown.append(cluster)
                vps = self.predictive_viewpoints.for_cluster(
                    self.map, cluster, self.box_min, self.box_max
                )
                if self.strategy.readings.branch_viewpoints:
                    vps = vps + self._branch_viewpoints(pf, pf_id, step.actions, pose)
                for vp in vps:
                    if (
                        taken_arr.size
                        and np.min(np.linalg.norm(taken_arr - vp.position, axis=1))
                        < cfg.visited_radius
                    ):
                        continue  # overlaps an existing viewpoint or a visited target
                    if (
                        distinct
                        and measured_arr.size
                        and np.min(np.linalg.norm(measured_arr - vp.position, axis=1))
                        < cfg.predictive_distinct_radius
                    ):
                        continue  # a measured viewpoint serves this region already
                    out.append(vp)
                    taken_arr = np.vstack([taken_arr, vp.position[None]])
                    break
        self._shown = dataclasses.replace(self._shown, predictive=tuple(shown))
        return out

    def _branch_viewpoints(self, pf, pf_id: int, actions: np.ndarray, pose) -> list[Viewpoint]:
        """The endpoints and headings of a predictive frontier's contributing branches (the
        paper's "associated sensing directions") that are safe on G_t, most supporting first:
        the poses whose predicted scan showed the region free (`readings.branch_viewpoints`)."""
        if pf.branches.size == 0:
            return []
        order = np.argsort(-pf.branch_support, kind="stable")
        a = np.asarray(actions, dtype=np.float64)[pf.branches[order]]
        pts = np.asarray(pose[:3], dtype=np.float64)[None, :] + a[:, :3]
        inside = np.all((pts >= self.box_min) & (pts <= self.box_max), axis=1)
        safe = inside & self.map.is_safe(pts, self.predictive_viewpoints.config.clearance)
        return [
            Viewpoint(pts[i].copy(), float(wrap_angle(pose[3] + a[i, 3])),
                      int(pf.branch_support[order[i]]), int(pf_id))
            for i in np.flatnonzero(safe)
        ]  # fmt: skip

    # ------------------------------------------------------------------ planning
    def _plan(self, now: float, state: VehicleState, start: Setpoint) -> None:
        """One cycle at `now` from the stream's reference `start` one replan period ahead; the
        goal-reached test and the graph history use the measured `state`."""
        cfg = self.config
        self.cycles += 1
        self._now = now
        changed = unique_ints(np.concatenate(self._changed)) if self._changed else None
        self._changed = []
        with self.timer.section("frontiers"):
            if changed is not None or not self.clusters:
                self.clusters = self.frontiers.update(self.map, changed)
        with self.timer.section("graph"):
            if changed is not None:
                self.graph.update(self.map, changed)
            self.graph.add_history(state.position)

        ref = start
        position = np.asarray(ref.position, dtype=float)
        if self._goal is not None and (
            np.linalg.norm(self._goal.viewpoint.position - np.asarray(state.position))
            < cfg.goal_reached_radius
        ):
            self._visited.append(self._goal.viewpoint.position.copy())
            self._goal = None

        candidates = self._candidate_viewpoints(now, position)
        self._search_pending = False
        if not candidates and self.clusters:
            if self._search_wanted():
                candidates = self._search_harder(now, position)
            else:
                self.searches_skipped += 1
        n_measured = len(candidates)
        self._shown = _Shown(position.copy(), (), (), 0, ())
        if self._predictive_wanted(candidates, position):
            candidates = candidates + self._predictive_candidates(candidates)
        self._shown = dataclasses.replace(
            self._shown, candidates=tuple(candidates), n_measured=n_measured
        )
        if not candidates:
            self._on_no_target(now, state)
            return
        self._no_target_since = None

        with self.timer.section("cost_matrix"):
            cost = self._cost_matrix(now, position, np.asarray(ref.velocity), ref.yaw, candidates)
        with self.timer.section("tsp"):
            order: list[int] | None = None  # the whole tour, when one was solved
            self._measured_first = None
            if self.strategy.readings.measured_tour and 0 < n_measured < len(candidates):
                first = self._goal_on_measured_tour(cost, n_measured)
            elif self.strategy.tour and len(candidates) > 1:
                order = [int(k) - 1 for k in self.tour_solver.solve(cost)[1:]]
                first = self._first_goal(order, cost, n_measured)
            else:
                first = self._first_goal([int(np.argmin(cost[0, 1:]))], cost, n_measured)
            self._shown = dataclasses.replace(self._shown, order=tuple(order or (first,)))
        choice = candidates[first]
        choice_cost = float(cost[0, first + 1])

        status = "plan"
        self._end_detour(candidates)
        if self._keep_current_goal(candidates, cost):
            status = "keep"
        else:
            self._goal = Goal(choice, choice_cost, now, self._cluster_cells(choice.cluster_id))
            self._goal_brakes = 0
            self.predicted_goals += int(first >= n_measured)
            self._via = self._detour_target(first, n_measured, candidates, cost, now)
        status = self._fly_to_goal(now, ref, status)
        self._log_event(now, status, len(candidates))

    def _detour_target(self, first, n_measured, candidates, cost, now) -> Goal | None:
        """`readings.via_point`: the measured goal a new predictive goal (candidate `first`)
        was taken on the way to, the measured tour's first node m of this cycle; else None."""
        m = self._measured_first
        if not self.strategy.readings.via_point or first < n_measured or m is None:
            return None
        vm = candidates[m]
        return Goal(vm, float(cost[0, m + 1]), now, self._cluster_cells(vm.cluster_id))

    def _end_detour(self, candidates: list[Viewpoint]) -> None:
        """`readings.via_point`: once the predictive goal is reached (no goal left) or no
        candidate stands for it, the measured goal it was a via point for is the current goal
        again; EPIC's hysteresis (`_keep_current_goal`) then keeps it or not."""
        if self._via is not None and (self._goal is None or self._goal_match(candidates) is None):
            self._goal, self._via = self._via, None

    def _first_goal(self, order: list[int], cost: np.ndarray, n_measured: int) -> int:
        """The candidate to fly to: the first of the tour `order` (candidate indices; measured
        viewpoints are 0..n_measured-1, predictive ones after them). Under
        `readings.goal_on_way` a predictive first node must cost at most
        `predictive_goal_ratio` x the cheapest measured viewpoint from the UAV, else the
        tour's first measured viewpoint is the goal."""
        first = order[0]
        if not self.strategy.readings.goal_on_way or first < n_measured or n_measured == 0:
            return first
        best_measured = float(np.min(cost[0, 1 : n_measured + 1]))
        if float(cost[0, first + 1]) <= self.config.predictive_goal_ratio * best_measured:
            return first
        in_tour = [k for k in order if k < n_measured]
        if in_tour:
            return in_tour[0]
        return int(np.argmin(cost[0, 1 : n_measured + 1]))

    def _goal_on_measured_tour(self, cost: np.ndarray, n_measured: int) -> int:
        """`readings.measured_tour`: the first node m of the measured viewpoints' own tour
        (or the cheapest, without a tour), unless a predictive viewpoint p lies on the way:
        c(0, p) < c(0, m) and c(0, p) + c(p, m) <= (1 + predictive_detour) c(0, m); then the
        cheapest such p."""
        sub = cost[: n_measured + 1, : n_measured + 1]
        if self.strategy.tour and n_measured > 1:
            m = int(self.tour_solver.solve(sub)[1]) - 1
        else:
            m = int(np.argmin(sub[0, 1:]))
        self._measured_first = m
        direct = float(cost[0, m + 1])
        via = cost[0, n_measured + 1 :] + cost[n_measured + 1 :, m + 1]
        ok = (cost[0, n_measured + 1 :] < direct) & (
            via <= (1.0 + self.config.predictive_detour) * direct
        )
        if not ok.any():
            return m
        k = np.flatnonzero(ok)
        return n_measured + int(k[np.argmin(cost[0, n_measured + 1 :][k])])

    def _candidate_viewpoints(self, now: float, position: np.ndarray) -> list[Viewpoint]:
        """Best viewpoint per cluster for the nearest clusters that have one (EPIC: 20), minus
        visited and recently unreachable ones. Active clusters first; dormant (< 2 m) clusters
        only when no active cluster offers a viewpoint, so they still finish the job."""
        cfg = self.config
        blocked = self._blocked(now)
        live = {int(c.id) for c in self.clusters}
        self._vp_cache = {k: v for k, v in self._vp_cache.items() if k in live}
        if self.strategy.skip_dormant:
            groups = [
                [c for c in self.clusters if not c.dormant],
                [c for c in self.clusters if c.dormant],
            ]
        else:
            groups = [list(self.clusters)]
        limit = self.strategy.max_clusters or len(self.clusters)
        out: list[Viewpoint] = []
        with self.timer.section("viewpoints"):
            for group in groups:
                if not group:
                    continue
                d = np.array([np.linalg.norm(c.centroid - position) for c in group])
                for i in np.argsort(d, kind="stable"):
                    vps = self._viewpoints_of(
                        group[i], self.viewpoints, self._vp_cache, cfg.empty_viewpoint_retry
                    )
                    vp = self._first_unblocked(vps, blocked)
                    if vp is not None:
                        out.append(vp)
                        if len(out) >= limit:
                            break
                if out:
                    break
        return out

    def _blocked(self, now: float) -> np.ndarray:
        """(K, 3) visited goals and recently unreachable viewpoints (expired ones dropped)."""
        self._unreachable = [
            (p, t) for p, t in self._unreachable if now - t < self.config.unreachable_timeout
        ]
        return np.asarray([p for p in self._visited] + [p for p, _ in self._unreachable]).reshape(
            -1, 3
        )

    def _search_harder(self, now: float, position: np.ndarray) -> list[Viewpoint]:
        """Viewpoints from the thorough sampler (`thorough_viewpoints`: more levels, radii,
        azimuths and yaws, lower clearance) for every cluster left, dormant ones too, nearest
        first: asked only when the regular sampling left no viewpoint, so a mission does not end
        'finished' while a frontier can still be seen from some safe pose."""
        cfg = self.config
        blocked = self._blocked(now)
        live = {int(c.id) for c in self.clusters}
        self._thorough_cache = {k: v for k, v in self._thorough_cache.items() if k in live}
        limit = self.strategy.max_clusters or len(self.clusters)
        out: list[Viewpoint] = []
        fresh = 0
        self._search_pending = False
        with self.timer.section("viewpoints"):
            d = [float(np.linalg.norm(c.centroid - position)) for c in self.clusters]
            for i in np.argsort(d, kind="stable"):
                cached = self._thorough_cache.get(int(self.clusters[i].id))
                if cached is None or (not cached[0] and now - cached[1] >= cfg.search_retry):
                    if fresh >= cfg.search_per_cycle:
                        self._search_pending = True  # searched in a later cycle
                        continue
                    fresh += 1
                vps = self._viewpoints_of(
                    self.clusters[i], self.thorough_viewpoints, self._thorough_cache,
                    cfg.search_retry,
                )  # fmt: skip
                vp = self._first_unblocked(vps, blocked)
                if vp is not None:
                    out.append(vp)
                    if len(out) >= limit:
                        break
        return out

    def _search_wanted(self) -> bool:
        """Whether the thorough search runs now that the regular sampling left no viewpoint:
        always, except under `readings.predicted_finish` when every cluster left is dormant
        (EPIC's details, < 2 m) and the latest predictions show less than
        `predicted_finish_cells` of new area (with none made yet, it runs)."""
        if not self.strategy.readings.predicted_finish or self._new_area is None:
            return True
        if not all(c.dormant for c in self.clusters):
            return True
        return self._new_area >= self.config.predicted_finish_cells

    def _first_unblocked(self, vps: list[Viewpoint], blocked: np.ndarray) -> Viewpoint | None:
        for vp in vps:
            if (
                blocked.size
                and np.min(np.linalg.norm(blocked - vp.position, axis=1))
                < self.config.visited_radius
            ):
                continue
            return vp
        return None

    def _viewpoints_of(
        self,
        cluster: FrontierCluster,
        generator: ViewpointGenerator,
        cache: dict[int, tuple[list[Viewpoint], float]],
        retry: float,
    ) -> list[Viewpoint]:
        """Viewpoints of one cluster from `generator`, best first. A cluster keeps its id while
        its cells are unchanged, so its viewpoints are reused from `cache` (after a cheap
        clearance re-check) and only new or changed clusters are sampled and ray-checked (the
        FUEL/EPIC incremental scheme); a cluster without any is resampled after `retry` s."""
        key = int(cluster.id)
        cached = cache.get(key)
        vps: list[Viewpoint] = []
        if cached is not None:
            vps, when = cached
            if not vps and self._now - when < retry:
                return []  # nothing seen from here recently: do not resample every cycle
            if vps:
                pts = np.array([vp.position for vp in vps])
                ok = self.map.is_safe(pts, generator.config.clearance)
                vps = [vp for vp, good in zip(vps, ok) if good]
                if vps:
                    return vps
        vps = generator.for_cluster(self.map, cluster, self.box_min, self.box_max)
        cache[key] = (vps, self._now)
        return vps

    def _pair_lengths(self, now: float, candidates: list[Viewpoint], pts: np.ndarray) -> np.ndarray:
        """(N, N) graph path lengths between viewpoints, reused for cost_cache_period seconds
        (keyed by cluster id and viewpoint position: a changed viewpoint is recomputed). Graph
        routes and straight segments only (EPIC's graph costs; the direct grid A* of close
        goals is kept for the route from the vehicle). The graph is undirected, so one search
        serves both directions."""
        n = len(candidates)
        keys = [(vp.cluster_id, *np.round(vp.position, 2)) for vp in candidates]
        if now - self._pair_cache_time > self.config.cost_cache_period:
            self._pair_cache, self._pair_cache_time = {}, now
        cache = self._pair_cache
        lengths = np.zeros((n, n))
        for i in range(n):
            missing = [j for j in range(n) if j != i and (keys[i], keys[j]) not in cache]
            if missing:
                row = self.graph.costs_from(self.map, pts[i], pts[missing], grid_search=False)
                for j, value in zip(missing, row):
                    cache[(keys[i], keys[j])] = cache[(keys[j], keys[i])] = float(value)
            lengths[i] = [0.0 if j == i else cache[(keys[i], keys[j])] for j in range(n)]
        return lengths

    def _cost_matrix(self, now, p0, v0, yaw0, candidates: list[Viewpoint]) -> np.ndarray:
        """(N+1, N+1) tour costs from graph path lengths (Dijkstra from the pose and per node)."""
        pts = np.array([vp.position for vp in candidates])
        n = len(pts) + 1
        lengths = np.zeros((n, n))
        lengths[0, 1:] = self.graph.costs_from(self.map, p0, pts)
        if self.strategy.tour and len(candidates) > 1:
            lengths[1:, 1:] = self._pair_lengths(now, candidates, pts)
        yaws = np.array([vp.yaw for vp in candidates])
        cost = build_cost_matrix(p0, v0, yaw0, pts, yaws, lengths, self.tour_cost)
        if not np.all(np.isfinite(cost)):
            raise ValueError(_non_finite_cost_inputs(p0, v0, yaw0, pts, yaws, lengths))
        if self.strategy.readings.confidence_cost:
            for j, vp in enumerate(candidates):
                conf = self._pf_confidence.get(vp.cluster_id) if vp.cluster_id < 0 else None
                if conf is not None:
                    cost[:, j + 1] /= max(conf, 0.05)  # into a predictive viewpoint
        return cost

    def _cluster_cells(self, cluster_id: int) -> np.ndarray:
        """Sorted flat map indices of a measured cluster's cells (empty for other ids)."""
        for c in self.clusters:
            if int(c.id) == int(cluster_id):
                return np.sort(np.asarray(c.flat_indices, dtype=np.int64))
        return np.zeros(0, dtype=np.int64)

    def _goal_match(self, candidates: list[Viewpoint]) -> int | None:
        """Index of the candidate that stands for the current goal, or None: the goal's cluster
        id, else the cluster sharing most frontier cells with the goal's, else the nearest
        viewpoint within goal_match_radius."""
        goal = self._goal
        g = goal.viewpoint.position
        best, best_key = None, None
        overlap_of: dict[int, int] = {}
        if goal.cells.size:
            for c in self.clusters:
                n = int(np.count_nonzero(np.isin(c.flat_indices, goal.cells, assume_unique=True)))
                if n:
                    overlap_of[int(c.id)] = n
        for j, vp in enumerate(candidates):
            dist = float(np.linalg.norm(vp.position - g))
            same = vp.cluster_id == goal.viewpoint.cluster_id
            overlap = overlap_of.get(int(vp.cluster_id), 0)
            if not (same or overlap or dist < self.config.goal_match_radius):
                continue
            key = (same, overlap, -dist)
            if best_key is None or key > best_key:
                best, best_key = j, key
        return best

    def _keep_current_goal(self, candidates: list[Viewpoint], cost: np.ndarray) -> bool:
        """EPIC's hysteresis: keep the goal while a candidate stands for it (`_goal_match`) and
        its cost has not grown by more than goal_keep_ratio since it was chosen. The goal then
        follows that candidate (a resampled viewpoint of the same frontier)."""
        if self._goal is None:
            return False
        j = self._goal_match(candidates)
        if j is None:
            return False
        now_cost = float(cost[0, j + 1])
        if now_cost > self.config.goal_keep_ratio * max(self._goal.cost, 1e-3):
            return False
        vp = candidates[j]
        if vp is not self._goal.viewpoint:
            cells = self._cluster_cells(vp.cluster_id)
            self._goal = dataclasses.replace(self._goal, viewpoint=vp, cells=cells)
        return True

    def _path_from_moving_start(self, ref: Setpoint, goal: np.ndarray) -> np.ndarray | None:
        """Graph path to the goal that first runs straight to the vehicle's braking point.

        A QP from a moving start needs room along its velocity; starting the path with the
        segment to p + v |v| / (2 amax) (when safe) gives the first corridor box that room.
        """
        p0 = np.asarray(ref.position, dtype=float)
        v0 = np.asarray(ref.velocity, dtype=float)
        speed = float(np.linalg.norm(v0))
        if speed > 0.3:
            p_stop = p0 + v0 * (speed / (2.0 * self.config.amax))
            if self.map.segment_free(p0, p_stop, self.config.trajectory_margins[-1]):
                rest = self.graph.path(self.map, p_stop, goal)
                if rest is not None and len(rest) >= 2:
                    return np.vstack([p0[None], rest])
        return self.graph.path(self.map, p0, goal)

    def _route(self, ref: Setpoint, goal: np.ndarray) -> tuple[np.ndarray | None, float | None]:
        """The path to fly to `goal` from the reference and the clearance its first segment
        keeps instead of the corridor margin (None: the margin). The graph route, else the
        tight path; from a start inside the smallest trajectory margin, both run from the
        escape hop's end (`_escape_hop`)."""
        start = np.asarray(ref.position, dtype=float)
        hop = self._escape_hop(start)
        if hop is None:
            return self._or_tight_path(self._path_from_moving_start(ref, goal), start, goal), None
        point, clearance = hop
        rest = self._or_tight_path(self.graph.path(self.map, point, goal), point, goal)
        if rest is None or len(rest) < 2:
            return None, None
        return np.vstack([start[None], rest]), clearance

    def _or_tight_path(self, path, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """`path` when it has a segment, else the tight path start -> goal (`_tight_path`)."""
        if path is None or len(path) < 2:
            return self._tight_path(start, goal)
        return path

    def _escape_hop(self, start: np.ndarray) -> tuple[np.ndarray, float] | None:
        """(nearest cell centre that keeps the smallest trajectory margin, the start's own
        clearance) when the start lies inside that margin, else None. The cell is one whose
        bounding box with the start keeps the start's clearance (a move that never comes
        closer to an occupied cell than the vehicle already is), within escape_radius. None
        too when no such cell exists or the start's cell is not FREE."""
        vm, margin = self.map, self.config.trajectory_margins[-1]
        if vm.is_safe(start[None], margin)[0]:
            return None
        clearance = float(vm.occupied_distance(start[None])[0])
        if clearance <= 0.0 or not vm.is_safe(start[None], clearance)[0]:
            return None
        r = int(np.ceil(self.config.escape_radius / vm.resolution))
        steps = np.arange(-r, r + 1)
        offsets = np.stack(np.meshgrid(steps, steps, steps, indexing="ij"), -1).reshape(-1, 3)
        pts = vm.index_to_world(vm.world_to_index(start[None])[0] + offsets)
        d = np.linalg.norm(pts - start, axis=1)
        pts, d = pts[d <= self.config.escape_radius], d[d <= self.config.escape_radius]
        ok = vm.is_safe(pts, margin)
        for k in np.flatnonzero(ok)[np.argsort(d[ok], kind="stable")]:
            if self._seed_box_safe(start, pts[k], clearance):
                return pts[k], clearance
        return None

    def _tight_path(self, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
        """Grid A* start -> goal over the cells >= tight_margin from occupied ones, inside the
        box the two span grown by 6 m, shortcut by line of sight at that margin: the route
        for a goal the graph (0.6 m margin) cannot reach, e.g. through a narrow door."""
        vm, margin = self.map, self.config.tight_margin
        hi_idx = np.asarray(vm.shape) - 1
        i0 = np.clip(vm.world_to_index(np.minimum(start, goal) - 6.0)[0], 0, hi_idx)
        i1 = np.clip(vm.world_to_index(np.maximum(start, goal) + 6.0)[0], 0, hi_idx)
        size = tuple(int(x) for x in i1 - i0 + 1)
        passable = np.zeros(tuple(x + 2 for x in size), dtype=bool)
        region = None
        if self.config.cell_tables:
            region = self._safe_cells(vm.index_to_world(i0)[0], vm.index_to_world(i1)[0])
            passable[1:-1, 1:-1, 1:-1] = region.mask(margin)
        else:
            cells = np.indices(size).reshape(3, -1).T + i0
            safe = vm.is_safe(vm.index_to_world(cells), margin)
            passable[1:-1, 1:-1, 1:-1] = safe.reshape(size)
        ends = np.clip(vm.world_to_index(np.stack([start, goal])), i0, i1) - i0 + 1
        flat = np.ravel_multi_index(tuple(ends.T), passable.shape)
        found = GridAStar(passable, vm.resolution, 1.5).search(
            int(flat[0]), int(flat[1]), self.config.graph.max_expansions
        )
        if found is None:
            return None
        idx = np.stack(np.unravel_index(found[0], passable.shape), axis=1) - 1 + i0
        cells = vm.index_to_world(idx)[1:-1]
        path = np.vstack([start[None], self._axis_steps(cells), np.asarray(goal)[None]])

        def clear(i: int, j: int) -> bool:
            return vm.segment_free(path[i], path[j], margin) and self._seed_box_safe(
                path[i], path[j], cells=region
            )

        # shortcuts: from each kept point the farthest clear one, found by doubling the step
        # and bisecting (~2 log n segment tests per shortcut, not one per point; every kept
        # segment is tested, so the route stays clear even where clearance is not monotone)
        last = len(path) - 1
        keep, i = [0], 0
        while i < last:
            if clear(i, last):
                keep.append(last)
                break
            good, step = i + 1, 1
            while good + step < last and clear(i, good + step):
                good += step
                step *= 2
            bad = min(good + step, last)
            while bad - good > 1:
                mid = (good + bad) // 2
                if clear(i, mid):
                    good = mid
                else:
                    bad = mid
            keep.append(good)
            i = good
        return path[keep]

    def _axis_steps(self, cells: np.ndarray) -> np.ndarray:
        """The A* cell path with each diagonal step replaced by moves along one axis at a time
        (the first axis order whose corner points keep the smallest corridor margin): a
        diagonal step past a door jamb has a bounding box that reaches into the jamb, and the
        safe corridor seeds every segment with its bounding box."""
        if len(cells) < 2:
            return cells
        margin = self.config.trajectory_margins[-1]
        out = [cells[0]]
        for a, b in zip(cells[:-1], cells[1:]):
            axes = np.flatnonzero(np.abs(b - a) > 1e-9)
            if len(axes) > 1:
                for order in itertools.permutations(axes):
                    corners, p = [], a.copy()
                    for ax in order[:-1]:
                        p = p.copy()
                        p[ax] = b[ax]
                        corners.append(p)
                    if np.all(self.map.is_safe(np.asarray(corners), margin)):
                        out.extend(corners)
                        break
            out.append(b)
        return np.asarray(out)

    def _seed_box_safe(
        self, a: np.ndarray, b: np.ndarray, margin: float | None = None,
        cells: SafeCells | None = None,
    ) -> bool:  # fmt: skip
        """The bounding box of segment a-b keeps `margin` (default the smallest corridor
        margin), sampled at the map resolution: the safe corridor seeds each segment with that
        box and fails where even its halves near a door jamb are not safe (stress_00: a
        shortcut from 2.7 m height through a 0.97 m door braked 150 s in place), so the tight
        path's shortcuts keep it. cells: `SafeCells` of the map that answer without sampling
        (the same answer) when they hold the box."""
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        step = self.map.resolution
        n = np.maximum(2, np.ceil((hi - lo) / step - 1e-9).astype(int) + 1)
        axes = [np.linspace(lo[k], hi[k], n[k]) for k in range(3)]
        if margin is None:
            margin = self.config.trajectory_margins[-1]
        if cells is not None:
            safe = cells.grid_safe(axes, margin)
            if safe is not None:
                return safe
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return bool(np.all(self.map.is_safe(pts, margin)))

    def _safe_cells(self, lo: np.ndarray, hi: np.ndarray) -> SafeCells:
        """`SafeCells` of the map cells that hold the world box [lo, hi] (3,) m: FREE and the
        clearance of each (cells outside the grid are not free, as `VoxelMap.is_safe` takes
        them for UNKNOWN)."""
        vm = self.map
        first = vm.world_to_index(lo[None])[0]
        last = vm.world_to_index(hi[None])[0]
        shape = tuple(int(x) for x in last - first + 1)
        free = np.zeros(shape, dtype=bool)
        clearance = np.zeros(shape)
        g0 = np.maximum(first, 0)
        g1 = np.minimum(last, np.asarray(vm.shape) - 1)
        if np.all(g1 >= g0):
            src = tuple(slice(int(p), int(q) + 1) for p, q in zip(g0, g1))
            dst = tuple(slice(int(p - f), int(q - f) + 1) for p, q, f in zip(g0, g1, first))
            free[dst] = vm.state[src] == FREE
            clearance[dst] = vm.clearance_block(g0, g1)
        return SafeCells(vm.origin, vm.resolution, first, free, clearance, vm.fast_queries)

    def _trajectory_safe(self) -> bool:
        """The tracked trajectory from this cycle's command time on keeps
        trajectory_check_margin on the current map."""
        traj, t0 = self._traj, self._traj_t0
        remaining = traj.duration - (self._t_start - t0)
        if remaining <= 0.0:
            return False
        ts = np.arange(max(0.0, self._t_start - t0), traj.duration, 0.1)
        p = traj.sample(ts)[0]
        return bool(np.all(self.map.is_safe(p, self.config.trajectory_check_margin)))

    def _trajectory_still_good(self, now: float) -> bool:
        """The tracked trajectory is recent, has time left and is still safe on the new map."""
        cfg = self.config
        traj, t0 = self._traj, self._traj_t0
        if traj is None or not self._tracking:
            return False
        if now - self._traj_planned_at >= cfg.trajectory_replan_period:
            return False
        if traj.duration - (self._t_start - t0) < 0.5:
            return False
        return self._trajectory_safe()

    def _fly_to_goal(self, now: float, ref: Setpoint, status: str) -> str:
        """Plan path + corridor + QP from the reference `ref` to the goal; the command follows it."""
        goal = self._goal
        if status == "keep" and self._trajectory_still_good(now):
            return status
        with self.timer.section("trajectory"):
            path, start_margin = self._route(ref, goal.viewpoint.position)
            if path is None or len(path) < 2:
                self._unreachable.append((goal.viewpoint.position.copy(), now))
                self._goal = None
                self._brake()
                return "no_path"
            tightest = None  # the last corridor built (the smallest margin: the most room)
            # one block of the cells around the path serves every margin's box tests
            cells = None
            if self.config.cell_tables:
                extent = SafeCorridor(self._is_safe, self.config.corridor).extent(path)
                cells = self._safe_cells(*extent)
            for margin in self.config.trajectory_margins:
                corridor_cfg = dataclasses.replace(self.config.corridor, margin=margin)
                corridor = SafeCorridor(self._is_safe, corridor_cfg, cells).build(
                    path, None if start_margin is None else min(start_margin, margin)
                )
                if corridor is None:
                    continue
                tightest = corridor
                result = self.qp.plan(ref.position, ref.velocity, ref.acceleration, corridor)
                if result.status == "OK":
                    return self._follow(result.trajectory, now, status)
            if tightest is not None:  # door passage: the same boxes, slowly
                result = self.passage_qp.plan(
                    ref.position, ref.velocity, ref.acceleration, tightest
                )
                if result.status == "OK":
                    return self._follow(result.trajectory, now, status)
            if self._traj is not None and self._trajectory_safe():
                return "keep"  # no new plan: the old one is still safe, keep flying it
            self._brake()
            self._goal_brakes += 1
            if self._goal_brakes >= self.config.max_brakes_per_goal:
                self._unreachable.append((goal.viewpoint.position.copy(), now))
                self._goal = None
            return "brake"

    def _follow(self, trajectory, now: float, status: str) -> str:
        """Command the goal's new trajectory (planned at `now`, flown from the next tick)."""
        self._goal_brakes = 0
        self._command = PlanCommand(ACTION_FOLLOW, trajectory, self._goal.viewpoint.yaw)
        self._traj, self._traj_t0 = trajectory, self._t_start
        self._traj_planned_at = now
        return status

    def _brake(self) -> None:
        """Command a stop: the tracked trajectory is dropped."""
        self._command = PlanCommand(ACTION_BRAKE)
        self._traj = None

    def _is_safe(self, points: np.ndarray, margin: float) -> np.ndarray:
        return self.map.is_safe(points, margin)

    def _on_no_target(self, now: float, state: VehicleState) -> None:
        cfg = self.config
        self._goal = None
        self._brake()
        if self._no_target_since is None:
            self._no_target_since = now
        if (
            now - self._no_target_since >= cfg.finish_grace
            and now - (self._start_time or 0.0) >= cfg.min_finish_time
            and not self._search_pending
        ):
            self.finished = True
            self.finish_reason = "no reachable frontier viewpoints left"
            self.finish_diagnostics = self._frontier_diagnostics()
        self._log_event(now, "no_target", 0)

    def _frontier_diagnostics(self) -> dict:
        """What is left when the mission ends: frontier clusters and, per cluster, why it was
        given up (the thorough sampler's verdict): `no_safe_pose` (no free pose with the
        search clearance around it), `not_visible` (poses exist, none sees a cell: occluded, or
        only at grazing angles), `visited` (its viewpoints lie where goals were reached, so
        flying there again sees nothing new), `unreachable` (no path at the tight margin) or
        `search_skipped` (`readings.predicted_finish` skipped the search that would have flown
        to its viewpoints)."""
        n_cand = n_vps = 0
        left: list[dict] = []
        reasons = {
            "no_safe_pose": 0, "not_visible": 0, "visited": 0, "unreachable": 0,
            "search_skipped": 0,
        }  # fmt: skip
        visited = np.asarray(self._visited).reshape(-1, 3)
        thorough = self.thorough_viewpoints
        for cl in self.clusters:
            n_cand += len(
                self.viewpoints.candidates(self.map, cl.centroid, self.box_min, self.box_max)
            )
            n_vps += len(self.viewpoints.for_cluster(self.map, cl, self.box_min, self.box_max))
            cached = self._thorough_cache.get(int(cl.id))
            vps = (
                cached[0]
                if cached is not None
                else thorough.for_cluster(self.map, cl, self.box_min, self.box_max)
            )
            if not vps:
                free = thorough.candidates(self.map, cl.centroid, self.box_min, self.box_max)
                reason = "not_visible" if len(free) else "no_safe_pose"
            elif visited.size and all(
                np.min(np.linalg.norm(visited - vp.position, axis=1)) < self.config.visited_radius
                for vp in vps
            ):
                reason = "visited"
            elif cached is None and self.searches_skipped:
                reason = "search_skipped"
            else:
                reason = "unreachable"
            reasons[reason] += 1
            left.append({
                "id": int(cl.id), "cells": int(len(cl.cells)), "dormant": bool(cl.dormant),
                "centroid": np.round(cl.centroid, 2).tolist(), "reason": reason,
            })  # fmt: skip
        left.sort(key=lambda c: -c["cells"])
        return {
            "clusters": len(self.clusters),
            "dormant": int(sum(bool(c.dormant) for c in self.clusters)),
            "frontier_cells": int(sum(len(c.cells) for c in self.clusters)),
            "free_clear_candidates": n_cand,
            "viewpoints_with_gain": n_vps,
            "visited": len(self._visited),
            "unreachable": len(self._unreachable),
            "given_up": reasons,
            # readings.predicted_finish: cycles whose thorough search the predictions skipped,
            # and the new-area cells of the last prediction step
            "searches_skipped": self.searches_skipped,
            "predicted_new_area": self._new_area,
            "left": left[:50],  # the largest clusters
        }

    def _log_event(self, now: float, status: str, n_viewpoints: int) -> None:
        g = self._goal.viewpoint if self._goal is not None else None
        gp = g.position if g is not None else np.full(3, np.nan)
        self.events.append(
            [now, *gp, g.yaw if g is not None else np.nan, len(self.clusters), n_viewpoints,
             self.STATUS_CODES[status], self._known]
        )  # fmt: skip


def make_planner(box_min, box_max, strategy, config, rng, predictor_factory=None):
    """Build an ExplorationPlanner, creating its predictor first (picklable: runs in the child)."""
    predictor = predictor_factory() if predictor_factory is not None else None
    return ExplorationPlanner(box_min, box_max, strategy, config, rng=rng, predictor=predictor)


def _non_finite_cost_inputs(p0, v0, yaw0, pts, yaws, lengths) -> str:
    """Which inputs made a tour cost matrix non-finite: the error names them, so a flight that
    ends on it says whether the start state, a viewpoint or a path length was at fault."""
    bad_vp = np.flatnonzero(~np.all(np.isfinite(pts), axis=1) | ~np.isfinite(yaws))
    bad_len = np.isnan(lengths) | (lengths < 0.0)
    return (
        f"tour cost matrix not finite: start position {np.asarray(p0).tolist()}, velocity "
        f"{np.asarray(v0).tolist()}, yaw {float(yaw0)}; {bad_vp.size} of {len(pts)} viewpoints "
        f"non-finite {bad_vp[:5].tolist()}; {int(bad_len.sum())} path lengths NaN or negative"
    )
