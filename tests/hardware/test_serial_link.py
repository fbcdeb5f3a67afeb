"""serial:// MAVLink links (pyserial; TELEM2 at 921600 baud) on both `wolf fly` backends: a
pseudo-terminal stands in for the flight controller's UART, with a scripted autopilot on its
other end; the backend hears its heartbeat and telemetry and its own messages arrive there."""

from __future__ import annotations

import os
import select
import threading
import time
import tty

import numpy as np
import pytest

from hardware.backends import BackendConfig, check_serial_port, open_backend
from wolf_planner.errors import WolfError

pytest.importorskip("serial")
os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402


class PtyAutopilot:
    """A PX4-like peer on the master side of a pty: HEARTBEAT, LOCAL_POSITION_NED and
    ATTITUDE_QUATERNION at 20 Hz; what the companion sends is parsed into `received`."""

    def __init__(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        self.device = os.ttyname(self.slave)
        self.received: list[str] = []
        self._mav = M.MAVLink(self, srcSystem=1, srcComponent=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def write(self, data: bytes) -> None:  # the MAVLink encoder's file
        os.write(self.master, data)

    def _run(self) -> None:
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        while not self._stop.is_set():
            self._mav.heartbeat_send(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_STANDBY
            )
            self._mav.local_position_ned_send(0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)
            self._mav.attitude_quaternion_send(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            ready, _, _ = select.select([self.master], [], [], 0.05)
            if ready:
                for msg in parser.parse_buffer(os.read(self.master, 4096)) or []:
                    self.received.append(msg.get_type())

    def __enter__(self) -> PtyAutopilot:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(2.0)
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_serial_link_carries_mavlink_both_ways(backend):
    with PtyAutopilot() as autopilot:
        url = f"serial://{autopilot.device}:921600"
        vehicle = open_backend(backend, url, None, BackendConfig(connect_timeout=10.0))
        try:
            deadline = time.monotonic() + 10.0
            while not np.all(np.isfinite(vehicle.state().position)) and time.monotonic() < deadline:
                time.sleep(0.05)
            # NED (1, 2, -3) is ENU (2, 1, 3)
            np.testing.assert_allclose(vehicle.state().position, [2.0, 1.0, 3.0])
            while "HEARTBEAT" not in autopilot.received and time.monotonic() < deadline:
                time.sleep(0.05)
            assert "HEARTBEAT" in autopilot.received  # the companion's own messages arrived
        finally:
            vehicle.close()


def test_a_serial_port_that_will_not_open_is_one_line():
    with pytest.raises(WolfError, match="cannot open serial port /dev/nonexistent_tty"):
        check_serial_port("/dev/nonexistent_tty", 921600)
    with pytest.raises(WolfError, match="cannot open serial port"):
        open_backend("mavsdk", "serial:///dev/nonexistent_tty:921600")
    with pytest.raises(WolfError, match="baud 0 must be > 0"):
        open_backend("pymavlink", "serial:///dev/ttyACM0:0")
