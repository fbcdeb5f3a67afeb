"""The shared loop's one way of detecting new scans (`ExplorationLoop.new_scan`)."""

from types import SimpleNamespace

import numpy as np

from wolf_planner.loop import ExplorationLoop
from wolf_planner.types import Scan


class CountingBackend:
    """Only the Backend members `new_scan` reads: a scan counter and the newest scan."""

    def __init__(self) -> None:
        self.scan_count = 0
        self._scan: Scan | None = None

    def add_scan(self, t: float) -> None:
        z = np.zeros(1)
        self._scan = Scan(t, np.zeros(3), np.eye(3), np.zeros((1, 3)), z, z > 0, 40.0)
        self.scan_count += 1

    def latest_scan(self) -> Scan | None:
        return self._scan


def test_new_scan_hands_each_scan_over_once_by_the_backends_count():
    loop = ExplorationLoop(SimpleNamespace(config=SimpleNamespace(control_dt=0.01)))
    backend = CountingBackend()
    assert loop.new_scan(backend) is None  # before the first scan
    backend.add_scan(0.1)
    first = loop.new_scan(backend)
    assert first is not None and first.time == 0.1
    assert loop.new_scan(backend) is None  # the same scan is not new twice
    backend.add_scan(0.1)  # a new scan with the same time stamp still counts
    second = loop.new_scan(backend)
    assert second is not None and second is not first
