"""Motion-capture pose sources: one interface (`PoseFrame` iterables) for live, file and synthetic."""

from swarm.mocap.source import BodyPose, PoseFrame, PoseSource

__all__ = ["BodyPose", "PoseFrame", "PoseSource"]
