"""SyntheticSource: frames from arrays, lost poses, PoseSource behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.mocap.source import PoseFrame
from swarm.mocap.synthetic import SyntheticSource


def test_from_arrays_builds_frames_and_lost_poses():
    t = np.array([0.0, 0.01, 0.02])
    pa = np.array([[0.0, 0.0, 1.0], [np.nan, np.nan, np.nan], [0.2, 0.0, 1.0]])
    pb = np.array([[1.0, 0.0, 0.5], [1.0, 0.1, 0.5], [1.0, 0.2, 0.5]])
    qb = np.tile([0.0, 0.0, 0.0, 1.0], (3, 1))
    src = SyntheticSource.from_arrays(t, {"a": pa, "b": pb}, {"b": qb}, valid={"b": [True, True, False]},
                                      frame_numbers=[10, 11, 12])
    frames = list(src)
    assert len(src) == 3 and [f.frame_number for f in frames] == [10, 11, 12]
    assert [f.t for f in frames] == [0.0, 0.01, 0.02]
    assert [f.bodies["a"].valid for f in frames] == [True, False, True]
    assert [f.bodies["b"].valid for f in frames] == [True, True, False]
    lost = frames[2].bodies["b"]
    assert np.isnan(lost.position).all() and np.isnan(lost.quaternion).all()  # never zero
    assert np.allclose(frames[0].bodies["a"].quaternion, [1, 0, 0, 0])  # identity by default
    assert np.allclose(frames[1].bodies["b"].position, [1.0, 0.1, 0.5])
    assert np.allclose(frames[0].bodies["b"].quaternion, [0, 0, 0, 1])
    assert len(list(src)) == 3  # can be replayed


def test_close_stops_iteration_and_order_is_checked():
    src = SyntheticSource([PoseFrame(0.0), PoseFrame(0.1), PoseFrame(0.2)])
    seen = []
    for f in src:
        seen.append(f.t)
        src.close()
    assert seen == [0.0]
    with pytest.raises(ValueError):
        SyntheticSource([PoseFrame(0.2), PoseFrame(0.1)])
