"""What every part of the test vehicle shares: the clock, the parameters, the faults, the log.

The commander, the telemetry, the MAVLink receiver and the LiDAR each hold the one `Board` of
their vehicle, as PX4's modules share its uORB topics and parameter store: `t` (the vehicle
clock, s since start, advanced by the control tick), `params` (PX4 parameters as floats, int32
ones as their integer value), `faults` (the fault knobs, replaced whole), and `event()` /
`statustext()` for what the vehicle says about itself.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from hardware.sitl.config import PX4_PARAMETERS, SitlConfig
from hardware.sitl.faults import SitlFaults
from hardware.sitl.link import MavlinkLink


class Board:
    """Clock, parameters, fault knobs and event lines of one vehicle.

    Event lines read '[    t] text' (t: vehicle clock, s); the newest 1000 are kept in
    `events` and each is passed to `on_event` too.
    """

    def __init__(
        self,
        config: SitlConfig,
        link: MavlinkLink,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.link = link
        self.on_event = on_event
        self.t = 0.0
        self.params: dict[str, float] = {k: float(v) for k, (_, v) in PX4_PARAMETERS.items()}
        for name, value in config.params:
            self.params[name] = float(value)
        self.faults: SitlFaults = config.faults
        self.events: deque[str] = deque(maxlen=1000)

    def p(self, name: str) -> float:
        """The current value of PX4 parameter `name`."""
        return self.params[name]

    def event(self, text: str) -> None:
        """Log an event line stamped with the vehicle clock."""
        line = f"[{self.t:8.2f}] {text}"
        self.events.append(line)
        if self.on_event is not None:
            self.on_event(line)

    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (MAV_SEVERITY_*, at most 50 bytes of text) to the client."""
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))
