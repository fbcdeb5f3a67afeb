"""Run folders that are complete or absent: a run is written into a hidden sibling folder and
moved into place when it completes; an existing `--out` holding files is refused unless the
caller overwrites it. Standard library only (every package stages its folders here)."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

from wolf_planner.errors import WolfError

FAILED_REASON = "FAILED.txt"  # the reason file of a run folder that did not complete


def failure_reason(exc: BaseException) -> str:
    """'Type: message' of an exception on one line (for FAILED.txt and metrics.json)."""
    return " ".join(f"{type(exc).__name__}: {exc}".split()).rstrip(":")


def _is_empty_dir(path: Path) -> bool:
    return path.is_dir() and not any(path.iterdir())


def check_out_dir(out: Path, overwrite: bool, resume_hint: str = "") -> None:
    """Refuse an `--out` folder that holds files, unless `overwrite` (then it is replaced when
    the new run completes): two runs never mix in one folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise WolfError(f"--out {out} is an existing file, expected a folder")
    if out.is_dir() and not _is_empty_dir(out) and not overwrite:
        hint = f", {resume_hint}" if resume_hint else ""
        raise WolfError(
            f"--out {out} already holds files; choose another folder or pass --overwrite{hint}"
        )


def staging_path(out: Path) -> Path:
    """The hidden sibling a run is written into before it is moved to `out`."""
    out = Path(out)
    return out.parent / f".{out.name}.partial-{os.getpid()}"


def failed_path(out: Path) -> Path:
    """Where an interrupted or crashed run's files are kept, beside `out`, with a reason file."""
    out = Path(out)
    return out.parent / f"{out.name}.failed"


@contextlib.contextmanager
def staged_run_folder(
    out: Path, overwrite: bool = False, keep_failed: Callable[[Path], bool] | None = None
) -> Iterator[Path]:
    """Yield a temporary sibling folder of `out`; when the block completes, move it into place
    (replacing an empty `out`, or a full one when `overwrite`).

    A `WolfError` (a user mistake, a refused connection: nothing worth keeping) removes the
    temporary folder; any other exception or an interrupt moves it to `<out>.failed/` with
    FAILED.txt naming the reason. A SIGKILL leaves only the hidden `.<name>.partial-<pid>`.
    So `out` is only ever a completed run. `keep_failed(tmp)`: keep the folder of a WolfError
    too when it says so (a flight that had started leaves its record).
    """
    out = Path(out)
    check_out_dir(out, overwrite)
    tmp = staging_path(out)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except WolfError as exc:
        if keep_failed is not None and keep_failed(tmp):
            _mark_failed(tmp, out, exc)
        else:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    except BaseException as exc:
        _mark_failed(tmp, out, exc)
        raise
    _move_into_place(tmp, out, overwrite)


def _mark_failed(tmp: Path, out: Path, exc: BaseException) -> None:
    """Move `tmp` to `<out>.failed/` (replacing an older one) with the reason file."""
    reason = failure_reason(exc)
    failed = failed_path(out)
    if failed.exists():
        shutil.rmtree(failed, ignore_errors=True)
    (tmp / FAILED_REASON).write_text(f"the run did not complete: {reason}\n")
    os.replace(tmp, failed)


def _move_into_place(tmp: Path, out: Path, overwrite: bool) -> None:
    if out.exists():
        if not out.is_dir() or (not _is_empty_dir(out) and not overwrite):
            shutil.rmtree(tmp, ignore_errors=True)
            raise WolfError(f"--out {out} was filled by something else while this run ran")
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)
