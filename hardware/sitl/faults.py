"""Fault knobs of the test vehicle: the ways `wolf sitl` can misbehave on purpose.

`SitlFaults` is frozen; a running vehicle takes a new one with `SitlVehicle.set_faults(...)`
(in process, between ticks) and every knob acts from the next message on. Times are seconds of
the vehicle clock (wall-paced, 0 when the vehicle starts). Malformed MAVLink input is not a knob:
the vehicle always drops and counts it (`SitlStatus.malformed_datagrams`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hardware import px4
from wolf_planner.errors import WolfError

FAULT_CLOCKS = ("boot", "offboard")


@dataclass(frozen=True)
class SitlFaults:
    """What to break. The defaults break nothing.

    drop_acks: fraction 0..1 of COMMAND_ACKs not sent (the command still runs).
    deny_all / deny_commands: answer every command, or those MAV_CMD ids, with MAV_RESULT_DENIED
    without running them. heartbeats: False stops HEARTBEAT (other telemetry keeps flowing);
    heartbeat_stop_after: stop them after this many s. misreport_mode: a `hardware.px4.MODES`
    name the HEARTBEAT claims whatever the real mode. lidar_stop_after: s, then no more LiDAR
    packets. lidar_garble: send random bytes of random lengths instead of LiDAR packets.
    unhealthy: preflight checks fail (SYS_STATUS clears the PREARM_CHECK health bit, arming is
    denied). fault_clock: what the *_stop_after times count from: "boot" (the vehicle start) or
    "offboard" (the first entry into OFFBOARD: a fault mid-exploration however long the client
    took to get there).
    """

    drop_acks: float = 0.0
    deny_all: bool = False
    deny_commands: tuple[int, ...] = ()
    heartbeats: bool = True
    heartbeat_stop_after: float | None = None
    misreport_mode: str | None = None
    lidar_stop_after: float | None = None
    lidar_garble: bool = False
    unhealthy: bool = False
    fault_clock: str = "boot"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.drop_acks) and 0.0 <= self.drop_acks <= 1.0):
            raise WolfError(f"drop_acks must be a fraction in [0, 1], got {self.drop_acks}")
        object.__setattr__(self, "deny_commands", tuple(int(c) for c in self.deny_commands))
        for key in ("heartbeat_stop_after", "lidar_stop_after"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise WolfError(f"{key} must be >= 0 s, got {value}")
        if self.fault_clock not in FAULT_CLOCKS:
            raise WolfError(
                f"fault_clock must be one of {', '.join(FAULT_CLOCKS)}, got '{self.fault_clock}'"
            )
        if self.misreport_mode is not None and self.misreport_mode not in px4.MODES:
            raise WolfError(
                f"misreport_mode must be one of {', '.join(px4.MODES)}, got '{self.misreport_mode}'"
            )

    def denies(self, command: int) -> bool:
        """True if MAV_CMD `command` is to be answered DENIED without running."""
        return self.deny_all or int(command) in self.deny_commands

    def heartbeat_on(self, t: float, t_offboard: float | None = None) -> bool:
        """True if a HEARTBEAT may go out at vehicle time t (s); t_offboard: when the vehicle
        first entered OFFBOARD (None: not yet)."""
        if not self.heartbeats:
            return False
        return self._before(self.heartbeat_stop_after, t, t_offboard)

    def lidar_on(self, t: float, t_offboard: float | None = None) -> bool:
        """True if LiDAR packets (real or garbage) may go out at vehicle time t (s)."""
        return self._before(self.lidar_stop_after, t, t_offboard)

    def _before(self, stop_after: float | None, t: float, t_offboard: float | None) -> bool:
        if stop_after is None:
            return True
        if self.fault_clock == "offboard":
            return t_offboard is None or t - t_offboard < stop_after
        return t < stop_after


def parse_deny(text: str) -> tuple[bool, tuple[int, ...]]:
    """'all' or a comma list of MAV_CMD ids ('400,22') -> (deny_all, deny_commands)."""
    text = text.strip()
    if text.lower() == "all":
        return True, ()
    try:
        ids = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError as exc:
        raise WolfError(
            f"--deny-commands: expected 'all' or ids like 400,22, got '{text}'"
        ) from exc
    if not ids or min(ids) < 0 or max(ids) > 65535:
        raise WolfError(f"--deny-commands: expected MAV_CMD ids in 0..65535, got '{text}'")
    return False, ids
