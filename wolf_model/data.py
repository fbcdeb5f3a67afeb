"""HDF5 exploration datasets: the single source of the file layout (paper Sec.
"World Model Training": observation-action trajectories).

Layout (format "wolf-dataset/1"):
  file attrs: format, scene, seed, cell_size (m), extent (m), frame "world_enu",
              action_convention, class_ids [0, 1, 2], class_names, class_counts (3,) int64,
              class_frequencies (3,) float64 (over all episodes of the file)
  episodes/<id>/obs       uint8 (T, 96, 96) class ids, chunks (16, 96, 96), gzip level 1 (or lzf)
  episodes/<id>/action    float32 (T, 4): row t = (dx, dy, dz, wrap(dyaw)) world-frame
                          increment from step t to t+1; the last row is zeros
  episodes/<id>/pose      float32 (T, 4): (x, y, z, yaw), m / rad, world ENU
  episodes/<id>/is_first  bool (T,): True at row 0 (and wherever the episode restarts)
  episode attrs: scene, seed, length, class_counts (3,), plus caller extras

BEV index convention of wolf_planner.observation: obs[t, i, j], i = world x, j = world y.
h5py handles do not survive fork: `SequenceDataset` opens its files lazily per process.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import h5py
import numpy as np
import torch

from wolf_model.errors import ModelError

FORMAT_VERSION = "wolf-dataset/1"
FRAME = "world_enu"
ACTION_CONVENTION = (
    "action[t] = (dx, dy, dz, atan2-wrapped dyaw) world-frame increment from step t to t+1; "
    "last row zeros"
)
CLASS_NAMES = ("unknown", "free", "occupied")
OBS_SIZE = 96
DEFAULT_CELL = 50.0 / 96


def _set_file_attrs(f: h5py.File, attrs: Mapping) -> None:
    f.attrs["format"] = FORMAT_VERSION
    f.attrs["scene"] = str(attrs.get("scene", "unknown"))
    f.attrs["seed"] = int(attrs.get("seed", 0))
    f.attrs["cell_size"] = float(attrs.get("cell_size", DEFAULT_CELL))
    f.attrs["extent"] = float(attrs.get("extent", DEFAULT_CELL * OBS_SIZE))
    f.attrs["frame"] = FRAME
    f.attrs["action_convention"] = ACTION_CONVENTION
    f.attrs["class_ids"] = np.arange(3, dtype=np.int64)
    f.attrs["class_names"] = np.array(CLASS_NAMES, dtype=h5py.string_dtype())
    f.attrs["class_counts"] = np.zeros(3, dtype=np.int64)
    f.attrs["class_frequencies"] = np.zeros(3, dtype=np.float64)
    f.require_group("episodes")


def write_episode(
    h5file: h5py.File,
    episode_id: str | int,
    obs: np.ndarray,
    action: np.ndarray,
    pose: np.ndarray,
    attrs: Mapping | None = None,
    is_first: np.ndarray | None = None,
    compression: str = "gzip",
) -> None:
    """Append one episode to an open, writable file (initialising the file attrs if new).

    obs (T, 96, 96) uint8 in {0, 1, 2}; action (T, 4) dataset convention (last row zeros,
    see module docstring; wolf_planner.observation.actions_from_poses produces it);
    pose (T, 4); attrs: scene, seed (file attrs on first write, also stored per episode),
    cell_size, extent, and any extra scalars/strings; is_first (T,) default True at row 0.
    compression: "gzip" (level 1) or "lzf".
    """
    attrs = dict(attrs or {})
    if "format" not in h5file.attrs:
        _set_file_attrs(h5file, attrs)
    elif h5file.attrs["format"] != FORMAT_VERSION:
        raise ModelError(f"file format {h5file.attrs['format']!r} is not {FORMAT_VERSION}")
    obs = np.asarray(obs)
    action = np.asarray(action, dtype=np.float32)
    pose = np.asarray(pose, dtype=np.float32)
    t = obs.shape[0] if obs.ndim == 3 else -1
    if obs.shape != (t, OBS_SIZE, OBS_SIZE) or t < 1:
        raise ModelError(f"obs must be (T, {OBS_SIZE}, {OBS_SIZE}), got {obs.shape}")
    if obs.dtype != np.uint8 or int(obs.max()) > 2:
        raise ModelError("obs must be uint8 class ids in {0, 1, 2}")
    if action.shape != (t, 4) or pose.shape != (t, 4):
        raise ModelError(f"action and pose must be ({t}, 4), got {action.shape}, {pose.shape}")
    if not (np.isfinite(action).all() and np.isfinite(pose).all()):
        raise ModelError("action and pose must be finite")
    if np.any(action[-1] != 0):
        raise ModelError("the last action row must be zeros (no increment after the last step)")
    if is_first is None:
        is_first = np.zeros(t, dtype=bool)
        is_first[0] = True
    is_first = np.asarray(is_first, dtype=bool)
    if is_first.shape != (t,) or not is_first[0]:
        raise ModelError("is_first must be (T,) with is_first[0] True")
    if compression not in ("gzip", "lzf"):
        raise ModelError(f"compression must be gzip or lzf, got {compression!r}")
    eps = h5file.require_group("episodes")
    name = str(episode_id)
    if name in eps:
        raise ModelError(f"episode {name!r} already exists")
    g = eps.create_group(name)
    kw = {"compression": compression}
    if compression == "gzip":
        kw["compression_opts"] = 1
    g.create_dataset("obs", data=obs, chunks=(min(16, t), OBS_SIZE, OBS_SIZE), **kw)
    g.create_dataset("action", data=action)
    g.create_dataset("pose", data=pose)
    g.create_dataset("is_first", data=is_first)
    counts = np.bincount(obs.reshape(-1), minlength=3).astype(np.int64)
    g.attrs["scene"] = str(attrs.pop("scene", h5file.attrs["scene"]))
    g.attrs["seed"] = int(attrs.pop("seed", h5file.attrs["seed"]))
    g.attrs["length"] = t
    g.attrs["class_counts"] = counts
    for k, v in attrs.items():
        if k not in ("cell_size", "extent"):
            g.attrs[k] = v
    total = np.asarray(h5file.attrs["class_counts"], dtype=np.int64) + counts
    h5file.attrs["class_counts"] = total
    h5file.attrs["class_frequencies"] = total / max(int(total.sum()), 1)


def validate_dataset_file(path: str | os.PathLike) -> dict:
    """Check a file against the layout; return a summary dict. Raises ModelError if the file
    is missing, unreadable, foreign (no/other format) or has inconsistent episodes."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"dataset file not found: {p}")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise ModelError(f"{p}: not a readable HDF5 file ({exc})") from None
    with f:
        try:
            return _validate_open_file(f, p)
        except ModelError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, OSError) as exc:
            # a field of the wrong kind (an attribute that is no number, a dataset where a
            # group belongs, an unreadable chunk): the file is damaged or foreign
            raise ModelError(f"{p}: malformed WOLF dataset ({type(exc).__name__}: {exc})") from None


REQUIRED_ATTRS = ("format", "frame", "scene", "cell_size", "class_counts")  # file attributes


def _validate_open_file(f: h5py.File, p: Path) -> dict:
    fmt = f.attrs.get("format")
    if fmt is None:
        raise ModelError(f"{p}: not a WOLF dataset (no 'format' attribute)")
    if fmt != FORMAT_VERSION:
        raise ModelError(f"{p}: format {fmt!r}, expected {FORMAT_VERSION!r}")
    if f.attrs.get("frame") != FRAME:
        raise ModelError(f"{p}: frame {f.attrs.get('frame')!r}, expected {FRAME!r}")
    missing = [k for k in REQUIRED_ATTRS if k not in f.attrs]
    if missing:
        raise ModelError(f"{p}: the dataset lacks the attribute(s) {', '.join(missing)}")
    cell_size = float(f.attrs["cell_size"])
    counts = np.asarray(f.attrs["class_counts"])
    if not (np.isfinite(cell_size) and cell_size > 0) or counts.shape != (3,):
        raise ModelError(f"{p}: attributes cell_size (> 0) or class_counts (3 counts) are bad")
    if "episodes" not in f or not isinstance(f["episodes"], h5py.Group):
        raise ModelError(f"{p}: no 'episodes' group")
    lengths = {}
    generated = "generator_config" in f.attrs
    for name, g in f["episodes"].items():
        if not isinstance(g, h5py.Group):
            raise ModelError(f"{p}: episodes/{name} is not an episode group")
        if generated and not bool(g.attrs.get("complete", False)):
            continue  # unfinished by the generator: skipped, and resumed by rerunning it
        try:
            o, a, q, s = g["obs"], g["action"], g["pose"], g["is_first"]
        except KeyError as exc:
            raise ModelError(f"{p}: episode {name} lacks a dataset ({exc})") from None
        t = o.shape[0] if o.shape else 0
        if (
            o.shape != (t, OBS_SIZE, OBS_SIZE)
            or o.dtype != np.uint8
            or a.shape != (t, 4)
            or q.shape != (t, 4)
            or s.shape != (t,)
        ):
            raise ModelError(
                f"{p}: episode {name} has inconsistent shapes (obs {o.shape} {o.dtype}, action "
                f"{a.shape}, pose {q.shape}, is_first {s.shape}; expected (T, {OBS_SIZE}, "
                f"{OBS_SIZE}) uint8, (T, 4), (T, 4), (T,))"
            )
        lengths[name] = t
    return {
        "path": str(p),
        "scene": str(f.attrs["scene"]),
        "episodes": len(lengths),
        "transitions": int(sum(lengths.values())),
        "class_counts": counts.tolist(),
        "cell_size": cell_size,
    }


def find_dataset_files(data: str | os.PathLike | Sequence) -> list[Path]:
    """A directory (all *.h5 / *.hdf5 below it), a file, or a list of them -> sorted files."""
    items = [data] if isinstance(data, (str, os.PathLike)) else list(data)
    out: list[Path] = []
    for it in items:
        p = Path(it)
        if p.is_dir():
            out += sorted(list(p.rglob("*.h5")) + list(p.rglob("*.hdf5")))
        elif p.is_file():
            out.append(p)
        else:
            raise ModelError(f"data path not found: {p}")
    if not out:
        raise ModelError(f"no dataset files (*.h5, *.hdf5) in {data}")
    return out


def split_scenes(scenes: Iterable[str], val_fraction: float = 0.1, seed: int = 0):
    """Split scene names into (train, val) sets; deterministic for a seed; val may be empty
    when there is only one scene."""
    names = sorted(set(scenes))
    rng = np.random.default_rng(seed)
    rng.shuffle(names)
    n_val = int(round(val_fraction * len(names))) if len(names) > 1 else 0
    return set(names[n_val:]), set(names[:n_val])


class SequenceDataset(torch.utils.data.Dataset):
    """Fixed-length windows over episodes of one or more dataset files.

    Items: dict obs uint8 (T, 96, 96), action float32 (T, 4) (dataset convention), is_first
    bool (T,) (True at the window start: the model state resets there), mask bool (T,)
    (False on padding of episodes shorter than seq_len; padding is UNKNOWN obs, zero action).
    scenes / exclude_scenes select episodes by their scene attr (split by scene).
    Windows start every `stride` steps (default seq_len // 2), the last one ends at T.
    """

    def __init__(
        self,
        paths: Sequence[str | os.PathLike],
        seq_len: int = 64,
        scenes: Iterable[str] | None = None,
        exclude_scenes: Iterable[str] | None = None,
        stride: int | None = None,
    ) -> None:
        if seq_len < 1:
            raise ModelError(f"seq_len must be >= 1, got {seq_len}")
        self.paths = [str(p) for p in paths]
        keep = set(scenes) if scenes is not None else None
        drop = set(exclude_scenes or ())
        self.windows: list[tuple[int, str, int, int]] = []  # (file, episode, start, length)
        episodes: list[tuple[int, str, int]] = []  # (file, episode, length)
        counts = np.zeros(3, dtype=np.int64)
        self.scenes: set[str] = set()
        self.transitions = 0
        self.episodes = 0
        for fi, p in enumerate(self.paths):
            validate_dataset_file(p)
            with h5py.File(p, "r") as f:
                generated = "generator_config" in f.attrs
                for name, g in f["episodes"].items():
                    if generated and not bool(g.attrs.get("complete", False)):
                        continue  # an episode the generator never finished (killed mid-write)
                    scene = str(g.attrs.get("scene", f.attrs["scene"]))
                    if (keep is not None and scene not in keep) or scene in drop:
                        continue
                    t = int(g["obs"].shape[0])
                    self.scenes.add(scene)
                    self.episodes += 1
                    self.transitions += t
                    counts += np.asarray(g.attrs.get("class_counts", np.zeros(3)), np.int64)
                    episodes.append((fi, name, t))
        if not episodes:
            raise ModelError(f"no episodes selected from {len(self.paths)} dataset file(s)")
        # capped by the data: a window longer than every episode would only be padding (and a
        # --seq of 100000 padded every item to 100000 frames: gigabytes per batch)
        self.requested_seq_len = seq_len
        seq_len = self.seq_len = min(seq_len, max(t for _, _, t in episodes))
        stride = stride or max(1, seq_len // 2)
        for fi, name, t in episodes:
            starts = list(range(0, max(1, t - seq_len + 1), stride))
            if t > seq_len and starts[-1] != t - seq_len:
                starts.append(t - seq_len)
            self.windows += [(fi, name, s, t) for s in starts]
        self.class_counts = counts
        self._handles: dict[int, h5py.File] = {}
        self._pid = os.getpid()

    def class_frequencies(self) -> np.ndarray:
        """(3,) frequencies of unknown / free / occupied over the selected episodes."""
        return self.class_counts / max(int(self.class_counts.sum()), 1)

    def summary(self) -> dict:
        return {
            "files": self.paths,
            "episodes": self.episodes,
            "transitions": self.transitions,
            "windows": len(self.windows),
            "seq_len": self.seq_len,
            "scenes": sorted(self.scenes),
            "class_frequencies": self.class_frequencies().tolist(),
        }

    def __len__(self) -> int:
        return len(self.windows)

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_handles"] = {}
        return d

    def _file(self, fi: int) -> h5py.File:
        if os.getpid() != self._pid:  # forked worker: inherited handles are unusable
            self._handles = {}
            self._pid = os.getpid()
        if fi not in self._handles:
            self._handles[fi] = h5py.File(self.paths[fi], "r")
        return self._handles[fi]

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        fi, name, start, t = self.windows[idx]
        g = self._file(fi)["episodes"][name]
        n = min(self.seq_len, t - start)
        obs = np.zeros((self.seq_len, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        act = np.zeros((self.seq_len, 4), dtype=np.float32)
        first = np.zeros(self.seq_len, dtype=bool)
        mask = np.zeros(self.seq_len, dtype=bool)
        obs[:n] = g["obs"][start : start + n]
        act[:n] = g["action"][start : start + n]
        first[:n] = g["is_first"][start : start + n]
        first[0] = True
        mask[:n] = True
        if n < self.seq_len:
            first[n] = True  # padding starts a fresh (masked) sequence
        return {
            "obs": torch.from_numpy(obs),
            "action": torch.from_numpy(act),
            "is_first": torch.from_numpy(first),
            "mask": torch.from_numpy(mask),
        }

    def close(self) -> None:
        for f in self._handles.values():
            f.close()
        self._handles = {}


def synthetic_episodes(
    rng: np.random.Generator, episodes: int, length: int, radius_cells: int = 20
) -> list[dict[str, np.ndarray]]:
    """Toy exploration episodes for tests and smoke runs (no simulator needed).

    A random box world (occupied rectangles on a 256 x 256 cell grid) is cropped around a
    random-walk pose with integer-cell steps of up to 3 m; cells within `radius_cells` of
    the UAV are FREE or OCCUPIED as in the world, the rest UNKNOWN. The next window is a
    shifted copy of the world, so an action-conditioned model can learn it.
    Returns dicts with obs (T, 96, 96) uint8, action (T, 4), pose (T, 4) float32.
    """
    world_n, half = 256, OBS_SIZE // 2
    out = []
    ii, jj = np.meshgrid(np.arange(OBS_SIZE), np.arange(OBS_SIZE), indexing="ij")
    disk = (ii + 0.5 - half) ** 2 + (jj + 0.5 - half) ** 2 <= radius_cells**2
    for _ in range(episodes):
        world = np.ones((world_n, world_n), dtype=np.uint8)
        for _ in range(60):
            x, y = rng.integers(0, world_n - 8, 2)
            w, h = rng.integers(1, 8, 2)
            world[x : x + w, y : y + h] = 2
        cell = np.array([world_n // 2, world_n // 2])
        yaw = 0.0
        obs = np.zeros((length, OBS_SIZE, OBS_SIZE), dtype=np.uint8)
        pose = np.zeros((length, 4), dtype=np.float32)
        for t in range(length):
            crop = world[cell[0] - half : cell[0] + half, cell[1] - half : cell[1] + half]
            obs[t] = np.where(disk, crop, 0)
            pose[t] = (cell[0] * DEFAULT_CELL, cell[1] * DEFAULT_CELL, 1.5, yaw)
            step = rng.integers(-4, 5, 2)
            cell = np.clip(cell + step, half + 1, world_n - half - 1)
            yaw_new = yaw + rng.normal(0.0, 0.3)
            yaw = float(np.arctan2(np.sin(yaw_new), np.cos(yaw_new)))
        action = np.zeros((length, 4), dtype=np.float32)
        d = pose[1:] - pose[:-1]
        d[:, 3] = np.arctan2(np.sin(d[:, 3]), np.cos(d[:, 3]))
        action[:-1] = d
        out.append({"obs": obs, "action": action, "pose": pose})
    return out


def write_synthetic_dataset(
    path: str | os.PathLike, episodes: int, length: int, seed: int = 0, scene: str = "synthetic"
) -> Path:
    """Write `synthetic_episodes` to an HDF5 file in the dataset layout; returns the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    with h5py.File(p, "w") as f:
        for k, ep in enumerate(synthetic_episodes(rng, episodes, length)):
            write_episode(
                f, f"{k:05d}", ep["obs"], ep["action"], ep["pose"], {"scene": scene, "seed": seed}
            )
    return p
