"""The companion's decision log: one JSON object per line, flushed as it is written.

Every safety transition and command result lands here (a flight's logs are the MAVLink tlog,
this decision log and the PX4 ULog; see docs/PHYSICAL_DRONE.md), so a flight can be
reconstructed after the fact and a crash of the companion loses at most the line being written. A record holds `time` (backend
clock, s), `wall` (Unix time, s, to line it up with the tlog and the ULog), `event`, `action`,
`reason` and any extra fields. Numpy values become JSON numbers or lists; non-finite floats
become the strings "inf", "-inf" and "nan" so every line stays standard JSON.
"""

from __future__ import annotations

import json
import math
import time as _time
from pathlib import Path
from typing import Any

import numpy as np

from wolf_planner.errors import WolfError


def _jsonable(value: Any) -> Any:
    """`value` with numpy types, tuples and non-finite floats turned into plain JSON values."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if math.isnan(f):
            return "nan"
        if math.isinf(f):
            return "inf" if f > 0 else "-inf"
        return f
    if value is None or isinstance(value, str):
        return value
    return str(value)


class DecisionLog:
    """Appends decision records to a JSON-lines file (or keeps them in memory when path is None).

    The records are also kept in `records` so the runner can summarise a flight without
    re-reading the file. A failed write (disk full) never raises: the file is closed,
    `write_error` says why, and later records are kept in memory only. Use as a context
    manager or call `close()`.
    """

    def __init__(self, path: str | Path | None = None):
        self.path = Path(path) if path is not None else None
        self.records: list[dict[str, Any]] = []
        self.write_error: str | None = None
        self._file = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._file = open(self.path, "a", encoding="utf-8")
            except OSError as exc:
                raise WolfError(f"cannot open the decision log {self.path}: {exc}") from exc

    def write(
        self, time: float, event: str, action: str | None = None, reason: str = "", **extra: Any
    ) -> dict[str, Any]:
        """Append one record and flush it to disk; returns the record as written."""
        record = {
            "time": time,
            "wall": _time.time(),
            "event": event,
            "action": action,
            "reason": reason,
            **extra,
        }
        record = _jsonable(record)
        self.records.append(record)
        if self._file is not None:
            try:
                self._file.write(json.dumps(record, allow_nan=False) + "\n")
                self._file.flush()
            except OSError as exc:  # disk full, device gone: the safety layer must go on
                self.write_error = f"{type(exc).__name__}: {exc}"
                self._close_quietly()
        return record

    def _close_quietly(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass
        self._file = None

    def events(self, event: str) -> list[dict[str, Any]]:
        """The records of one event type, in order."""
        return [r for r in self.records if r["event"] == event]

    def close(self) -> None:
        """Close the file (the records stay readable in memory)."""
        if self._file is not None:
            self._close_quietly()

    def __enter__(self) -> DecisionLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def read_decision_log(path: str | Path) -> list[dict[str, Any]]:
    """All records of a decision log file, in order; a torn last line (crash mid-write) is skipped."""
    path = Path(path)
    if not path.is_file():
        raise WolfError(f"no decision log at {path}")
    records = []
    lines = path.read_text(encoding="utf-8").splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if i == len(lines) - 1:
                break  # the companion died while writing this line
            raise WolfError(f"{path}:{i + 1} is not a JSON record: {exc.msg}") from exc
    return records
