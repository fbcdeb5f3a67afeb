"""What the companion knows and can command of the autopilot, beside the planner's Backend view.

`VehicleStatus` is one snapshot of link, arming, mode and health; `VehicleControl` is the command
side (arm, offboard, hold, land, return, kill). The MAVSDK and pymavlink backends implement both
(and `wolf_planner.types.Backend`); the safety layer reads statuses and issues commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from wolf_planner.types import Setpoint


@dataclass(frozen=True)
class VehicleStatus:
    """Autopilot state as the companion last heard it.

    time: backend clock, s (monotonic). heartbeat_age: s since the last autopilot HEARTBEAT
    (inf before the first). flight_mode: a name of `hardware.px4.MODES` or 'unknown'.
    landed: EXTENDED_SYS_STATE says on ground; False while that is unknown. landed_known: a
    landed state was heard (EXTENDED_SYS_STATE, MAVSDK's landed state other than UNKNOWN);
    without it neither the preflight gate nor a landing may count the vehicle as on the
    ground. armable: PX4's health says it can arm (sensors, local position, home).
    """

    time: float
    link_alive: bool = False
    heartbeat_age: float = math.inf
    armed: bool = False
    flight_mode: str = "unknown"
    landed: bool = False
    landed_known: bool = False
    armable: bool = False
    local_position_ok: bool = False
    home_position_ok: bool = False

    @property
    def on_ground(self) -> bool:
        """True only when the autopilot reported a landed state and it is 'on ground'."""
        return self.landed_known and self.landed


@runtime_checkable
class VehicleControl(Protocol):
    """Commands to the autopilot. Each returns True when the autopilot accepted it (ACK)."""

    def status(self) -> VehicleStatus:
        """Latest link/arming/mode/health snapshot."""
        ...

    def arm(self) -> bool: ...

    def disarm(self) -> bool: ...

    def takeoff(self, altitude: float) -> bool:
        """Climb to `altitude` m above the takeoff point (PX4 Takeoff mode)."""
        ...

    def start_offboard(self, seed: Setpoint) -> bool:
        """Stream `seed` (the current pose) >= 1 s, switch to OFFBOARD, confirm within 3 s."""
        ...

    def stop_offboard(self) -> bool: ...

    def hold(self) -> bool: ...

    def land(self) -> bool: ...

    def return_to_launch(self) -> bool: ...

    def kill(self) -> bool:
        """Disarm in the air (MAV_CMD_COMPONENT_ARM_DISARM with param2 21196): last resort."""
        ...
