"""Per-module timing for the planning loop: wall-clock and this thread's CPU time, as means.

The CPU figure is what a section costs when it has a core to itself (the paper's Table II is
measured that way); on a shared, loaded machine the wall figure also counts the time the
section waited for a core. Compiled kernels and the world model (torch at one intra-op thread,
`wolf_model.loading`) run in the calling thread, so its CPU clock sees all of their work.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager


class ModuleTimer:
    """Accumulates wall and CPU milliseconds per named module; `means()` / `cpu_means()` give
    the per-call means."""

    def __init__(self) -> None:
        self._wall: dict[str, float] = defaultdict(float)
        self._cpu: dict[str, float] = defaultdict(float)
        self._count: dict[str, int] = defaultdict(int)

    @contextmanager
    def section(self, name: str):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            self._wall[name] += 1000.0 * (time.perf_counter() - t0)
            self._cpu[name] += 1000.0 * (time.thread_time() - c0)
            self._count[name] += 1

    def means(self) -> dict[str, float]:
        """Mean wall-clock ms per call of each module."""
        return self._means(self._wall)

    def cpu_means(self) -> dict[str, float]:
        """Mean CPU ms (of the thread that ran it) per call of each module."""
        return self._means(self._cpu)

    def _means(self, totals: dict[str, float]) -> dict[str, float]:
        return {k: round(totals[k] / self._count[k], 4) for k in sorted(totals)}
