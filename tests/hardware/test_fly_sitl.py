"""`wolf fly` end to end against `wolf sitl` launched as a process (issue 6, section 6).

Each test starts `python -m wolf_cli.main sitl` on free loopback ports with a small scene, flies
through the real MAVSDK client (in process, so a planner can be made to misbehave), and asserts
what the VEHICLE did: its own event lines (arming, modes, touchdown, disarm, failsafes) and the
telemetry the companion received, beside the companion's decision log. The sitl is always
stopped in a finally block.
"""

from __future__ import annotations

import importlib.util
import json
import re
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from hardware import flight
from hardware.flight import FlightConfig, fly
from hardware.lidar import PACKET_SIZE
from hardware.safety import SafetyConfig, SafetySupervisor, SetpointFilter
from wolf_planner.stream import SetpointStream
from wolf_planner.types import Setpoint
from wolf_planner.voxel_map import box_room_scan, mid360_like_directions

pytestmark = pytest.mark.slow

READY_TIMEOUT = 120.0  # s for `wolf sitl` to load MuJoCo and bind (a loaded 2-core machine)
# s a planning cycle (the first one above all) may take on a loaded machine: the planner
# watchdog still brakes after 0.5 s (a stale setpoint's feed-forward would carry the drone on),
# but a hold may last this long before the companion lands
SLOW_CYCLE = 15.0
# s a hold may last in a flight without faults before the companion lands: beyond any slow cycle
NO_FAULT_HOLD = 600.0
# poses recorded in a hold after its first second: the flight loop records at 10 Hz, a loaded
# machine slows it to a few Hz; this many show the hold stayed in place
HOLD_SAMPLES = 5
EVENT = re.compile(r"^\[\s*([0-9.]+)\]\s+(.*)$")


def free_udp_port() -> int:
    """A loopback UDP port that nobody is bound to right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rooms_scene(path: Path, rooms: int = 2) -> Path:
    """`rooms` 6 x 8 x 3 m rooms in a row along x, 2.4 m doors between them, start in the first
    room at (-3, 0, 1.2) m; written as a WOLF MJCF (box and start in its metadata)."""
    from wolf_sim.scenes.builder import Layout
    from wolf_sim.scenes.registry import scene_from_layout

    x1 = -6.0 + 6.0 * rooms
    lay = Layout(np.array([-6.0, -4.0, 0.0]), np.array([x1, 4.0, 3.0]), np.array([-3.0, 0.0, 1.2]))
    lay.add_aabb((-6.3, -4.3, -0.3), (x1 + 0.3, 4.3, 0.0))
    lay.add_aabb((-6.3, -4.3, 3.0), (x1 + 0.3, 4.3, 3.3))
    lay.add_enclosure()
    for k in range(1, rooms):
        x = -6.0 + 6.0 * k
        lay.add_aabb((x - 0.1, -4.0, 0.0), (x + 0.1, -1.2, 3.0))
        lay.add_aabb((x - 0.1, 1.2, 0.0), (x + 0.1, 4.0, 3.0))
    scene = scene_from_layout(lay, f"rooms{rooms}", "test", 0, start=np.array([-3.0, 0, 1.2, 0]))
    path.write_text(scene.mjcf)
    return path


class Sitl:
    """`wolf sitl` as a subprocess on free ports; `lines` collects its output as it comes."""

    def __init__(self, scene: Path, *extra: str, duration: float = 240.0) -> None:
        self.mavlink_port = free_udp_port()  # where the vehicle sends (the client listens)
        self.lidar_port = free_udp_port()
        cmd = [
            sys.executable, "-m", "wolf_cli.main", "sitl", "--scene", str(scene),
            "--mavlink-target", f"127.0.0.1:{self.mavlink_port}",
            "--mavlink-bind", "127.0.0.1:0",
            "--lidar", f"127.0.0.1:{self.lidar_port}",
            "--duration", str(duration), *extra,
        ]  # fmt: skip
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self._ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._ready.wait(READY_TIMEOUT)
        ready = next((line for line in self.lines if "wolf sitl: ready" in line), None)
        if ready is None or self.proc.poll() is not None:
            self.stop()
            raise AssertionError("wolf sitl did not start:\n" + "\n".join(self.lines[-20:]))
        self.vehicle_port = int(re.search(r"MAVLink [0-9.]+:(\d+) ->", ready).group(1))
        self.t_ready = time.monotonic()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if "wolf sitl: ready" in line:
                self._ready.set()
        self._ready.set()

    @property
    def connect(self) -> str:
        return f"udpin://127.0.0.1:{self.mavlink_port}"

    @property
    def lidar(self) -> str:
        return f"velodyne://127.0.0.1:{self.lidar_port}"

    def events(self) -> list[tuple[float, str]]:
        """(vehicle time s, text) of the vehicle's event lines so far."""
        out = []
        for line in list(self.lines):
            m = EVENT.match(line)
            if m:
                out.append((float(m.group(1)), m.group(2)))
        return out

    def first(self, pattern: str) -> tuple[float, str] | None:
        """The first event whose text matches the regex `pattern`."""
        for t, text in self.events():
            if re.search(pattern, text):
                return t, text
        return None

    def stop(self) -> str:
        """SIGTERM, wait, kill if needed; returns the final summary line ('' if none)."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(10)
        ends = [
            line for line in self.lines if line.startswith("wolf sitl: ") and "ready" not in line
        ]
        return ends[-1] if ends else ""


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("scenes")
    return {"two": rooms_scene(d / "two.xml", 2), "four": rooms_scene(d / "four.xml", 4)}


@pytest.fixture(scope="module", autouse=True)
def warm_planner():
    """Load the planner's compiled kernels once (the numba cache) before any vehicle runs, so the
    flights' own warm-up is short and their timing does not depend on a cold cache."""
    rng = np.random.default_rng(0)
    scan = box_room_scan(
        np.array([0.0, 0.0, 1.2]), (-4.0, -3.0, 0.0), (4.0, 3.0, 3.0),
        mid360_like_directions(4000, rng),
    )  # fmt: skip
    ex = SetpointStream((-4.0, -3.0, 0.0), (4.0, 3.0, 3.0), "epic")
    from wolf_planner.types import VehicleState

    state = VehicleState(0.0, np.array([0.0, 0.0, 1.2]), np.zeros(3))
    for i in range(3):
        ex.step(0.2 * i, state, scan if i == 0 else None)
    import mavsdk  # noqa: F401 (load the library once)


def flight_config(sitl: Sitl, box, **kw) -> FlightConfig:
    """A short flight with the geometric planner (the world model is not the point here)."""
    base = dict(
        box_min=box[0], box_max=box[1], connect=sitl.connect, lidar=sitl.lidar,
        planner="epic", vmax=1.5, max_time=40.0,
    )  # fmt: skip
    base.update(kw)
    return FlightConfig(**base)


def end_exploration_when(monkeypatch, when, reason: str) -> None:
    """The exploration ends as `finished` (reason `reason`) once `when(stream)` holds, or when
    the planner itself finishes: a scripted flight ends on what it did, never on a clock."""
    real_finished, real_reason = SetpointStream.finished, SetpointStream.finish_reason
    monkeypatch.setattr(
        SetpointStream, "finished", property(lambda s: when(s) or real_finished.fget(s))
    )
    monkeypatch.setattr(
        SetpointStream,
        "finish_reason",
        property(lambda s: reason if when(s) else real_reason.fget(s)),
    )


def decisions(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]


def hold_that_landed(out: Path, *causes: str) -> tuple[dict, dict]:
    """(the first record of the hold that ended in the landing whose reason names one of
    `causes`, the land transition). A hold may already be on for a slow planning cycle when the
    fault comes: the fault then shows as a change of the hold's causes, not as a transition."""
    rec = [r for r in decisions(out) if r["event"] in ("transition", "hold_reason")]
    land = next(
        i for i, r in enumerate(rec) if r["event"] == "transition" and r["action"] == "land"
    )
    start = max((i for i in range(land) if rec[i]["action"] == "continue"), default=-1) + 1
    named = [r for r in rec[start:land] if any(c in r["reason"] for c in causes)]
    assert named, [(r["time"], r["action"], r["reason"]) for r in rec]
    return named[0], rec[land]


def offboard_time(sitl: Sitl) -> float:
    """Vehicle time at which the vehicle entered OFFBOARD (the exploration's start)."""
    ev = sitl.first(r"mode \w+ -> offboard")
    assert ev is not None, "the vehicle never entered OFFBOARD:\n" + "\n".join(sitl.lines)
    return ev[0]


def assert_landed_and_disarmed(sitl: Sitl, after: float = 0.0) -> tuple[float, np.ndarray]:
    """The vehicle's own events show a touchdown and a disarm after vehicle time `after`;
    returns (disarm time, touchdown position)."""
    events = [(t, e) for t, e in sitl.events() if t >= after]
    touch = [(t, e) for t, e in events if e.startswith("touchdown at")]
    disarm = [(t, e) for t, e in events if e.startswith("disarmed")]
    log = "\n".join(sitl.lines[-40:])
    assert touch, f"no touchdown after t={after:.1f}:\n{log}"
    assert disarm and disarm[-1][0] >= touch[0][0], f"not disarmed after landing:\n{log}"
    pos = np.array([float(v) for v in re.findall(r"-?[0-9.]+", touch[-1][1].split("at", 1)[1])])
    return disarm[-1][0], pos


# ----------------------------------------------------------------------------- the must-shows


def test_fly_explores_the_small_scene_and_lands_despite_garbage(scenes, tmp_path, monkeypatch):
    """(a) + (e): a short exploration through MAVSDK completes and lands, while garbage UDP hits
    the LiDAR port and malformed MAVLink hits the vehicle's port.

    The exploration ends on what the flight did, not on elapsed time: once the vehicle is
    `explore_reach` m from where its stream started (through the door) after `explore_cycles`
    planning cycles, or when the planner finishes; max_time only bounds a flight that never gets
    there (at load 12 the cycles took 1.2 s on average and 40 s of flight covered 2.6 m)."""
    explore_reach, explore_cycles = 4.0, 20
    start: dict[int, np.ndarray] = {}  # per stream (the flight's warm-up uses its own)
    reach: dict[int, float] = {}
    real_step = SetpointStream.step

    def measuring_step(self, now, state, scan):
        p = np.asarray(state.position, dtype=float)
        d = float(np.linalg.norm((p - start.setdefault(id(self), p))[:2]))
        reach[id(self)] = max(reach.get(id(self), 0.0), d)
        return real_step(self, now, state, scan)

    def explored(self) -> bool:
        return reach.get(id(self), 0.0) >= explore_reach and self.cycles >= explore_cycles

    monkeypatch.setattr(SetpointStream, "step", measuring_step)
    end_exploration_when(monkeypatch, explored, "explored enough")
    sitl = Sitl(scenes["two"], duration=900.0)  # outlasts max_time however slow the start
    out = tmp_path / "run"
    stop = threading.Event()
    sent = {"lidar": 0, "vehicle": 0}

    def garbage() -> None:
        rng = np.random.default_rng(1)
        good = b"\xfd\x09\x00\x00\x07\xff\xbe\x00\x00\x00"  # a MAVLink 2 header, then junk
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.wait(0.05):
                n = int(rng.choice([PACKET_SIZE, 17, 600, 1500]))
                s.sendto(rng.bytes(n), ("127.0.0.1", sitl.lidar_port))
                sent["lidar"] += 1
                junk = good + rng.bytes(int(rng.integers(1, 40)))
                s.sendto(junk, ("127.0.0.1", sitl.vehicle_port))
                sent["vehicle"] += 1

    injector = threading.Thread(target=garbage, daemon=True)
    try:
        # no fault here: a planner starved by a busy machine may hold the vehicle, however long,
        # but must not make it land (a 16 s hold on a loaded CI machine once did at SLOW_CYCLE)
        cfg = flight_config(
            sitl,
            ((-6, -4, 0), (6, 4, 3)),
            max_time=300.0,
            safety=SafetyConfig(hold_before_land=NO_FAULT_HOLD),
        )
        t0 = time.monotonic()
        injector.start()
        metrics = fly(cfg, out, progress=False)
        wall = time.monotonic() - t0
        stop.set()
        injector.join(5)
        disarm_t, touchdown = assert_landed_and_disarmed(sitl, offboard_time(sitl))
    finally:
        stop.set()
        summary = sitl.stop()
    print(f"flight wall time {wall:.1f} s, metrics {metrics['termination']}")
    assert metrics["termination"] in ("finished", "time_limit"), metrics["termination_reason"]
    assert metrics["path_length_m"] > 3.0  # it flew (through the door to the second room)
    assert metrics["known_cells"] > 10000
    v = metrics["vehicle"]  # what the companion last heard
    assert v["landed"] and not v["armed"]
    assert touchdown[2] < 0.2 and metrics["collisions"] == 0
    # the vehicle's own record: armed once, took off, OFFBOARD, a LAND command, disarmed
    assert sitl.first(r"^armed") and sitl.first(r"mode hold -> takeoff")
    assert sitl.first(r"mode offboard -> land")
    assert not sitl.first(r"failsafe|COLLISION")
    # garbage was dropped and counted on both sides, and the flight went on
    assert metrics["lidar"]["bad_packets"] >= 0.5 * sent["lidar"] > 0
    assert metrics["lidar"]["sweeps"] > 50
    malformed = int(re.search(r"malformed datagrams (\d+)", summary).group(1))
    assert malformed >= 0.5 * sent["vehicle"] > 0
    # the run folder
    for name in ("config.json", "metrics.json", "mission.h5", "trajectory.png", "decisions.jsonl",
                 "scans.h5", "vehicle.tlog", "mission.log"):  # fmt: skip
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    with h5py.File(out / "mission.h5") as f:
        assert f["pose"].shape[1] == 7 and f["setpoint"].shape[1] == 10
        assert f["pose"].shape[0] > 100 and f["setpoint_sent"][:].any()
        assert f["planning_events"].shape[0] > 10
        assert np.nanmax(f["pose"][:, 2]) > 1.0  # flew at height
    from pymavlink import mavutil  # the MAVSDK backend's tlog reads back as a standard tlog

    tlog = mavutil.mavlink_connection(str(out / "vehicle.tlog"))
    kinds = set()
    while (msg := tlog.recv_msg()) is not None:
        kinds.add(msg.get_type())
    assert {"HEARTBEAT", "LOCAL_POSITION_NED", "SET_POSITION_TARGET_LOCAL_NED"} <= kinds, kinds
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["termination"] == metrics["termination"]
    assert set(saved["timing_ms"]) >= {"mapping", "frontiers", "trajectory"}
    # planned in the planner process, every cycle's wall time recorded
    assert saved["planner_process"] and saved["planner_cycle_s"]["count"] >= 10
    assert saved["planner_cycle_s"]["max"] >= saved["planner_cycle_s"]["mean"] > 0


def test_heartbeat_loss_holds_then_lands(scenes, tmp_path):
    """(b): the vehicle stops sending HEARTBEATs mid-exploration (telemetry goes on): the
    companion holds (brake in OFFBOARD), then commands a landing; the vehicle lands and disarms."""
    stop_after = 8.0  # s after the vehicle first enters OFFBOARD, however long that takes
    sitl = Sitl(
        scenes["four"], "--fault-clock", "offboard", "--heartbeat-stop-after", str(stop_after)
    )
    out = tmp_path / "run"
    try:
        # a slow first plan's hold must not land before the fault: holds may last SLOW_CYCLE
        safety = SafetyConfig(hold_before_land=SLOW_CYCLE)
        cfg = flight_config(sitl, ((-6, -4, 0), (18, 4, 3)), max_time=120.0, safety=safety)
        metrics = fly(cfg, out, progress=False)
        t_fault = offboard_time(sitl) + stop_after
        disarm_t, touchdown = assert_landed_and_disarmed(sitl, t_fault)
    finally:
        sitl.stop()
    assert metrics["termination"] == "aborted"
    fault, land = hold_that_landed(out, "heartbeat", "link")  # held for the link, then landed
    land_t = sitl.first(r"-> land")[0]
    assert land_t > t_fault + 3.0  # held first (the link counts as lost after 3 s)
    # while holding, the vehicle stayed near where the hold began
    with h5py.File(out / "mission.h5") as f:
        t, pose = f["time"][:], f["pose"][:]
    during = pose[(t > fault["time"] + 1.0) & (t < land["time"])]
    assert len(during) >= HOLD_SAMPLES
    assert np.ptp(during[:, 0]) < 1.0 and np.ptp(during[:, 1]) < 1.0
    assert touchdown[2] < 0.2


def test_lidar_stream_stop_holds_then_lands(scenes, tmp_path):
    """(d): the LiDAR goes silent mid-exploration: the companion holds in place (the map would go
    stale), then lands; the vehicle lands and disarms."""
    stop_after = 8.0  # s after the vehicle first enters OFFBOARD, however long that takes
    sitl = Sitl(scenes["four"], "--fault-clock", "offboard", "--lidar-stop-after", str(stop_after))
    out = tmp_path / "run"
    try:
        # a slow first plan's hold must not land before the fault: holds may last SLOW_CYCLE
        safety = SafetyConfig(hold_before_land=SLOW_CYCLE)
        cfg = flight_config(sitl, ((-6, -4, 0), (18, 4, 3)), max_time=120.0, safety=safety)
        metrics = fly(cfg, out, progress=False)
        t_fault = offboard_time(sitl) + stop_after
        _, touchdown = assert_landed_and_disarmed(sitl, t_fault)
    finally:
        sitl.stop()
    assert metrics["termination"] == "aborted" and "no scan" in metrics["abort_reason"]
    fault, land = hold_that_landed(out, "no scan")  # held for the LiDAR, then landed
    # the vehicle: OFFBOARD until our LAND (no PX4 failsafe), then down and disarmed
    land_t, text = sitl.first(r"mode offboard -> land")
    assert land_t > t_fault + 2.0 and not sitl.first(r"failsafe")
    assert metrics["vehicle"]["landed"] and not metrics["vehicle"]["armed"]
    with h5py.File(out / "mission.h5") as f:
        t, pose = f["time"][:], f["pose"][:]
    during = pose[(t > fault["time"] + 1.0) & (t < land["time"])]
    assert len(during) >= HOLD_SAMPLES and np.ptp(during[:, :3], axis=0).max() < 0.6
    assert touchdown[2] < 0.2


def test_planner_hang_holds_and_fence_clamps(scenes, tmp_path, monkeypatch):
    """(c) + (f): a planner that first pushes setpoints out through the geofence, then blocks.
    The filter clamps onto the box (the vehicle stays inside the fence; the vehicle's own, wider
    geofence never trips); the hang makes the companion hold in place in OFFBOARD; the flight
    then resumes and lands.

    Each phase of the script ends on what the flight did, never on elapsed time (a loaded
    machine flies the same script more slowly): the run-away lasts until the filter has clamped
    `clamps` setpoints and the vehicle has reached the box's edge; the hang lasts until the
    supervisor has held for `held` s of its own clock over `hold_ticks` of its ticks; the planner
    declares itself finished `resume` s after the hang."""
    clamps, held, hold_ticks, resume = 20, 2.0, 8, 2.0
    box = ((-6.0, -2.5, 0.0), (18.0, 2.5, 3.0))
    margin = 0.5
    fence_y = box[1][1] + margin  # 3.0 m, 1 m from the walls at y = +-4
    sitl = Sitl(scenes["four"], f"--geofence=-7,{-fence_y - 0.5},-1,19,{fence_y + 0.5},4")
    out = tmp_path / "run"
    seen = {"clamped": 0, "now": -np.inf, "action": None, "hold": None, "ticks_held": 0}
    phase = {"name": "explore"}
    first_step: dict[int, float] = {}  # per explorer (the flight's warm-up uses its own)

    real_apply = SetpointFilter.apply

    def counting_apply(self, setpoint, state):
        result = real_apply(self, setpoint, state)
        seen["clamped"] = self.clamped_fence
        return result

    real_update = SafetySupervisor.update

    def watched_update(self, now, *args, **kwargs):
        decision = real_update(self, now, *args, **kwargs)
        seen["now"], seen["action"] = now, decision.action
        stale = decision.action == "hold" and "no plan for" in decision.reason
        if stale and decision.changed and phase["name"] == "hang" and seen["hold"] is None:
            seen["hold"] = now  # the hold the hang caused (it began flying on: see below)
        if seen["hold"] is not None and now > seen["hold"] + 0.6:
            seen["ticks_held"] += 1
        return decision

    def hang() -> None:
        """Block (MAVSDK keeps resending the last setpoint) until the supervisor has held."""
        phase["hang"] = [seen["now"], None]
        deadline = time.monotonic() + 60.0  # a hold that never comes fails the asserts below
        while time.monotonic() < deadline:
            h = seen["hold"]
            if h is not None and seen["now"] - h >= held and seen["ticks_held"] >= hold_ticks:
                break
            time.sleep(0.02)
        phase["hang"][1] = seen["now"]

    real_step = SetpointStream.step

    def misbehaving_step(self, now, state, scan):
        sp = real_step(self, now, state, scan)
        t = now - first_step.setdefault(id(self), now)
        name = phase["name"]
        if name == "explore" and t >= 3.0:
            name = phase["name"] = "runaway"
        if name == "runaway":
            at_edge = state.position[1] >= box[1][1] - 0.3
            if seen["clamped"] >= clamps and at_edge:
                phase["name"], phase["back_at"] = "back", t
            else:  # run away to +y, 2.5 m ahead of the vehicle
                p = np.asarray(state.position, dtype=float) + np.array([0.0, 2.5, 0.0])
                v = np.array([0.0, 1.0, 0.0])
                return Setpoint(position=p, velocity=v, yaw=sp.yaw, time=now)
        # hang while flying on: a slow cycle's hold must be over, or the hang would extend it
        if name == "back" and t >= phase["back_at"] + 2.0 and seen["action"] == "continue":
            phase["name"] = "hang"
            hang()
            phase["name"], phase["resumed_at"] = "resumed", t
        if name == "resumed" and t >= phase["resumed_at"] + resume:
            phase["name"] = "done"
        return sp

    monkeypatch.setattr(SetpointFilter, "apply", counting_apply)
    monkeypatch.setattr(SafetySupervisor, "update", watched_update)
    monkeypatch.setattr(SetpointStream, "step", misbehaving_step)
    # the script's end ends the exploration
    end_exploration_when(monkeypatch, lambda s: phase["name"] == "done", "script done")
    try:
        # the hang must trip the 0.5 s planner watchdog, but a slow cycle's hold must not land
        safety = SafetyConfig(fence_margin=margin, hold_before_land=SLOW_CYCLE)
        # max_time only bounds a script that never completes; the script ends the flight
        cfg = flight_config(sitl, box, max_time=120.0, safety=safety)
        metrics = fly(cfg, out, progress=False)
        assert_landed_and_disarmed(sitl, offboard_time(sitl))
    finally:
        sitl.stop()
    assert phase["name"] == "done", phase
    assert metrics["termination"] == "finished", metrics["termination_reason"]
    assert metrics["termination_reason"] == "script done"
    # fence: setpoints were clamped onto it and the vehicle never left it
    assert metrics["safety"]["filter"]["clamped_fence"] >= clamps
    with h5py.File(out / "mission.h5") as f:
        t, pose = f["time"][:], f["pose"][:]
        # the rows sent (a row recorded while landing is the planner's, unfiltered and unsent)
        sent = f["setpoint"][:][f["setpoint_sent"][:].astype(bool)]
    assert np.max(sent[:, 1]) <= box[1][1] + 1e-6  # every sent setpoint inside the box
    assert np.max(pose[:, 1]) > box[1][1] - 0.5  # the vehicle did go to the box's edge...
    assert np.max(pose[:, 1]) < fence_y  # ...and never out through the fence
    assert metrics["max_distance_outside_box_m"] < margin
    assert not sitl.first(r"failsafe|geofence")
    # hang: a hold for a stale planner while it blocked, in OFFBOARD, in place; then resumed
    h0, h1 = phase["hang"]
    tr = [r for r in decisions(out) if r["event"] == "transition"]
    holds = [r for r in tr if r["action"] == "hold" and "no plan for" in r["reason"]
             and h0 < r["time"] <= h1]  # fmt: skip
    assert holds, [(r["time"], r["action"], r["reason"]) for r in tr]
    after = [r for r in tr if r["time"] > holds[0]["time"]]
    assert after and after[0]["action"] == "continue" and after[0]["time"] > h1, after[:3]
    # in place: within 1 m (flying on along the stale setpoint through the >= 2 s hang would
    # carry it metres away). It brakes onto the point latched when the hold began; under load
    # the hold setpoint reaches it late, so it overshoots (0.55 m seen at load 8), then returns
    during = pose[(t > holds[0]["time"] + 0.5) & (t < h1)]
    assert len(during) > HOLD_SAMPLES and np.ptp(during[:, :3], axis=0).max() < 1.0
    modes = [text for tv, text in sitl.events() if "mode" in text and tv > 0]
    assert modes.index(next(m for m in modes if m.endswith("-> offboard"))) == len(modes) - 2
    assert modes[-1] == "mode offboard -> land"  # OFFBOARD all along, until our landing


def test_pymavlink_backend_flies_the_sitl(scenes):
    """The pymavlink backend on the real test vehicle: arm, take off, OFFBOARD, move 1.5 m, land."""
    from hardware.backends import BackendConfig, open_backend

    sitl = Sitl(scenes["two"], "--no-lidar")
    try:
        backend = open_backend("pymavlink", sitl.connect, None, BackendConfig(connect_timeout=20))
        try:
            backend.wait_for_telemetry(10.0)
            assert backend.wait_for(lambda s: s.armable and s.home_position_ok, 20.0)
            start = backend.state().position.copy()
            assert backend.arm() and backend.wait_for(lambda s: s.armed, 5.0)
            assert backend.takeoff(1.5)
            assert backend.wait_for(lambda s: s.landed_known and not s.landed, 10.0)
            deadline = time.monotonic() + 15.0
            while backend.state().position[2] < start[2] + 1.2 and time.monotonic() < deadline:
                time.sleep(0.05)
            hover = backend.state()
            assert hover.position[2] > start[2] + 1.2
            assert backend.start_offboard(Setpoint.hold(hover))
            goal = hover.position + np.array([1.5, 0.0, 0.0])
            for k in range(1, 61):  # 3 s ramp at 20 Hz
                p = hover.position + (goal - hover.position) * min(1.0, k / 40)
                backend.send_setpoint(Setpoint(position=p, yaw=hover.yaw))
                time.sleep(0.05)
            deadline = time.monotonic() + 10.0
            while np.linalg.norm(backend.state().position - goal) > 0.2:
                assert time.monotonic() < deadline, backend.state().position
                time.sleep(0.05)
            assert backend.status().flight_mode == "offboard"
            assert backend.land()
            assert backend.wait_for(lambda s: s.landed and not s.armed, 30.0)
            final = backend.state().position
            stats = backend.link_stats()
        finally:
            backend.close()
    finally:
        sitl.stop()
    assert np.linalg.norm(final[:2] - goal[:2]) < 0.3  # landed where it was sent
    assert stats["setpoints_sent"] > 40 and stats["bad_messages"] == 0
    assert sitl.first(r"mode hold -> offboard") and sitl.first(r"-> land")
    assert sitl.first(r"^disarmed")


def test_dry_run_plans_on_live_data_and_sends_nothing(scenes, tmp_path, monkeypatch, capsys):
    rerun = importlib.util.find_spec("rerun") is not None  # with the extra: `--rerun` too
    """`wolf fly --dry-run` (the CLI's argument path, as a user runs it): plans on the vehicle's
    telemetry and scans and logs what it would send; the vehicle is never armed, never changes
    mode. The run ends once it has filtered `filtered` setpoints and planned `cycles` cycles
    (or the planner has run out of viewpoints: it does, seeing all from the ground), however long
    a loaded machine takes, not after a fixed time; until then the explorer's own finish is held
    back, so the end is always this script's."""
    from wolf_cli.main import main

    cycles, filtered = 10, 100
    count = {"filtered": 0}
    real_apply = SetpointFilter.apply

    def counting_apply(self, setpoint, state):
        count["filtered"] += 1
        return real_apply(self, setpoint, state)

    real_finished = SetpointStream.finished

    def enough(explorer) -> bool:
        planned = explorer.cycles >= cycles or real_finished.fget(explorer)
        return planned and count["filtered"] >= filtered

    real_fly = flight.fly

    def patient_fly(config, out_dir, progress=True, view=None):
        """The CLI's config with the patience a loaded machine needs (a dry run flies nothing,
        so a stale plan needs no brake either)."""
        slow = replace(config.safety, planner_timeout=SLOW_CYCLE, hold_before_land=SLOW_CYCLE)
        count["flights"] = count.get("flights", 0) + 1
        return real_fly(replace(config, safety=slow), out_dir, progress, view=view)

    monkeypatch.setattr(SetpointFilter, "apply", counting_apply)
    monkeypatch.setattr(SetpointStream, "finished", property(enough))
    monkeypatch.setattr(SetpointStream, "finish_reason", property(lambda e: "enough planned"))
    monkeypatch.setattr(flight, "fly", patient_fly)  # `wolf fly` imports it when it runs
    sitl = Sitl(scenes["two"])
    out = tmp_path / "dry"
    try:
        code = main([
            "fly", "--dry-run", "--quiet", "--connect", sitl.connect, "--lidar", sitl.lidar,
            "--box=-6,-4,0,6,4,3", "--planner", "nearest", "--max-time", "240",
            "--out", str(out), *(["--rerun"] if rerun else []),
        ])  # fmt: skip
    finally:
        sitl.stop()
    stdout = capsys.readouterr().out
    assert code == 0 and count["flights"] == 1, stdout
    assert "finished" in stdout and "disarmed" in stdout, stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["mode"] == "dry_run" and metrics["termination_reason"] == "enough planned"
    assert metrics["setpoints"]["sent"] == 0 and metrics["setpoints"]["would_send"] >= filtered
    assert metrics["known_cells"] > 1000 and metrics["planning_cycles"] >= 2  # a finish takes 2
    assert not metrics["vehicle"]["armed"] and metrics["vehicle"]["landed"]
    assert not [r for r in decisions(out) if r["event"] == "command"]
    with h5py.File(out / "mission.h5") as f:
        assert f["setpoint"].shape[0] >= 20 and not f["setpoint_sent"][:].any()
    # the vehicle itself: no arming, no mode change, still on the ground where it started
    assert not sitl.first(r"armed|mode |liftoff|takeoff")
    if rerun:  # the flight's Rerun recording: the measured map, the plan and the pose
        from wolf_view.rerun_log import entity_paths

        rows = entity_paths(out / "recording.rrd")
        assert {"/world/drone", "/world/scan", "/world/frontiers/measured", "/world/tour",
                "/stats/known_cells"} <= set(rows), rows  # fmt: skip
        assert any(p.startswith("/world/map/occupied/") for p in rows)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--box", "1,2,3"], "--box: expected 6 numbers"),
        (["--box=0,0,0,-1,1,1"], "min < max"),
        (["--box=0,0,0,1,1,1", "--connect", "udp://x:1"], "bad connection URL"),
        (["--box=0,0,0,1,1,1", "--planner", "astar"], "unknown planner 'astar'"),
        (["--box=0,0,0,1,1,1", "--planner", "wolf-oracle"], "cannot fly"),
        (["--box=0,0,0,1,1,1", "--backend", "ros"], "unknown backend 'ros'"),
        (["--box=0,0,0,1,1,1", "--lidar", "laser://x"], "lidar URL"),
        (["--box=0,0,0,1,1,1", "--vmax", "0"], "--vmax must be > 0"),
    ],
)
def test_fly_user_mistakes_are_one_line_errors(args, message, capsys):
    from wolf_cli.main import main

    try:
        code = main(["fly", *args])
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    assert code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("wolf fly: error: ") and message in lines[-1], lines
    assert not any("Traceback" in line for line in lines)
