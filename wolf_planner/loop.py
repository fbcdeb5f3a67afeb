"""The exploration loop that simulated missions, dataset episodes and real flights share.

Each tick: the newest scan (`new_scan`, by the backend's `scan_count`) and the state go into
`SetpointStream.step`, a setpoint comes out, and the loop checks the three ways the planner side
ends a mission: the planner finished, it raised (a planner bug ends the mission as 'error' and
keeps the run folder), or the measured map stopped growing ('stuck', `ProgressWatchdog`). The
caller owns the clock, the backend and the other terminations (time limit, collision, safety),
so the same body serves a stepped simulation and a real-time flight. `LoopRecord` keeps the
pose/setpoint series that mission.h5 stores.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field

import numpy as np

from wolf_planner.progress import ProgressWatchdog
from wolf_planner.runners import PlannerError
from wolf_planner.types import Backend, Scan, Setpoint, VehicleState

POSE_COLUMNS = ("x", "y", "z", "yaw", "vx", "vy", "vz")
SETPOINT_COLUMNS = ("px", "py", "pz", "vx", "vy", "vz", "ax", "ay", "az", "yaw")


@dataclass
class LoopRecord:
    """Poses and setpoints sampled every `period` s (world ENU; columns POSE/SETPOINT_COLUMNS)."""

    period: float = 0.1  # s between samples
    pose_t: list = field(default_factory=list)
    pose: list = field(default_factory=list)
    setpoint: list = field(default_factory=list)
    _next: float = -np.inf

    def maybe_add(self, now: float, state: VehicleState, setpoint: Setpoint) -> bool:
        """Append a sample when `period` has passed since the last one; True if it did."""
        if now < self._next:
            return False
        on_time = np.isfinite(self._next) and now - self._next < self.period
        self._next = (self._next if on_time else now) + self.period
        self.pose_t.append(float(now))
        self.pose.append([*state.position, state.yaw, *state.velocity])
        self.setpoint.append(
            [*setpoint.position, *setpoint.velocity, *setpoint.acceleration, setpoint.yaw]
        )
        return True

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K,) times, (K, 7) poses, (K, 10) setpoints as float64 arrays."""
        return (
            np.asarray(self.pose_t, dtype=float).reshape(-1),
            np.asarray(self.pose, dtype=float).reshape(-1, len(POSE_COLUMNS)),
            np.asarray(self.setpoint, dtype=float).reshape(-1, len(SETPOINT_COLUMNS)),
        )

    def path_length(self) -> float:
        """Length (m) of the sampled path."""
        pos = self.arrays()[1][:, :3]
        pos = pos[np.all(np.isfinite(pos), axis=1)]
        return float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()) if len(pos) > 1 else 0.0


class ExplorationLoop:
    """`SetpointStream.step` plus the planner-side terminations, one tick at a time.

    `termination` is None while the loop runs, then 'finished', 'error' or 'stuck' with a
    one-line `reason` (`error_traceback` holds the full traceback of an 'error').
    catch_up: s of missed control periods a real-time caller replays on the next tick (0: none,
    the simulated mission steps exactly one period per tick anyway).
    """

    def __init__(
        self,
        explorer,
        stuck_timeout: float = 120.0,
        stuck_min_growth: int = 50,
        catch_up: float = 0.0,
    ) -> None:
        self.explorer = explorer
        self.dt = float(explorer.config.control_dt)
        self.catch_up = float(catch_up)
        self._last_now: float | None = None
        self.catch_up_steps = 0
        self.watchdog = ProgressWatchdog(stuck_timeout, stuck_min_growth)
        self.termination: str | None = None
        self.reason = ""
        self.error_traceback = ""
        self.ticks = 0
        self.scans = 0
        self._scan_count: int | None = None  # the backend's scan_count at the last new scan

    @property
    def done(self) -> bool:
        """True once the planner side has ended the mission."""
        return self.termination is not None

    def new_scan(self, backend: Backend) -> Scan | None:
        """The backend's newest scan if it arrived since the last call (by `scan_count`), else
        None: every caller detects new scans this one way."""
        count = backend.scan_count
        if count == self._scan_count:
            return None
        self._scan_count = count
        return backend.latest_scan()

    def tick(self, now: float, state: VehicleState, scan: Scan | None) -> Setpoint | None:
        """One loop step at time `now` (s). Returns the setpoint to send, or None when the loop
        ended on this tick before producing one (finished or error). A 'stuck' tick still
        returns its setpoint (the caller sends it, then stops, as the simulated mission does)."""
        if self.termination is not None:
            return None
        if scan is not None:
            self.scans += 1
        try:
            for t in self._step_times(now):
                setpoint = self.explorer.step(t, state, scan)
                scan = None
                if self.explorer.finished:
                    break
        except PlannerError as exc:  # a planning cycle raised (here or in the planner process)
            self.termination, self.reason = "error", exc.reason
            self.error_traceback = exc.remote_traceback or traceback.format_exc()
            return None
        except Exception as exc:  # noqa: BLE001 (a planner bug ends the mission, keeps the folder)
            self.termination = "error"
            self.reason = f"{type(exc).__name__}: {exc}"
            self.error_traceback = traceback.format_exc()
            return None
        self.ticks += 1
        self._last_now = now
        if self.explorer.finished:
            self.termination, self.reason = "finished", self.explorer.finish_reason
            return None
        if self.watchdog.stuck(self.explorer.known_cells, now):
            self.termination, self.reason = "stuck", self.watchdog.reason
        return setpoint

    def _step_times(self, now: float) -> list[float]:
        """The explorer times to step through up to `now`: just `now` in a stepped simulation;
        on a real-time loop that fell behind (a long planning cycle), the missed control periods
        too, up to `catch_up` s. The setpoint generator integrates one control period per step,
        so skipping them would leave its position behind its own velocity, and a vehicle
        tracking position + velocity feed-forward would run ahead of the plan."""
        last = self._last_now
        if self.catch_up <= 0 or last is None or now - last <= 1.5 * self.dt:
            return [now]
        missed = min(int((now - last) / self.dt), int(self.catch_up / self.dt))
        start = now - (missed - 1) * self.dt
        times = [start + k * self.dt for k in range(missed - 1)]
        self.catch_up_steps += len(times)
        return [*times, now]


def write_mission_datasets(f, record: LoopRecord, explorer) -> None:
    """Write the layout mission.h5 shares between simulated missions and flights into an open
    HDF5 file `f` (the caller opens it with h5py; the planner package does not import it):
    time, pose, setpoint (with their column names), planning_events, frame attribute."""
    times, poses, setpoints = record.arrays()
    f.attrs["frame"] = "world_enu"
    f.create_dataset("time", data=times)
    f.create_dataset("pose", data=poses, compression="gzip")
    f["pose"].attrs["columns"] = ",".join(POSE_COLUMNS)
    f.create_dataset("setpoint", data=setpoints, compression="gzip")
    f["setpoint"].attrs["columns"] = ",".join(SETPOINT_COLUMNS)
    f.create_dataset("planning_events", data=explorer.events_array())
    f["planning_events"].attrs["columns"] = ",".join(explorer.EVENT_COLUMNS)
