"""`wolf dataset generate` killed (SIGKILL) at random moments and resumed each time, compared
with an unkilled run of the same command (issue 19).

A tiny dataset (a 6 x 6 x 3 m box room, short path-source episodes) is generated once without
interruption (the reference), then again into a second folder: each round starts the same
command and kills it with SIGKILL, a quarter of the rounds at a random moment of the start-up,
the others a random part of an episode after the next episode is complete (inside an episode
or inside its HDF5 write), and the next round resumes it; after the last kill the command runs
to completion. The two folders are then compared episode by episode:
  corrupt     an episode group that fails the dataset layout check, or a shard that does not open
  missing     an episode of the reference that the killed-and-resumed dataset lacks
  duplicated  an episode id stored more than once (over all shards and moved-aside files)
  different   an episode whose obs, action, pose or is_first differ from the reference
  extra       an episode the reference does not have
All must be 0. Shards moved aside as unreadable (a kill inside an HDF5 write) are reported.

    python benchmarks/dataset_kill_resume.py [--kills 20] [--episodes 60] [--seed 0] [--json F]
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def generate_cmd(scene: Path, out: Path, episodes: int, transitions: int) -> list[str]:
    return [
        sys.executable, "-m", "wolf_cli.main", "dataset", "generate", "--maps", str(scene),
        "--episodes", str(episodes), "--transitions-per-episode", str(transitions),
        "--out", str(out), "--quiet",
    ]  # fmt: skip


def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), WOLF_NO_CACHE="1")


def read_episodes(folder: Path) -> tuple[dict[str, dict], dict[str, int]]:
    """{episode id: arrays} of the complete episodes in the folder's shards, and counts of
    corrupt episodes / unreadable shards / duplicated ids / moved-aside files."""
    import h5py
    import numpy as np

    from wolf_model.data import validate_dataset_file
    from wolf_model.errors import ModelError

    episodes: dict[str, dict] = {}
    counts = {"corrupt": 0, "duplicated": 0, "moved_aside": 0, "incomplete": 0}
    counts["moved_aside"] = len(list(folder.glob("*.corrupt-*")))
    for path in sorted(folder.glob("shard-*.h5")):
        try:
            validate_dataset_file(path)
            f = h5py.File(path, "r")
        except (ModelError, OSError):
            counts["corrupt"] += 1
            continue
        with f:
            for name, g in f["episodes"].items():
                if not bool(g.attrs.get("complete", False)):
                    counts["incomplete"] += 1  # never read by training or inspection
                    continue
                try:
                    arrays = {
                        k: np.asarray(g[k][()]) for k in ("obs", "action", "pose", "is_first")
                    }
                except (KeyError, OSError):
                    counts["corrupt"] += 1
                    continue
                if name in episodes:
                    counts["duplicated"] += 1
                episodes[name] = arrays
    return episodes, counts


def _complete_count(folder: Path) -> int:
    """Complete episodes the generator's progress files list (0 before the first)."""
    n = 0
    for p in folder.glob("shard-*.json"):
        try:
            n += len(json.loads(p.read_text())["complete"])
        except (OSError, ValueError, KeyError):
            pass
    return n


def compare(reference: dict[str, dict], resumed: dict[str, dict]) -> dict[str, int]:
    """Missing, extra and different episodes of `resumed` against `reference`."""
    import numpy as np

    common = reference.keys() & resumed.keys()
    different = sum(
        any(not np.array_equal(reference[k][a], resumed[k][a]) for a in reference[k])
        for k in common
    )
    return {
        "missing": len(reference.keys() - resumed.keys()),
        "extra": len(resumed.keys() - reference.keys()),
        "different": int(different),
    }


def run(kills: int, episodes: int, transitions: int, seed: int, work: Path) -> dict:
    """The whole experiment in `work`; returns the summary."""
    from wolf_sim.world import box_room_scene

    scene = work / "room.xml"
    scene.write_text(box_room_scene((6.0, 6.0, 3.0)).mjcf)
    ref_dir, kill_dir = work / "reference", work / "killed"
    cmd_ref = generate_cmd(scene, ref_dir, episodes, transitions)
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd_ref, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    first = None  # s until the first episode is complete: start-up, scene set-up, one episode
    while proc.poll() is None:
        if first is None and _complete_count(ref_dir) > 0:
            first = time.perf_counter() - t0
        time.sleep(0.02)
    ref_wall = time.perf_counter() - t0
    err = proc.stderr.read()
    proc.stderr.close()
    if proc.returncode != 0:
        raise RuntimeError(f"the reference run failed: {err.strip()}")
    first = ref_wall if first is None else first
    per_episode = max(0.05, (ref_wall - first) / max(1, episodes - 1))
    rng = random.Random(seed)
    killed = finished_early = 0
    moments: list[float] = []
    progress: list[int] = []  # complete episodes after each kill (the shard's progress file)
    while killed < kills:
        done = _complete_count(kill_dir)
        # a quarter of the rounds die in the start-up (nothing written yet); the others once a
        # new episode is complete, a random part of an episode later: inside the next episode
        # or inside its HDF5 write. Waiting on the progress file, not on seconds, keeps the
        # rounds where they belong on a loaded machine.
        in_startup = rng.random() < 0.25
        delay = rng.uniform(0.0, 0.5 * first if in_startup else 1.5 * per_episode)
        t0 = time.perf_counter()
        proc = subprocess.Popen(generate_cmd(scene, kill_dir, episodes, transitions), env=_env(),
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)  # fmt: skip
        while not in_startup and proc.poll() is None and _complete_count(kill_dir) <= done:
            time.sleep(0.01)
        # the kill comes `delay` s later, or at once when one more episode completes first: the
        # delay is sized by the reference run, and a machine whose load dropped since could
        # otherwise finish every remaining episode before it (then nothing is left to kill)
        last = done if in_startup else done + 1
        t_kill = time.perf_counter() + delay
        while (
            proc.poll() is None
            and time.perf_counter() < t_kill
            and _complete_count(kill_dir) <= last
        ):
            time.sleep(0.01)
        try:
            ended = proc.poll() is not None
            if not ended:
                os.killpg(proc.pid, signal.SIGKILL)  # the command and any worker it spawned
        except ProcessLookupError:  # it ended between the poll and the kill
            ended = True
        proc.wait()
        proc.stderr.close()
        if ended:
            finished_early += 1  # it completed before its kill moment: nothing left to kill
            break
        killed += 1
        moments.append(round(time.perf_counter() - t0, 2))
        progress.append(_complete_count(kill_dir))
    res = subprocess.run(generate_cmd(scene, kill_dir, episodes, transitions), env=_env(),
                         capture_output=True, text=True)  # fmt: skip
    final_ok = res.returncode == 0
    reference, ref_counts = read_episodes(ref_dir)
    resumed, counts = read_episodes(kill_dir)
    diff = compare(reference, resumed)
    return {
        "kills": killed,
        "finished_before_kill": finished_early,
        "kill_moments_s": moments,
        "complete_after_each_kill": progress,
        "rounds_that_wrote_episodes": sum(b > a for a, b in zip([0, *progress[:-1]], progress)),
        "reference_wall_s": round(ref_wall, 2),
        "first_episode_s": round(first, 2),
        "reference_episodes": len(reference),
        "resumed_episodes": len(resumed),
        "final_run_ok": final_ok,
        "final_run_stderr": res.stderr.strip()[-500:],
        "corrupt": counts["corrupt"] + ref_counts["corrupt"],
        "duplicated": counts["duplicated"],
        "incomplete_left": counts["incomplete"],
        "moved_aside": counts["moved_aside"],
        **diff,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--transitions", type=int, default=6, help="transitions per episode")
    ap.add_argument("--seed", type=int, default=0, help="kill moments")
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="wolf_kill_resume_"))
    try:
        s = run(args.kills, args.episodes, args.transitions, args.seed, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(
        f"{s['kills']} kills at {min(s['kill_moments_s'], default=0)}.."
        f"{max(s['kill_moments_s'], default=0)} s after start ({s['rounds_that_wrote_episodes']} "
        f"of them after writing new episodes, "
        f"{s['finished_before_kill']} runs finished before their kill moment), reference "
        f"{s['reference_episodes']} episodes in {s['reference_wall_s']} s; "
        f"resumed {s['resumed_episodes']} episodes (final run ok: {s['final_run_ok']}); "
        f"corrupt {s['corrupt']}, missing {s['missing']}, duplicated {s['duplicated']}, "
        f"different {s['different']}, extra {s['extra']}; shards moved aside as unreadable "
        f"{s['moved_aside']}"
    )
    if args.json is not None:
        args.json.write_text(json.dumps(s, indent=1))
    bad = s["corrupt"] + s["missing"] + s["duplicated"] + s["different"] + s["extra"]
    return 0 if bad == 0 and s["final_run_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
