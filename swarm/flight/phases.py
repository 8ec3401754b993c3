"""The flight's phases, in order (docs/daemon.md), and the sets of phases each check or command runs in."""
from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    INIT = "init"
    CONNECT = "connect"
    PREFLIGHT = "preflight"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    FIX_FRAMES = "fix_frames"
    GOTO_START = "goto_start"
    FORMATION = "formation"
    LAND = "land"
    LANDED = "landed"


#: the ground station flies the vehicles by velocity setpoints (keep-alive, brakes on mocap loss)
STEERING = frozenset({Phase.GOTO_START, Phase.FORMATION})
#: airborne under the ground station's control (a disarmed vehicle is a failsafe)
FLYING = frozenset({Phase.HOVER, Phase.FIX_FRAMES, Phase.GOTO_START, Phase.FORMATION})
#: the in-flight failsafes run (takeoff included: links, battery, mocap)
CHECKED = frozenset({Phase.TAKEOFF}) | FLYING
