"""`wolf sitl`: a MuJoCo-backed MAVLink vehicle that behaves like PX4 where a client can tell.

`SitlVehicle` flies the simulated quadrotor in real time behind a PX4-like MAVLink link on
loopback UDP (PX4 SITL's ports: it sends to 127.0.0.1:14540 from 127.0.0.1:14580) and streams
its LiDAR as VLP-16 packets (127.0.0.1:2368); `SitlFaults` are the ways it misbehaves on purpose.
`hardware/sitl/vehicle.py` lists the modules it is made of.

Boundary: this package is the only part of `hardware/` that may import `wolf_sim` (the
simulator is what it wraps). Everything else in `hardware/` flies a real drone and must run
without the simulator installed; tests/hardware/test_sitl.py checks it.
"""

from hardware.sitl.config import PX4_PARAMETERS, SitlConfig, SitlStatus
from hardware.sitl.faults import SitlFaults, parse_deny
from hardware.sitl.vehicle import SitlVehicle

__all__ = ["PX4_PARAMETERS", "SitlConfig", "SitlFaults", "SitlStatus", "SitlVehicle", "parse_deny"]
