"""Live pose sources by ``mocap.type``: the one place a deployment's mocap section becomes a source.

Every live source follows `LivePoseSource` (swarm/mocap/source.py): ``fileno()`` for the event loop's
poll, ``poll()`` the frames waiting (never blocks), ``maintain()`` once a second (keep-alives,
reconnects; optional), ``close()``.  To add a mocap system: a module with an ``open_*_source(cfg)``
and one row here (docs/architecture.md).
"""
from __future__ import annotations

from typing import Any, Callable


def _natnet(cfg: dict[str, Any]):
    from swarm.mocap.natnet_client import open_natnet_source  # in this process: a frame's arrival is its datagram's

    return open_natnet_source(cfg)


def _libmotioncapture(cfg: dict[str, Any]):
    from swarm.mocap.live import open_live_source  # libmotioncapture in a child process

    return open_live_source(cfg)


#: mocap.type -> opener of a live source from the section's options
OPENERS: dict[str, Callable[[dict[str, Any]], Any]] = {"natnet": _natnet}
LIBMOTIONCAPTURE_TYPES = ("optitrack", "vicon", "qualisys", "vrpn", "mock")


def open_source(mocap) -> Any:
    """The live source of a parsed mocap section (`swarm.config` MocapConfig: type, bodies, up_axis,
    options), with the ground station's defaults (10 s connect timeout, reconnect on)."""
    cfg = dict(mocap.options)
    cfg.update(type=mocap.type, bodies=dict(mocap.bodies))
    if mocap.up_axis:
        cfg["up_axis"] = mocap.up_axis
    cfg.setdefault("connect_timeout", 10.0)
    cfg.setdefault("reconnect", True)
    opener = OPENERS.get(mocap.type, _libmotioncapture)
    return opener(cfg)
