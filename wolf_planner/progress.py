"""Stuck detection shared by every exploration loop (simulated missions, datasets, flight)."""

from __future__ import annotations


class ProgressWatchdog:
    """Flags a loop whose measured map has not grown by more than `min_growth` cells within
    `timeout` seconds (the mission then ends as 'stuck')."""

    def __init__(self, timeout: float, min_growth: int) -> None:
        self.timeout = float(timeout)
        self.min_growth = int(min_growth)
        self._best = -1
        self._best_t = 0.0

    def stuck(self, known_cells: int, now: float) -> bool:
        """Record the map size at time `now` (s); True once progress has stalled too long."""
        if known_cells > self._best + self.min_growth:
            self._best, self._best_t = known_cells, now
            return False
        return now - self._best_t > self.timeout

    @property
    def reason(self) -> str:
        return f"measured map grew < {self.min_growth} cells in {self.timeout:.0f} s"
