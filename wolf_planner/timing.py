"""Per-module wall-clock timing for the planning loop (reported as timing_ms means)."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager


class ModuleTimer:
    """Accumulates milliseconds per named module; `means()` gives the per-call mean."""

    def __init__(self) -> None:
        self._total: dict[str, float] = defaultdict(float)
        self._count: dict[str, int] = defaultdict(int)

    @contextmanager
    def section(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, 1000.0 * (time.perf_counter() - t0))

    def add(self, name: str, ms: float) -> None:
        self._total[name] += ms
        self._count[name] += 1

    def means(self) -> dict[str, float]:
        return {k: round(self._total[k] / self._count[k], 4) for k in sorted(self._total)}
