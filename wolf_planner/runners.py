"""Where the exploration planner runs: in the caller's process, or in a process of its own.

Both runners take one planning cycle with `submit` and hand its reply over with `collect` at the
next cycle's tick, re-raising a planner exception there as `PlannerError`. `InlinePlanner` works
during `submit`; `PlannerProcess` returns at once and works in a child process while the
caller keeps stepping the simulation (or flying: a flight polls `ready` and streams on until the
reply is there), so one mission uses two cores (dataset episodes plan in-process). The planner
object only needs `run_cycle(request)` and `summary()`.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection


class PlannerError(Exception):
    """A planning cycle raised (or the planner process died).

    reason: one line, "ExceptionType: message" of the original exception; remote_traceback:
    its full traceback (the child's, for a planner process)."""

    def __init__(self, reason: str, remote_traceback: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.remote_traceback = remote_traceback


def _describe(exc: BaseException) -> tuple[str, str]:
    return f"{type(exc).__name__}: {exc}", traceback.format_exc()


class InlinePlanner:
    """Runs each cycle in `submit`; `collect` returns (or raises) its result at the next tick."""

    def __init__(self, planner) -> None:
        self.planner = planner
        self._result = None
        self._error: PlannerError | None = None

    def submit(self, request) -> None:
        try:
            self._result = self.planner.run_cycle(request)
        except Exception as exc:  # noqa: BLE001 (re-raised by collect, as a process would)
            self._error = PlannerError(*_describe(exc))

    def ready(self, timeout: float = 0.0) -> bool:
        """True: `collect` returns without waiting (always, the cycle ran in `submit`)."""
        return True

    def collect(self):
        error, self._error = self._error, None
        if error is not None:
            raise error
        result, self._result = self._result, None
        return result

    def summary(self) -> dict:
        return self.planner.summary()

    def close(self) -> None:
        pass


def _serve(conn) -> None:
    """Child process: receive the factory, build the planner, report 'ready' (or why not),
    then answer 'cycle' and 'summary' messages until 'close' or the parent goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    try:
        planner = conn.recv()()
    except Exception as exc:  # noqa: BLE001 (sent to the parent, which raises it)
        try:
            conn.send(("failed", exc, _describe(exc)))
        except Exception:  # noqa: BLE001 (an exception that does not pickle)
            conn.send(("failed", RuntimeError(_describe(exc)[0]), _describe(exc)))
        return
    conn.send(("ready", None, None))
    while True:
        try:
            message = conn.recv()
        except EOFError:  # the parent is gone
            return
        kind = message[0]
        if kind == "close":
            return
        try:
            result = planner.run_cycle(message[1]) if kind == "cycle" else planner.summary()
        except Exception as exc:  # noqa: BLE001 (a planner bug ends the mission, not the child)
            conn.send(("error", None, _describe(exc)))
        else:
            conn.send(("ok", result, None))


class PlannerProcess:
    """The planner built by `factory` (picklable) in a child Python process.

    The child is `python -m wolf_planner.runners FD` on one end of a socket pair (not a
    multiprocessing spawn, which would re-run the caller's main script); it gets the caller's
    sys.path. The constructor waits until the child has built the planner; an exception there
    (a bad checkpoint, an unknown tour solver) is re-raised here with its own type, so user
    mistakes stay one-line errors. Scans and commands travel pickled (about 1 MB per cycle).
    """

    def __init__(self, factory: Callable[[], object]) -> None:
        ours, theirs = socket.socketpair()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "wolf_planner.runners", str(theirs.fileno())],
            pass_fds=(theirs.fileno(),),
            stdin=subprocess.DEVNULL,
            env=env,
        )
        theirs.close()
        self._conn = Connection(ours.detach())
        self._send(factory)
        kind, exc, _ = self._receive_raw()
        if kind == "failed":
            self.close()
            raise exc

    def submit(self, request) -> None:
        self._send(("cycle", request))

    def ready(self, timeout: float = 0.0) -> bool:
        """True once the submitted cycle's reply (or the child's death) is there to `collect`,
        waiting up to `timeout` s for it: a real-time caller polls instead of blocking."""
        try:
            return self._conn.poll(timeout)
        except (EOFError, OSError):
            return True  # collect raises the PlannerError

    def collect(self):
        return self._receive()

    def summary(self) -> dict:
        self._send(("summary",))
        return self._receive()

    def close(self) -> None:
        """Ask the child to exit; kill it if it does not within 5 s."""
        if self._proc.poll() is None:
            try:
                self._conn.send(("close",))
            except OSError:
                pass
            try:
                self._proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._conn.close()

    def _send(self, message) -> None:
        try:
            self._conn.send(message)
        except OSError as exc:
            raise self._died() from exc

    def _receive(self):
        kind, result, described = self._receive_raw()
        if kind == "error":
            raise PlannerError(*described)
        return result

    def _receive_raw(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise self._died() from exc

    def _died(self) -> PlannerError:
        try:
            code = self._proc.wait(1.0)
        except subprocess.TimeoutExpired:
            code = None
        return PlannerError(f"the planner process exited (exit code {code})")


if __name__ == "__main__":
    _serve(Connection(int(sys.argv[1])))
