"""SitlSwarm pacing: simulated time runs at K x the wall clock; a lag up to MAX_LAG (1 s wall) is caught
up, a longer stall is not followed by a burst (it catches up MAX_LAG, then keeps K x)."""
from __future__ import annotations

import time

import numpy as np
import pytest

from face_helpers import sitl, spec

from sitl.runner import MAX_LAG, SitlSwarm


def test_speed_k_paces_simulated_time():
    """Slope of simulated vs wall time over 1.5 s, sampled every 20 ms (a fit, so that a short catch-up
    after the machine was busy does not dominate)."""
    with sitl(spec(1), speed=4.0) as sw:
        time.sleep(0.2)
        samples = []
        w_end = time.monotonic() + 1.5
        while time.monotonic() < w_end:
            samples.append((time.monotonic(), sw.t))
            time.sleep(0.02)
    w, t = np.array(samples).T
    rate = np.polyfit(w, t, 1)[0]
    assert rate == pytest.approx(4.0, rel=0.1)


def test_a_stall_is_not_followed_by_a_burst():
    sp = spec(1)
    sw = SitlSwarm(sp, speed=1.0)
    face = sw.faces[0]
    real_tick = face.tick
    stalled = []

    def tick(t, dt):
        if t >= 0.3 and not stalled:
            stalled.append(t)
            time.sleep(2.5)  # the process is stopped (laptop lid, debugger)
        real_tick(t, dt)

    face.tick = tick
    sw.start()
    try:
        while not stalled:
            time.sleep(0.01)
        time.sleep(2.5 + 0.2)  # the stall, then 0.2 s
        t_after = sw.t
    finally:
        sw.stop()
    # 0.3 s before, then MAX_LAG of catch-up and ~0.2 s at 1x (a full catch-up would give ~3 s)
    assert t_after < 0.3 + MAX_LAG + 0.2 + 0.3, t_after
    assert sw.stats["lag_dropped"] > 1.0


def test_speed_must_be_positive():
    with pytest.raises(ValueError):
        SitlSwarm(spec(1), speed=0.0)
