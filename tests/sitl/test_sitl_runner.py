"""SitlSwarm pacing: simulated time runs at K x the wall clock; a lag up to MAX_LAG (wall s) is caught
up, a longer stall is not followed by a burst (it catches up MAX_LAG, then keeps K x).

What these measure is wall time (pacing is the point), so they are bounded by what pacing promises,
not by a quiet machine: the SITL's own lag counter ``stats["lag_dropped"]`` (wall seconds it gave up
catching up: it was not scheduled) is taken out, and the tolerance is the lag it may legitimately
carry, MAX_LAG, over the measurement window."""
from __future__ import annotations

import time

import numpy as np
import pytest

from face_helpers import sitl, spec

from sitl.runner import CONTROL_DT, MAX_LAG, SitlSwarm

K = 4.0
WINDOW = 3.0  # wall s of pacing measured (net of what the SITL forgave as lag)


def test_speed_k_paces_simulated_time():
    """Simulated vs wall time, sampled every 20 ms for WINDOW wall seconds net of the SITL's dropped
    lag (sampling runs longer when the machine starved it).  Paced, sim = K (wall - dropped) - K lag
    with 0 <= lag <= MAX_LAG (plus one control tick ahead), so over the window the slope is K within
    (MAX_LAG + 2 ticks) / WINDOW, whatever the load: 9 % at 3 s.  A SITL that ran 10 % fast or slow
    without being starved fails; the dropped lag itself must stay below a quarter of the window (a
    one-vehicle SITL at 4x needs a few % of a core; with both cores busy it still gets about half of
    one), so a SITL that simply ran slow and counted it as lag fails too."""
    with sitl(spec(1), speed=K) as sw:
        time.sleep(0.2)
        samples = []
        w0, d0 = time.monotonic(), sw.stats["lag_dropped"]
        while time.monotonic() - w0 - (sw.stats["lag_dropped"] - d0) < WINDOW:
            assert time.monotonic() - w0 < 10 * WINDOW, "the SITL was starved for the whole window"
            samples.append((time.monotonic(), sw.t, sw.stats["lag_dropped"]))
            time.sleep(0.02)
    w, t, d = np.array(samples).T
    paced = w - d  # wall time the SITL was paced against
    rate = np.polyfit(paced, t, 1)[0]
    dropped = d[-1] - d[0]
    print(f"rate {rate:.3f} (K = {K}) over {paced[-1] - paced[0]:.2f} s paced, "
          f"{w[-1] - w[0]:.2f} s of wall, {dropped:.3f} s of lag dropped")
    assert rate == pytest.approx(K, rel=(MAX_LAG + 2 * CONTROL_DT) / WINDOW)
    assert dropped < WINDOW / 4, dropped
    # never ahead of pacing: between any two samples simulated time gained at most K x the paced wall
    # time, plus the lag it may have been catching up and one tick
    gain = (t[None, :] - t[:, None]) - K * (paced[None, :] - paced[:, None])
    assert gain[np.triu_indices(len(t), 1)].max() <= K * MAX_LAG + 2 * CONTROL_DT + 1e-6


def test_a_stall_is_not_followed_by_a_burst():
    """A 2.5 s stall of the SITL's own thread: afterwards it catches up MAX_LAG, not the stall.  Bounded
    against the wall time the test thread measured since the stall ended (its own scheduling delay does
    not matter): at 1x, t <= t_stall + MAX_LAG + (wall since resume) + a tick; a full catch-up would be
    2.5 s more."""
    sp = spec(1)
    sw = SitlSwarm(sp, speed=1.0)
    face = sw.faces[0]
    real_tick = face.tick
    stalled = []

    def tick(t, dt):
        if t >= 0.3 and not stalled:
            time.sleep(2.5)  # the process is stopped (laptop lid, debugger)
            stalled.append((t, time.monotonic()))
        real_tick(t, dt)

    face.tick = tick
    sw.start()
    try:
        while not stalled:
            time.sleep(0.01)
        time.sleep(0.2)
        t_after, w_after = sw.t, time.monotonic()
    finally:
        sw.stop()
    t_stall, w_resume = stalled[0]
    since = w_after - w_resume
    print(f"stalled at {t_stall:.3f}, {t_after:.3f} s {since:.3f} s of wall after the resume, "
          f"lag dropped {sw.stats['lag_dropped']:.3f} s")
    assert t_after <= t_stall + MAX_LAG + since + 2 * CONTROL_DT, (t_after, t_stall, since)
    assert t_after < t_stall + 2.5, t_after  # no full catch-up, however late the test thread woke
    assert sw.stats["lag_dropped"] > 2.5 - MAX_LAG - 0.1


def test_speed_must_be_positive():
    with pytest.raises(ValueError):
        SitlSwarm(spec(1), speed=0.0)
