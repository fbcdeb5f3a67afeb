"""Simulator-core benchmark: LiDAR rays/s, physics + controller and full-loop real-time factors.

Per eval scene (garage, kth, tunnel by default), all in one process so the numbers compare:

1. LiDAR: ms per scan and rays/s of `Lidar.scan` (pattern, rotation, ray cast, noise and
   dropout) and of the bare `Lidar.cast`, from the scene's start and a few seeded random free
   poses (cells reachable from the start at its height, >= 1 m from geometry). Median over
   `--scans` timed scans per pose after `--warmup` untimed ones, pooled over the poses. The
   simulator's `Lidar` (`raycast.BoxCaster` on box-only scenes) and the reference
   `Lidar(accelerate=False)` (`mj_multiRay`) run interleaved on the same scans; their ratio
   and whether every hit, range, geom id and distance agreed are printed.
2. Physics + controller: `SimWorld` + `SE3Controller` (2 ms physics step), hovering at the start
   and flying a slow circle (r 0.5 m, 0.5 m/s) with setpoints streamed at 100 Hz and
   `propagate_setpoint` at every control step, controller every step (control_decimation 1) and
   every 2nd step (control_decimation 2); also `SimWorld.step` alone (no controller) for
   reference. Real-time factor = sim seconds per wall second. Then us per call of
   `SE3Controller.compute` and `propagate_setpoint` against their numpy reference
   (`wolf_sim.controller_reference`) on the same recorded circle-flight inputs.
3. Full loop: `SimBackend.spin` (controller every step, 10 Hz LiDAR *and* ground-truth coverage
   updates of both voxel sizes) on the same circle; the LiDAR share of the wall time is shown.

Targets (simulator-core issue, section 7): LiDAR >= 1.5 M rays/s on garage (mid360),
physics + controller >= 20x real time, with LiDAR (full loop) >= 5x real time. Wall-clock and
process-CPU figures are both printed; on a shared (busy) machine the CPU figure is the steadier
one, the pass/fail marks use the wall figure and show the CPU mark beside it.

    python benchmarks/sim_bench.py [--scenes garage,kth,tunnel] [--patterns mid360,vlp16,os64]
        [--seconds 5] [--repeats 3] [--scans 10] [--poses 4] [--json out.json]

Building a `SimBackend` (coverage ground truth) takes a few seconds per scene and is not timed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import dataclass

import mujoco
import numpy as np

from wolf_planner.types import Setpoint
from wolf_sim.backend import SimBackend, SimConfig
from wolf_sim.controller import SE3Controller, propagate_setpoint
from wolf_sim.controller_reference import reference_compute, reference_propagate
from wolf_sim.lidar import LIDAR_PATTERNS, Lidar, LidarConfig
from wolf_sim.scenes import SCENE_SETS, load_scene
from wolf_sim.scenes.free_space import random_free_poses
from wolf_sim.world import SimWorld

LIDAR_TARGET_RAYS_S = 1.5e6  # on garage, mid360
PHYSICS_TARGET_RTF = 20.0  # SimWorld + SE3Controller, control_decimation 1
FULL_TARGET_RTF = 5.0  # SimBackend.spin with 10 Hz LiDAR (+ coverage)
PHYSICS_DT = 0.002  # s
SETPOINT_RATE_HZ = 100.0  # planner setpoint stream
CIRCLE_RADIUS = 0.5  # m
CIRCLE_SPEED = 0.5  # m/s
POSE_CLEARANCE = 1.0  # m, random LiDAR poses keep this from geometry


# --------------------------------------------------------------------------------------------
# helpers


class Timer:
    """Wall (perf_counter) and process-CPU seconds of a block."""

    def __enter__(self) -> Timer:
        self._w, self._c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self._w
        self.cpu = time.process_time() - self._c


@dataclass(frozen=True)
class Circle:
    """A horizontal circle around `centre` (3,) at constant speed, starting at angle 0 (+x)."""

    centre: np.ndarray
    radius: float = CIRCLE_RADIUS
    speed: float = CIRCLE_SPEED

    @property
    def start(self) -> np.ndarray:
        """(3,) the circle's point at t = 0."""
        return self.centre + np.array([self.radius, 0.0, 0.0])

    def setpoint(self, t: float) -> Setpoint:
        """Flat outputs at time t (position, velocity, acceleration, jerk; yaw along the path)."""
        r, w = self.radius, self.speed / self.radius
        c, s = np.cos(w * t), np.sin(w * t)
        return Setpoint(
            position=self.centre + np.array([r * c, r * s, 0.0]),
            velocity=np.array([-r * w * s, r * w * c, 0.0]),
            acceleration=np.array([-r * w * w * c, -r * w * w * s, 0.0]),
            jerk=np.array([r * w**3 * s, -r * w**3 * c, 0.0]),
            yaw=float(np.arctan2(np.sin(w * t + np.pi / 2), np.cos(w * t + np.pi / 2))),
            yaw_rate=w,
            time=t,
        )


# --------------------------------------------------------------------------------------------
# 1. LiDAR


def bench_lidar(
    world: SimWorld, poses: np.ndarray, pattern: str, scans: int, warmup: int, seed: int
) -> dict:
    """Scan and bare-cast timings of one pattern over the poses (median of the pooled scans),
    for the simulator's `Lidar` (`raycast.BoxCaster` where it applies) and the reference
    `Lidar(accelerate=False)` (`mj_multiRay`), interleaved scan by scan on the same pose, with
    the same ray directions and RNG draws; `same` says whether every geom id and distance
    (within 1e-9 m) agreed."""
    cfg = LidarConfig(pattern=pattern)
    lidar = Lidar(world.model, world.lidar_site_id, cfg)
    ref = Lidar(world.model, world.lidar_site_id, cfg, accelerate=False)
    times: dict[str, list[float]] = {
        k: [] for k in ("scan", "scan_cpu", "cast", "ref_scan", "ref_cast")
    }
    per_pose, hits, same = [], [], True
    data = world.data
    for k, pose in enumerate(poses):
        world.reset(pose)
        for _ in range(warmup):
            lidar.scan(data, 0.0, np.random.default_rng(seed))
            ref.scan(data, 0.0, np.random.default_rng(seed))
        pose_w = []
        for i in range(scans):
            seed_i = seed + 1000 * k + i
            with Timer() as t:
                sc = lidar.scan(data, 0.0, np.random.default_rng(seed_i))
            times["scan"].append(t.wall)
            times["scan_cpu"].append(t.cpu)
            pose_w.append(t.wall)
            hits.append(float(np.mean(sc.hit)))
            with Timer() as t:
                sc_ref = ref.scan(data, 0.0, np.random.default_rng(seed_i))
            times["ref_scan"].append(t.wall)
            same &= bool(np.array_equal(sc.hit, sc_ref.hit))
            same &= bool(np.array_equal(sc.ranges, sc_ref.ranges))
            dirs_world = sc.directions_world
            with Timer() as t:
                dist, geomid = lidar.cast(data, dirs_world, sc.origin)
            times["cast"].append(t.wall)
            with Timer() as t:
                dist_ref, geomid_ref = ref.cast(data, dirs_world, sc.origin)
            times["ref_cast"].append(t.wall)
            same &= bool(np.array_equal(geomid, geomid_ref))
            same &= bool(np.all(np.abs(dist - dist_ref) <= 1e-9))
        per_pose.append(float(np.median(pose_w)))
    n = lidar.n_rays
    med = {k: float(np.median(v)) for k, v in times.items()}
    return {
        "pattern": pattern,
        "rays": n,
        "poses": len(poses),
        "scans_per_pose": scans,
        "caster": "BoxCaster" if lidar.caster is not None else "mj_multiRay",
        "scan_ms": 1e3 * med["scan"],
        "scan_cpu_ms": 1e3 * med["scan_cpu"],
        "cast_ms": 1e3 * med["cast"],
        "ref_scan_ms": 1e3 * med["ref_scan"],
        "ref_cast_ms": 1e3 * med["ref_cast"],
        "scan_speedup": med["ref_scan"] / med["scan"],
        "cast_speedup": med["ref_cast"] / med["cast"],
        "same": same,
        "rays_per_s": n / med["scan"],
        "rays_per_s_cpu": n / med["scan_cpu"] if med["scan_cpu"] > 0 else float("inf"),
        "cast_rays_per_s": n / med["cast"],
        "pose_scan_ms_min": 1e3 * min(per_pose),
        "pose_scan_ms_max": 1e3 * max(per_pose),
        "hit_fraction": float(np.mean(hits)),
    }


# --------------------------------------------------------------------------------------------
# 2. physics + controller


def bench_physics(world: SimWorld, mode: str, decimation: int, seconds: float) -> dict:
    """SimWorld + SE3Controller for `seconds` of sim time; hover at the start or fly the circle.

    decimation 0: no controller at all (rotors held at hover thrust), physics alone.
    Mirrors SimBackend.spin's control path: the setpoint is refreshed at 100 Hz, and at each
    control step propagated to the current time (<= 50 ms) before the controller runs.
    """
    scene = world.scene
    circle = Circle(np.asarray(scene.start[:3], dtype=float))
    if mode == "hover":
        world.reset(scene.start)
    else:
        world.reset(np.array([*circle.start, np.pi / 2]))
    ctrl = SE3Controller(world.quad)
    n = max(1, int(round(seconds / world.physics_dt)))
    sp_every = max(1, int(round(1.0 / (SETPOINT_RATE_HZ * world.physics_dt))))
    data = world.data
    sp = Setpoint.hold(world.state()) if mode == "hover" else circle.setpoint(0.0)
    max_err = 0.0  # m, max |position - reference| after the first 20 % of the run
    collided = False
    with Timer() as t:
        for k in range(n):
            if mode != "hover" and k % sp_every == 0:
                sp = circle.setpoint(float(data.time))
            if decimation and k % decimation == 0:
                tau = min(0.05, max(0.0, float(data.time) - sp.time))
                ref = propagate_setpoint(sp, tau)
                state = world.state()
                world.apply_motor_commands(ctrl.compute(state, ref))
                if k % sp_every == 0:  # cheap: reuse this state for the tracking error
                    err = float(np.linalg.norm(state.position - ref.position))
                    if k >= n // 5:  # after the initial transient (first 20 % of the run)
                        max_err = max(max_err, err)
            world.step()
            if not collided and world.in_collision():
                collided = True
    sim = n * world.physics_dt
    return {
        "mode": mode,
        "control_decimation": decimation,
        "sim_s": sim,
        "wall_s": t.wall,
        "cpu_s": t.cpu,
        "rtf": sim / t.wall,
        "rtf_cpu": sim / t.cpu if t.cpu > 0 else float("inf"),
        "us_per_step": 1e6 * t.wall / n,
        "max_track_err_m": max_err,
        "collided": collided,
    }


def max_abs_diff(a, b) -> float:
    """Largest |a - b| of two thrust arrays, or over two setpoints' vectors and yaw."""
    if isinstance(a, Setpoint):
        keys = ("position", "velocity", "acceleration", "jerk", "yaw")
        return max(max_abs_diff(getattr(a, k), getattr(b, k)) for k in keys)
    return float(np.max(np.abs(np.subtract(a, b))))


def bench_controller(world: SimWorld, seconds: float, repeats: int) -> list[dict]:
    """Per-call cost of `SE3Controller.compute` and `propagate_setpoint` against their numpy
    reference (`wolf_sim.controller_reference`), on the same recorded inputs.

    Flies the circle for `seconds` (controller every step, setpoints at 100 Hz), recording the
    setpoint, the propagation time and the propagated setpoint with the state at each control
    step; then times each implementation over all recorded calls, alternating `repeats` times
    (median per call), and reports the largest output difference.
    """
    circle = Circle(np.asarray(world.scene.start[:3], dtype=float))
    world.reset(np.array([*circle.start, np.pi / 2]))
    ctrl = SE3Controller(world.quad)
    n = max(1, int(round(seconds / world.physics_dt)))
    sp_every = max(1, int(round(1.0 / (SETPOINT_RATE_HZ * world.physics_dt))))
    calls = []  # (setpoint, tau, propagated setpoint, state)
    for k in range(n):
        if k % sp_every == 0:
            sp = circle.setpoint(float(world.data.time))
        tau = min(0.05, max(0.0, float(world.data.time) - sp.time))
        ref = propagate_setpoint(sp, tau)
        state = world.state()
        calls.append((sp, tau, ref, state))
        world.apply_motor_commands(ctrl.compute(state, ref))
        world.step()

    def per_call(fn) -> float:
        with Timer() as t:
            for call in calls:
                fn(*call)
        return t.wall / len(calls)

    variants = {
        "SE3Controller.compute": (
            lambda sp, tau, ref, state: ctrl.compute(state, ref),
            lambda sp, tau, ref, state: reference_compute(ctrl, state, ref)[0],
        ),
        "propagate_setpoint": (
            lambda sp, tau, ref, state: propagate_setpoint(sp, tau),
            lambda sp, tau, ref, state: reference_propagate(sp, tau),
        ),
    }
    out = []
    for name, (fast, slow) in variants.items():
        fast_s, ref_s = [], []
        for _ in range(repeats):
            fast_s.append(per_call(fast))
            ref_s.append(per_call(slow))
        diff = max(max_abs_diff(fast(*c), slow(*c)) for c in calls)
        us, ref_us = 1e6 * float(np.median(fast_s)), 1e6 * float(np.median(ref_s))
        out.append(
            {
                "function": name,
                "calls": len(calls),
                "us": us,
                "ref_us": ref_us,
                "speedup": ref_us / us,
                "max_abs_diff": diff,
            }
        )
    return out


# --------------------------------------------------------------------------------------------
# 3. full loop: SimBackend.spin


def bench_full(backend: SimBackend, seconds: float, repeats: int) -> dict:
    """SimBackend.spin in 10 ms chunks (setpoints streamed at 100 Hz on the circle), repeats
    consecutive chunks of `seconds` sim time each; medians over the repeats."""
    scene = backend.scene
    circle = Circle(np.asarray(scene.start[:3], dtype=float))
    backend.world.reset(np.array([*circle.start, np.pi / 2]))
    dt_sp = 1.0 / SETPOINT_RATE_HZ
    backend.send_setpoint(circle.setpoint(0.0))
    backend.spin(0.1)  # warm-up: first scan and coverage update
    runs = []
    for _ in range(repeats):
        scans0, lidar0 = backend.scan_count, backend.lidar_seconds
        t_sim0 = backend.time()
        with Timer() as t:
            for _ in range(max(1, int(round(seconds / dt_sp)))):
                backend.send_setpoint(circle.setpoint(backend.time()))
                backend.spin(dt_sp)
        sim = backend.time() - t_sim0
        runs.append(
            {
                "sim_s": sim,
                "wall_s": t.wall,
                "cpu_s": t.cpu,
                "rtf": sim / t.wall,
                "rtf_cpu": sim / t.cpu if t.cpu > 0 else float("inf"),
                "scans": backend.scan_count - scans0,
                "lidar_share": (backend.lidar_seconds - lidar0) / t.wall,
            }
        )
    med = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    med.update(
        mode="circle",
        control_decimation=backend.config.control_decimation,
        lidar_rate_hz=backend.config.lidar.rate_hz,
        pattern=backend.config.lidar.pattern,
        coverage=float(backend.coverage.fraction),
        collided=bool(backend.collided()),
        runs=runs,
    )
    return med


# --------------------------------------------------------------------------------------------
# report


def mark(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


def table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(out)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENE_SETS["eval"]), help="comma-separated")
    ap.add_argument(
        "--patterns", default="mid360", help=f"comma-separated of {','.join(LIDAR_PATTERNS)}"
    )
    ap.add_argument("--seconds", type=float, default=5.0, help="sim seconds per RTF run")
    ap.add_argument("--repeats", type=int, default=3, help="RTF runs per mode (median)")
    ap.add_argument("--scans", type=int, default=10, help="timed scans per LiDAR pose")
    ap.add_argument("--warmup", type=int, default=2, help="untimed scans per LiDAR pose")
    ap.add_argument("--poses", type=int, default=4, help="random free poses besides the start")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", metavar="OUT", help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    args.scenes = [s for s in args.scenes.split(",") if s]
    args.patterns = [p for p in args.patterns.split(",") if p]
    bad = [p for p in args.patterns if p not in LIDAR_PATTERNS]
    if bad:
        ap.error(f"unknown pattern(s) {bad}; choose from {sorted(LIDAR_PATTERNS)}")
    if args.seconds <= 0 or args.repeats < 1 or args.scans < 1 or args.warmup < 0:
        ap.error("--seconds > 0, --repeats >= 1, --scans >= 1, --warmup >= 0 please")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    load0 = os.getloadavg()
    results: dict = {
        "meta": {
            "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
            "host": platform.node(),
            "cpus": os.cpu_count(),
            "python": sys.version.split()[0],
            "mujoco": mujoco.__version__,
            "loadavg_start": list(load0),
            "args": {k: v for k, v in vars(args).items() if k != "json"},
            "physics_dt": PHYSICS_DT,
        },
        "scenes": {},
    }
    lidar_rows, ref_rows, ctrl_rows, rtf_rows, target_rows = [], [], [], [], []
    for name in args.scenes:
        scene = load_scene(name)
        world = SimWorld(scene, physics_dt=PHYSICS_DT)
        poses = random_free_poses(world.model, world.data, scene, args.poses, args.seed,
                                  POSE_CLEARANCE)  # fmt: skip
        res: dict = {"start": scene.start.tolist(), "lidar_poses": poses.tolist(), "lidar": []}
        for pattern in args.patterns:
            r = bench_lidar(world, poses, pattern, args.scans, args.warmup, args.seed)
            res["lidar"].append(r)
            lidar_rows.append(
                [
                    name,
                    pattern,
                    f"{r['rays']}",
                    f"{r['poses']}x{r['scans_per_pose']}",
                    f"{r['scan_ms']:.2f}",
                    f"{r['pose_scan_ms_min']:.1f}-{r['pose_scan_ms_max']:.1f}",
                    f"{r['rays_per_s'] / 1e6:.2f}",
                    f"{r['rays_per_s_cpu'] / 1e6:.2f}",
                    f"{r['cast_ms']:.2f}",
                    f"{r['cast_rays_per_s'] / 1e6:.2f}",
                    f"{100 * r['hit_fraction']:.0f}",
                ]
            )
            ref_rows.append(
                [
                    name,
                    pattern,
                    r["caster"],
                    f"{r['ref_scan_ms']:.2f}",
                    f"{r['scan_ms']:.2f}",
                    f"{r['scan_speedup']:.1f}",
                    f"{r['ref_cast_ms']:.2f}",
                    f"{r['cast_ms']:.2f}",
                    f"{r['cast_speedup']:.1f}",
                    "yes" if r["same"] else "NO",
                ]
            )
        phys = []
        modes = (("hover", 0), ("hover", 1), ("circle", 1), ("hover", 2), ("circle", 2))
        for mode, dec in modes:
            runs = [bench_physics(world, mode, dec, args.seconds) for _ in range(args.repeats)]
            med = {
                k: float(np.median([r[k] for r in runs]))
                for k in ("wall_s", "cpu_s", "rtf", "rtf_cpu", "us_per_step", "max_track_err_m")
            }
            med.update(
                mode=mode,
                control_decimation=dec,
                sim_s=runs[0]["sim_s"],
                collided=any(r["collided"] for r in runs),
                runs=runs,
            )
            phys.append(med)
            rtf_rows.append(
                [
                    name,
                    f"SimWorld+SE3Controller {mode}" if dec else "SimWorld.step only (no ctrl)",
                    f"{dec}" if dec else "-",
                    f"{med['rtf']:.1f}",
                    f"{med['rtf_cpu']:.1f}",
                    f"{med['us_per_step']:.0f}",
                    f"{med['max_track_err_m']:.3f}" if dec else "-",
                    "-",
                    "yes" if med["collided"] else "no",
                ]
            )
        res["physics_controller"] = phys
        res["controller_calls"] = bench_controller(world, args.seconds, args.repeats)
        for c in res["controller_calls"]:
            ctrl_rows.append(
                [
                    name,
                    c["function"],
                    f"{c['calls']}",
                    f"{c['ref_us']:.1f}",
                    f"{c['us']:.1f}",
                    f"{c['speedup']:.1f}",
                    f"{c['max_abs_diff']:.1e}",
                ]
            )
        backend = SimBackend(scene, SimConfig(physics_dt=PHYSICS_DT), seed=args.seed)
        full = bench_full(backend, args.seconds, args.repeats)
        res["full_loop"] = full
        rtf_rows.append(
            [
                name,
                "SimBackend.spin: LiDAR 10 Hz + coverage",
                f"{full['control_decimation']}",
                f"{full['rtf']:.1f}",
                f"{full['rtf_cpu']:.1f}",
                f"{1e6 * full['wall_s'] / (full['sim_s'] / PHYSICS_DT):.0f}",
                "-",
                f"{100 * full['lidar_share']:.0f}",
                "yes" if full["collided"] else "no",
            ]
        )
        # targets
        mid = next((r for r in res["lidar"] if r["pattern"] == "mid360"), None)
        if name == "garage" and mid is not None:
            target_rows.append(
                [
                    name,
                    "LiDAR mid360 rays/s >= 1.5 M",
                    f"{mid['rays_per_s'] / 1e6:.2f} M",
                    f"{mid['rays_per_s_cpu'] / 1e6:.2f} M",
                    mark(mid["rays_per_s"] >= LIDAR_TARGET_RAYS_S),
                    mark(mid["rays_per_s_cpu"] >= LIDAR_TARGET_RAYS_S),
                ]
            )
        dec1 = [p for p in phys if p["control_decimation"] == 1]
        worst = min(dec1, key=lambda p: p["rtf"])
        worst_cpu = min(p["rtf_cpu"] for p in dec1)
        target_rows.append(
            [
                name,
                "physics+controller >= 20x RT (dec 1, worst of hover/circle)",
                f"{worst['rtf']:.1f}x",
                f"{worst_cpu:.1f}x",
                mark(worst["rtf"] >= PHYSICS_TARGET_RTF),
                mark(worst_cpu >= PHYSICS_TARGET_RTF),
            ]
        )
        target_rows.append(
            [
                name,
                "with LiDAR 10 Hz (+coverage) >= 5x RT",
                f"{full['rtf']:.1f}x",
                f"{full['rtf_cpu']:.1f}x",
                mark(full["rtf"] >= FULL_TARGET_RTF),
                mark(full["rtf_cpu"] >= FULL_TARGET_RTF),
            ]
        )
        results["scenes"][name] = res
        del backend, world

    load1 = os.getloadavg()
    results["meta"]["loadavg_end"] = list(load1)
    results["meta"]["total_wall_s"] = time.perf_counter() - t_start
    results["targets"] = [
        dict(zip(("scene", "target", "wall", "cpu", "pass_wall", "pass_cpu"), r))
        for r in target_rows
    ]

    m = results["meta"]
    print(
        f"sim_bench  {m['date']}  {m['host']}  {m['cpus']} CPUs  mujoco {m['mujoco']}  "
        f"physics_dt {PHYSICS_DT * 1e3:g} ms  load avg {load0[0]:.2f} {load0[1]:.2f} "
        f"{load0[2]:.2f} -> {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}"
    )
    print(
        f"\nLiDAR (Lidar.scan: pattern + rotate + ray cast + noise/dropout; cast = ray cast "
        f"only; the simulator's Lidar). Poses: start + {args.poses} seeded free; "
        f"median after {args.warmup} warm-up scans/pose"
    )
    lidar_header = [
        "scene",
        "pattern",
        "rays",
        "poses x scans",
        "scan ms",
        "pose ms range",
        "Mrays/s",
        "Mrays/s cpu",
        "cast ms",
        "cast Mrays/s",
        "hit %",
    ]
    print(table(lidar_header, lidar_rows))
    print(
        "\nLiDAR reference (Lidar(accelerate=False): mj_multiRay) vs the simulator's Lidar "
        "(raycast.BoxCaster), interleaved on the same poses; same = identical hits, ranges, "
        "geom ids and distances"
    )
    ref_header = ["scene", "pattern", "caster", "ref scan ms", "scan ms", "scan x"]
    ref_header += ["ref cast ms", "cast ms", "cast x", "same"]
    print(table(ref_header, ref_rows))
    print(
        "\nController per call (us; recorded circle-flight inputs, median of "
        f"{args.repeats} alternating runs): numpy reference (wolf_sim.controller_reference) "
        "vs float math"
    )
    ctrl_header = ["scene", "function", "calls", "ref us", "us", "x", "max |diff|"]
    print(table(ctrl_header, ctrl_rows))
    print(
        f"\nReal-time factor (sim s per wall s; median of {args.repeats} x {args.seconds:g} s). "
        "circle: r 0.5 m at 0.5 m/s, setpoints at 100 Hz + propagate_setpoint"
    )
    rtf_header = [
        "scene",
        "loop",
        "ctrl every",
        "x RT",
        "x RT cpu",
        "us/step",
        "max err m",
        "LiDAR % wall",
        "collided",
    ]
    print(table(rtf_header, rtf_rows))
    print("\nTargets (marks from wall time; cpu = process CPU time)")
    print(table(["scene", "target", "wall", "cpu", "wall", "cpu"], target_rows))
    print(f"\ntotal {results['meta']['total_wall_s']:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
