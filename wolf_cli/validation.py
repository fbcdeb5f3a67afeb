"""The `wolf` command line's one validation layer: argparse `type=` functions and post-parse
checks shared by every subcommand, and the staged run folder.

Every user mistake becomes one line and exit 2: a `type=` function raises
`argparse.ArgumentTypeError` (argparse names the option; `wolf_cli.main.WolfArgumentParser`
prints it on one line), a post-parse check raises `WolfError`. Only the standard library and
`wolf_planner.errors` are imported, so `wolf --help` stays fast.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path

from wolf_planner.errors import WolfError
from wolf_planner.staging import (  # noqa: F401 (re-exported: the run folders of the CLI)
    FAILED_REASON,
    check_out_dir,
    failed_path,
    failure_reason,
    staged_run_folder,
    staging_path,
)

MAX_SIM_TIME = 1e6  # s: a mission's or flight's time limit (the paper's runs take 2400 s)
MAX_VMAX = 20.0  # m/s: beyond any quadrotor the planner's corridors and the simulator are made for
# Folders no output may go under (kernel, device and process file systems).
SYSTEM_ROOTS: tuple[str, ...] = ("/proc", "/sys", "/dev")


MAX_COUNT = 2**31 - 1  # steps, batches, episodes...: what a C int (torch, numpy, h5py) holds
MAX_WORKERS = 256  # processes or threads one command may start


def _num(x: float) -> str:
    return f"{x:g}"


def finite_float(
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """An argparse type: a finite float in [lo, hi] ((lo, hi) where open); nan and inf refused."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got '{text}'") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"must be a finite number, got '{text}'")
        if lo is not None and (value <= lo if lo_open else value < lo):
            raise argparse.ArgumentTypeError(
                f"must be {'>' if lo_open else '>='} {_num(lo)}, got '{text}'"
            )
        if hi is not None and (value >= hi if hi_open else value > hi):
            raise argparse.ArgumentTypeError(
                f"must be {'<' if hi_open else '<='} {_num(hi)}, got '{text}'"
            )
        return value

    return parse


def int_range(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got '{text}'") from None
        if lo is not None and value < lo:
            raise argparse.ArgumentTypeError(f"must be >= {lo}, got '{text}'")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"must be <= {hi}, got '{text}'")
        return value

    return parse


positive_float = finite_float(0.0, lo_open=True)
non_negative_float = finite_float(0.0)
positive_int = int_range(1, MAX_COUNT)
non_negative_int = int_range(0, MAX_COUNT)
workers_int = int_range(1, MAX_WORKERS)  # processes (or threads) to start
seed_int = int_range(0, 2**32 - 1)  # numpy's SeedSequence takes any non-negative integer;
# 2**32 - 1 keeps the seed in the range every consumer (torch, numpy legacy) accepts
probability = finite_float(0.0, 1.0, hi_open=True)


def nonempty(what: str) -> Callable[[str], str]:
    """An argparse type: a non-blank string (`what` names it in the error)."""

    def parse(text: str) -> str:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"must be {what}, got an empty string")
        return text

    return parse


def _under_system_root(path: Path) -> str | None:
    resolved = str(path.resolve(strict=False))
    for root in SYSTEM_ROOTS:
        if resolved == root or resolved.startswith(root + "/"):
            return root
    return None


def _check_parent(path: Path, text: str) -> None:
    """The nearest existing ancestor of `path` must be a writable directory."""
    root = _under_system_root(path)
    if root is not None:
        raise argparse.ArgumentTypeError(f"'{text}' is under {root}, not a place for output")
    parent = path.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise argparse.ArgumentTypeError(f"'{text}' is under {parent}, which is a file")
    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write under {parent} (permission denied)")


def output_dir(text: str) -> Path:
    """An argparse type: a folder to write (missing, or an existing folder; not a file, not
    under a file, not under /proc, /sys or /dev). Non-empty folders are `check_out_dir`'s."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must be a folder, got an empty string")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"'{text}' is an existing file, expected a folder")
    _check_parent(path, text)
    if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot write into {path} (permission denied)")
    return path


def output_file(*suffixes: str) -> Callable[[str], Path]:
    """An argparse type: a file to write, ending in one of `suffixes` (any when none): not a
    folder, not under a file, not under /proc, /sys or /dev. An existing file is replaced."""

    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError("must be a file name, got an empty string")
        path = Path(text)
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"must be a {' or '.join(suffixes)} file, got '{text}'"
            )
        if path.is_dir() or text.endswith("/"):
            raise argparse.ArgumentTypeError(f"'{text}' is a folder, expected a file")
        _check_parent(path, text)
        if path.exists() and not os.access(path, os.W_OK):
            raise argparse.ArgumentTypeError(f"cannot overwrite {path} (permission denied)")
        return path

    return parse


def existing_file(what: str, suffixes: tuple[str, ...] = ()) -> Callable[[str], Path]:
    """An argparse type: a readable existing file; `what` names it ("checkpoint"), and a
    folder is named as one."""

    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError(f"must name a {what} file, got an empty string")
        path = Path(text)
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"'{text}' is a folder, expected a {what} file")
        if not path.exists():
            raise argparse.ArgumentTypeError(f"{what} not found: {text}")
        if not os.access(path, os.R_OK):
            raise argparse.ArgumentTypeError(f"cannot read '{text}' (permission denied)")
        if suffixes and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"must be a {what} file ({' or '.join(suffixes)}), got '{text}'"
            )
        return path

    return parse


checkpoint_file = existing_file("checkpoint")


def existing_path(what: str) -> Callable[[str], Path]:
    """An argparse type: an existing file or folder (`what`: "dataset", a file or a folder of
    them)."""

    def parse(text: str) -> Path:
        if not text.strip():
            raise argparse.ArgumentTypeError(
                f"must name a {what} file or folder, got an empty string"
            )
        path = Path(text)
        if not path.exists():
            raise argparse.ArgumentTypeError(f"{what} not found: {text}")
        return path

    return parse


def shard_spec(text: str) -> tuple[int, int]:
    """An argparse type: 'i/n' with 0 <= i < n (this machine's share of a dataset)."""
    try:
        i_text, n_text = text.split("/")
        i, n = int(i_text), int(n_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be i/n (e.g. 0/4), got '{text}'") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"i/n needs 0 <= i < n, got '{text}'")
    return i, n


def host_port(default_host: str = "127.0.0.1") -> Callable[[str], tuple[str, int]]:
    """An argparse type: 'host:port' or 'port' (host `default_host`), port 0..65535."""

    def parse(text: str) -> tuple[str, int]:
        host, sep, port = text.strip().rpartition(":")
        try:
            value = int(port)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be host:port or a port, got '{text}'") from None
        if not 0 <= value <= 65535:
            raise argparse.ArgumentTypeError(f"port must be 0..65535, got {value} in '{text}'")
        if sep and not host:
            raise argparse.ArgumentTypeError(f"the host is missing in '{text}' (host:port)")
        return (host if sep else default_host), value

    return parse


def url_with_host_port(schemes: tuple[str, ...], *, serial: bool = False) -> Callable[[str], str]:
    """An argparse type: SCHEME://HOST:PORT with SCHEME in `schemes` (and serial:///dev/X:BAUD
    when `serial`); names the part that is missing. Returns the text unchanged."""
    forms = [f"{s}://HOST:PORT" for s in schemes] + (["serial:///dev/ttyX:BAUD"] if serial else [])

    def parse(text: str) -> str:
        scheme, sep, rest = text.strip().partition("://")
        if not sep or scheme not in schemes + (("serial",) if serial else ()):
            raise argparse.ArgumentTypeError(
                f"bad connection URL '{text}' (expected {', '.join(forms)})"
            )
        where, colon, num = rest.rpartition(":")
        what = "BAUD" if scheme == "serial" else "PORT"
        if not colon or not num:
            raise argparse.ArgumentTypeError(f"bad connection URL '{text}' (missing :{what})")
        if not num.isdigit():
            raise argparse.ArgumentTypeError(
                f"bad connection URL '{text}' ({what} '{num}' is not a number)"
            )
        if not where or where == "/":
            part = "device" if scheme == "serial" else "HOST (e.g. 0.0.0.0)"
            raise argparse.ArgumentTypeError(f"bad connection URL '{text}' (the {part} is missing)")
        if scheme != "serial" and not 0 < int(num) < 65536:
            raise argparse.ArgumentTypeError(
                f"bad connection URL '{text}' (port {num} out of range 1..65535)"
            )
        if scheme == "serial" and int(num) <= 0:
            raise argparse.ArgumentTypeError(f"bad connection URL '{text}' (baud rate must be > 0)")
        return text.strip()

    return parse


def require_finite(**values: float | None) -> None:
    """WolfError unless every given value (None skipped) is a finite number; keys name options
    (underscores for dashes)."""
    for name, value in values.items():
        if value is not None and not math.isfinite(float(value)):
            raise WolfError(f"--{name.replace('_', '-')} must be a finite number, got {value}")


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default in its help, except for required options and None defaults
    (argparse's own formatter writes "(default: None)" even beside a required --out)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.required or action.default is None or action.default is argparse.SUPPRESS:
            return action.help or ""
        if isinstance(action.default, bool):
            return action.help or ""
        return super()._get_help_string(action)


probability_closed = finite_float(0.0, 1.0)  # a fraction in [0, 1]


def resolve_host(option: str, host: str, port: int) -> None:
    """WolfError naming `option` and `host` when the host name does not resolve."""
    import socket

    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (OSError, UnicodeError) as exc:
        reason = getattr(exc, "strerror", None) or str(exc)
        raise WolfError(f"{option}: cannot resolve the host '{host}' ({reason})") from None
