"""What the simulated vehicles need from the process that hosts them (`sitl.runner.SitlSwarm` is one).

`VehicleHost` is what the protocol-free vehicle logic (`sitl.mavlink.copter.Copter`) reads: the
simulated clock, the shared `VehicleBank`, the attitude views the host refreshes every control tick,
and an event log.  `FaceHost` adds what a MAVLink face uses: the swarm spec (geodetic origin, GPS
emulation, vision fusion, reboot duration), the wall-clock epoch of SYSTEM_TIME and the recorder of
every message in and out.  A face sends on its own socket; the host only paces and polls.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .spec import SitlSpec
    from .vehicles import VehicleBank


class VehicleHost(Protocol):
    bank: "VehicleBank"
    euler_ned: np.ndarray  # (n, 3) roll, pitch, yaw of each body in its vehicle's local NED frame
    yaw_ned: np.ndarray  # (n,) yaw in the local NED frame (clockwise from north)
    yaw_world: np.ndarray  # (n,) yaw in the world frame (counter-clockwise from +x)

    @property
    def t(self) -> float:
        """Simulated time, s."""
        ...

    def log_event(self, vehicle: str, text: str) -> None:
        ...


class FaceHost(VehicleHost, Protocol):
    spec: "SitlSpec"
    epoch: float  # Unix time at simulated t = 0

    def record_in(self, face: Any, msg: Any) -> None:
        """A message a face accepted (decoded)."""
        ...

    def record_out(self, face: Any, buf: bytes) -> None:
        """The bytes of a message a face sent (or queued behind its link latency)."""
        ...
