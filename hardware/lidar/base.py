"""The LiDAR source interface on the drone, and the step from a sensor sweep to a world Scan.

A source (live driver or replay) produces `Sweep`s: one rotation (or integration window) of
rays in the SENSOR frame (x forward, y left, z up), stamped on the source's clock (the live
drivers use the companion's `time.monotonic()` at receive, so staleness is judged against the
same clock the flight loop runs on). `sweep_to_scan` puts a sweep in the world with the vehicle
pose and the sensor mount (extrinsics sensor->body), giving the planner's `Scan`.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from wolf_planner.types import Scan, VehicleState


@dataclass(frozen=True)
class Sweep:
    """One sensor sweep in the sensor frame.

    time: s on the source's clock (live: time.monotonic() when the sweep completed).
    directions: (M, 3) unit rays, sensor frame. ranges: (M,) m (meaningful where hit).
    hit: (M,) bool, True for a real return. max_range: m, the sensor's cutoff.
    """

    time: float
    directions: np.ndarray
    ranges: np.ndarray
    hit: np.ndarray
    max_range: float

    @property
    def n_rays(self) -> int:
        """Number of rays M."""
        return int(self.ranges.shape[0])

    @property
    def points(self) -> np.ndarray:
        """(K, 3) returns in the sensor frame (hits only)."""
        return self.directions[self.hit] * self.ranges[self.hit, None]

    @staticmethod
    def from_points(time: float, points: np.ndarray, max_range: float) -> Sweep:
        """A sweep of returns only from (K, 3) sensor-frame points (zero-length points dropped)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        r = np.linalg.norm(p, axis=1)
        keep = r > 0.0
        p, r = p[keep], r[keep]
        return Sweep(
            time=float(time),
            directions=p / r[:, None],
            ranges=r,
            hit=np.ones(r.shape[0], dtype=bool),
            max_range=float(max_range),
        )


@dataclass(frozen=True)
class LidarStats:
    """Counters of a source: what arrived, what was dropped, when the last data came.

    packets: valid packets (or records) consumed; sweeps: sweeps completed; bad_packets:
    garbage or malformed datagrams dropped; times on the source's clock (None: never yet).
    """

    packets: int = 0
    sweeps: int = 0
    bad_packets: int = 0
    last_packet_time: float | None = None
    last_sweep_time: float | None = None
    last_error: str | None = None  # why the last bad packet was dropped

    def sweep_age(self, now: float) -> float:
        """Seconds since the last sweep at clock time `now` (inf before the first one)."""
        return math.inf if self.last_sweep_time is None else now - self.last_sweep_time


@runtime_checkable
class LidarSource(Protocol):
    """What a LiDAR offers the flight loop: start it, poll the newest sweep, read its counters."""

    def start(self) -> None:
        """Begin producing sweeps (opens sockets/files, starts the reader thread)."""
        ...

    def stop(self) -> None:
        """Stop producing sweeps and release resources; safe to call twice."""
        ...

    def latest_sweep(self) -> Sweep | None:
        """Newest complete sweep, or None before the first one (thread-safe)."""
        ...

    def stats(self) -> LidarStats:
        """A snapshot of the counters."""
        ...

    def __enter__(self) -> LidarSource: ...

    def __exit__(self, *exc) -> None: ...


class ThreadedSource:
    """Shared plumbing of the sources: a daemon reader thread, a lock, counters, context manager.

    Subclasses implement `_open()` (in start, may raise WolfError), `_run(stop_event)` (the thread
    body) and `_close()`, and report through `_count_packet`, `_count_bad`, `_publish`.
    """

    name = "lidar"

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._latest: Sweep | None = None
        self._stats = LidarStats()
        self._new_sweep = threading.Condition(self._lock)

    # -- subclass hooks -------------------------------------------------------------------------
    def _open(self) -> None:
        """Acquire resources; raise WolfError on a user mistake."""

    def _run(self, stop: threading.Event) -> None:
        """Thread body: produce sweeps until `stop` is set."""
        raise NotImplementedError

    def _close(self) -> None:
        """Release resources (called after the thread ended)."""

    # -- reporting ------------------------------------------------------------------------------
    def _count_packet(self, t: float) -> None:
        with self._lock:
            s = self._stats
            self._stats = LidarStats(
                s.packets + 1, s.sweeps, s.bad_packets, t, s.last_sweep_time, s.last_error
            )

    def _count_bad(self, reason: str) -> None:
        with self._lock:
            s = self._stats
            self._stats = LidarStats(
                s.packets,
                s.sweeps,
                s.bad_packets + 1,
                s.last_packet_time,
                s.last_sweep_time,
                reason,
            )

    def _publish(self, sweep: Sweep) -> None:
        with self._lock:
            s = self._stats
            self._latest = sweep
            self._stats = LidarStats(
                s.packets, s.sweeps + 1, s.bad_packets, s.last_packet_time, sweep.time, s.last_error
            )
            self._new_sweep.notify_all()

    # -- LidarSource ----------------------------------------------------------------------------
    def start(self) -> None:
        """Open the source and start its reader thread (no-op when already running)."""
        if self._thread is not None and self._thread.is_alive():
            return
        self._stop.clear()
        self._open()
        self._thread = threading.Thread(target=self._guarded_run, name=self.name, daemon=True)
        self._thread.start()

    def _guarded_run(self) -> None:
        try:
            self._run(self._stop)
        except Exception as e:  # the reader must never die silently; record why it stopped
            self._count_bad(f"reader stopped: {type(e).__name__}: {e}")

    def stop(self) -> None:
        """Stop the reader thread and close the source; safe to call twice."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=5.0)
        self._thread = None
        self._close()

    @property
    def running(self) -> bool:
        """True while the reader thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def latest_sweep(self) -> Sweep | None:
        """Newest complete sweep, or None before the first one."""
        with self._lock:
            return self._latest

    def wait_for_sweep(self, after: int = 0, timeout: float = 5.0) -> Sweep | None:
        """Block until more than `after` sweeps have completed (or timeout); the newest or None."""
        with self._new_sweep:
            self._new_sweep.wait_for(lambda: self._stats.sweeps > after, timeout=timeout)
            return self._latest if self._stats.sweeps > after else None

    def stats(self) -> LidarStats:
        """A snapshot of the counters."""
        with self._lock:
            return self._stats

    def __enter__(self) -> ThreadedSource:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def sweep_to_scan(
    sweep: Sweep,
    state: VehicleState,
    extrinsic_rotation: np.ndarray | None = None,
    extrinsic_translation: np.ndarray | None = None,
) -> Scan:
    """World `Scan` of a sensor-frame sweep: body pose (state) composed with the mount.

    extrinsic_rotation (3, 3) sensor->body and extrinsic_translation (3,) m, the sensor origin in
    the body frame (defaults: identity, zero). Scan.rotation = R_wb R_bs, origin = p_wb + R_wb t_bs.
    """
    r_bs = np.eye(3) if extrinsic_rotation is None else np.asarray(extrinsic_rotation, float)
    t_bs = (
        np.zeros(3) if extrinsic_translation is None else np.asarray(extrinsic_translation, float)
    )
    if r_bs.shape != (3, 3) or t_bs.shape != (3,):
        raise ValueError("extrinsic_rotation must be (3, 3) and extrinsic_translation (3,)")
    r_wb = state.rotation
    return Scan(
        time=float(sweep.time),
        origin=np.asarray(state.position, dtype=np.float64) + r_wb @ t_bs,
        rotation=r_wb @ r_bs,
        directions=np.asarray(sweep.directions, dtype=np.float64),
        ranges=np.asarray(sweep.ranges, dtype=np.float64),
        hit=np.asarray(sweep.hit, dtype=bool),
        max_range=float(sweep.max_range),
    )
