"""The stuck watchdog shared by missions and dataset episodes."""

from wolf_planner.progress import ProgressWatchdog


def test_watchdog_fires_only_after_timeout_without_growth():
    w = ProgressWatchdog(timeout=3.0, min_growth=10)
    assert not w.stuck(100, 0.0)
    assert not w.stuck(105, 2.0)  # growth below min_growth is no progress
    assert not w.stuck(200, 2.5)  # progress resets the clock
    assert not w.stuck(200, 5.5)
    assert w.stuck(205, 5.6)
    assert "10 cells in 3 s" in w.reason
