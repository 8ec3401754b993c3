"""Motion-capture pose sources: one interface (`PoseFrame` iterables) for live, file and synthetic."""

from swarm.mocap.source import BodyPose, PoseFrame, PoseSource
from swarm.mocap.health import BodyHealth, MocapHealth
from swarm.mocap.motive_csv import MotiveCsvSource, MotiveTake, parse_motive_rows, read_motive_csv
from swarm.mocap.synthetic import SyntheticSource
from swarm.mocap.registry import open_source

__all__ = [
    "BodyPose",
    "PoseFrame",
    "PoseSource",
    "BodyHealth",
    "MocapHealth",
    "MotiveCsvSource",
    "MotiveTake",
    "parse_motive_rows",
    "read_motive_csv",
    "SyntheticSource",
    "open_source",
]
