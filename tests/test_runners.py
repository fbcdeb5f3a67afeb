"""Planner runners: a cycle submitted now is collected at the next tick, in-process or in a
child process, with planner errors and a dead child surfacing as PlannerError."""

import functools
import subprocess
import sys

import numpy as np
import pytest

from wolf_planner.errors import WolfError
from wolf_planner.runners import InlinePlanner, PlannerError, PlannerProcess


class Doubler:
    """A stand-in planner: run_cycle doubles its request and raises for a negative one."""

    def __init__(self, offset: int = 0) -> None:
        self.offset = offset
        self.seen: list[int] = []

    def run_cycle(self, request):
        if request < 0:
            raise ValueError(f"negative request {request}")
        self.seen.append(request)
        return 2 * request + self.offset

    def summary(self) -> dict:
        return {"seen": list(self.seen), "array": np.arange(3)}


def refuse():
    raise WolfError("no such checkpoint: nowhere.pt")


@pytest.fixture
def process():
    runner = PlannerProcess(functools.partial(Doubler, offset=1))
    yield runner
    runner.close()


def test_process_answers_cycles_in_order_and_keeps_its_state(process):
    for k in range(5):
        process.submit(k)
        assert process.collect() == 2 * k + 1
    summary = process.summary()
    assert summary["seen"] == [0, 1, 2, 3, 4]
    np.testing.assert_array_equal(summary["array"], np.arange(3))


def test_a_planner_exception_is_raised_at_collect_with_the_child_traceback(process):
    process.submit(-3)
    with pytest.raises(PlannerError) as err:
        process.collect()
    assert err.value.reason == "ValueError: negative request -3"
    assert "run_cycle" in err.value.remote_traceback
    process.submit(2)  # the child survives a planner error
    assert process.collect() == 5


def test_inline_runner_defers_the_error_to_collect_like_a_process():
    runner = InlinePlanner(Doubler())
    runner.submit(-1)  # no raise here: the caller keeps stepping until the next tick
    with pytest.raises(PlannerError, match="negative request -1"):
        runner.collect()
    runner.submit(4)
    assert runner.collect() == 8


def test_a_failing_factory_raises_its_own_error_in_the_parent():
    with pytest.raises(WolfError, match="no such checkpoint"):
        PlannerProcess(refuse)


def test_a_dead_child_is_a_planner_error_not_a_hang(process):
    process._proc.kill()
    process._proc.wait()
    with pytest.raises(PlannerError, match="planner process exited"):
        process.submit(1)
        process.collect()


def test_a_script_without_a_main_guard_can_start_a_planner_process():
    """The child is `python -m wolf_planner.runners`, not a multiprocessing spawn, which would
    re-run the calling script (and fail) when it has no `if __name__ == '__main__'`."""
    code = (
        "import functools\n"
        "from wolf_planner.planner import ExplorationPlanner\n"
        "from wolf_planner.runners import PlannerProcess\n"
        "p = PlannerProcess(functools.partial(ExplorationPlanner, (0, 0, 0), (4, 4, 3), 'epic'))\n"
        "print(sorted(p.summary()))\n"
        "p.close()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "['events', 'timing_cpu_ms', 'timing_ms']"
