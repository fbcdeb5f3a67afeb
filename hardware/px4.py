"""PX4's MAVLink conventions that both sides of the link share (the vehicle and the companion).

custom_mode = main_mode << 16 | sub_mode << 24 (PX4 px4_custom_mode.h); only the modes WOLF
uses or reports are named. HEARTBEAT identity: MAV_AUTOPILOT_PX4 (12), MAV_TYPE_QUADROTOR (2).
"""

from __future__ import annotations

# main modes
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7
# AUTO sub modes
SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3  # "Hold"
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

# WOLF's mode names <-> (main, sub)
MODES: dict[str, tuple[int, int]] = {
    "manual": (MAIN_MANUAL, 0),
    "altitude": (MAIN_ALTCTL, 0),
    "position": (MAIN_POSCTL, 0),
    "acro": (MAIN_ACRO, 0),
    "stabilized": (MAIN_STABILIZED, 0),
    "offboard": (MAIN_OFFBOARD, 0),
    "ready": (MAIN_AUTO, SUB_AUTO_READY),
    "takeoff": (MAIN_AUTO, SUB_AUTO_TAKEOFF),
    "hold": (MAIN_AUTO, SUB_AUTO_LOITER),
    "mission": (MAIN_AUTO, SUB_AUTO_MISSION),
    "return": (MAIN_AUTO, SUB_AUTO_RTL),
    "land": (MAIN_AUTO, SUB_AUTO_LAND),
}

MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_QUADROTOR = 2
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
ARM_KILL_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force (kill in the air)


def custom_mode(name: str) -> int:
    """PX4 custom_mode word of a WOLF mode name ('offboard', 'hold', 'land', ...)."""
    main, sub = MODES[name]
    return (main << 16) | (sub << 24)


def mode_name(custom: int) -> str:
    """WOLF mode name of a PX4 custom_mode word; 'unknown' for modes WOLF does not name."""
    main = (int(custom) >> 16) & 0xFF
    sub = (int(custom) >> 24) & 0xFF
    for name, (m, s) in MODES.items():
        if m == main and (s == sub or (m != MAIN_AUTO and s == 0)):
            return name
    return "unknown"
