"""ModuleTimer: wall-clock and CPU means per section."""

import threading
import time

from wolf_planner.timing import ModuleTimer


def test_a_waiting_section_costs_wall_time_but_no_cpu_and_work_costs_cpu():
    timer = ModuleTimer()
    release = threading.Event()
    threading.Timer(0.05, release.set).start()
    with timer.section("wait"):
        release.wait()  # blocked, as a section waiting for a core or a reply would be
    with timer.section("work"):
        total, t0 = 0, time.thread_time()
        while time.thread_time() - t0 < 0.02:  # 20 ms of this thread's CPU, however slow
            total += 1
    wall, cpu = timer.means(), timer.cpu_means()
    assert set(wall) == set(cpu) == {"wait", "work"}
    assert wall["wait"] >= 45.0 and cpu["wait"] < 0.5 * wall["wait"]
    assert cpu["work"] >= 19.0 and wall["work"] >= cpu["work"] - 1.0


def test_means_are_per_call():
    timer = ModuleTimer()
    for _ in range(3):
        with timer.section("a"):
            t0 = time.thread_time()
            while time.thread_time() - t0 < 0.01:  # 10 ms of CPU per call
                pass
    assert 9.0 <= timer.cpu_means()["a"] < 25.0  # the mean of three calls, not their sum (30)
