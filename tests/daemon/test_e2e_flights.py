"""End to end against the SITL over real sockets: `swarm sitl` and `swarm run` in two processes,
MAVLink on UDP, mocap through the motioncapture OptiTrack client from the SITL's NatNet server,
wind + turbulence + a biased velocity estimate (configs/sitl/)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from daemon_helpers import Sitl, deployment, read_csv, swarm_run

pytest.importorskip("motioncapture")


def fly(tmp_path, name, overrides=None, speed=5.0, tag="run"):
    cfg = deployment(tmp_path, name, overrides)
    out = tmp_path / tag
    with Sitl(cfg, speed=speed, log=tmp_path / f"{tag}-sitl.log"):
        res = swarm_run(cfg, out)
    assert res.returncode == 0, res.stdout + res.stderr
    return cfg, out, json.loads((out / "summary.json").read_text())


def tail_mean(out, frac=0.25):
    rows = read_csv(out / "timeseries.csv")
    t = np.array([float(r["t"]) for r in rows])
    cols = [c for c in rows[0] if c.startswith("err_")]
    e = np.array([[float(r[c]) for c in cols] for r in rows])
    norm = np.linalg.norm(e, axis=1)
    return float(norm[t >= t[-1] * (1 - frac)].mean()), t, norm


def test_triangle_in_wind_converges_estimates_the_bias_and_beats_ke0(tmp_path):
    """Experiment triangle (2D, moving leaders): the follower's estimate converges to Theorem 3's
    Q^T (w - v*) in its own NED frame (w = -bias = [0.1, -0.1, 0], heading offset 35 deg), and the
    same flight with ke = 0 ends with a clearly larger error."""
    _, out, s = fly(tmp_path, "experiment_triangle_2d", tag="ftiss")
    assert s["status"] == "ok" and s["vehicles_armed_at_end"] == []
    ftiss, _, _ = tail_mean(out)
    # Theorem 3: w_hat -> Q^T (w - v*); v* = [-0.05, 0, 0] after t = 19 s; Q^T = M = F Rz(-35 deg)
    h = math.radians(35.0)
    w_minus_v = np.array([0.1 + 0.05, -0.1, 0.0])
    rz = np.array([[math.cos(-h), -math.sin(-h), 0], [math.sin(-h), math.cos(-h), 0], [0, 0, 1]])
    F = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]])
    expect = F @ rz @ w_minus_v
    w_hat = np.array(s["w_hat_final"]["3"])
    # turbulence (sigma 0.1 m/s, L 10 m) and the limit cycle leave a few cm/s on the estimate
    assert np.linalg.norm(w_hat[:2] - expect[:2]) < 0.04, (w_hat, expect)
    _, out0, s0 = fly(tmp_path, "experiment_triangle_2d", {"control": {"ke": 0.0}}, tag="ke0")
    base, _, _ = tail_mean(out0)
    assert s0["status"] == "ok"
    assert base > 2.0 * ftiss, (ftiss, base)


def test_replay_of_a_flight_reproduces_its_setpoints_exactly(tmp_path):
    import subprocess
    import sys

    cfg, out, s = fly(tmp_path, "experiment_triangle_2d", {"flight": {"duration": 8.0}})
    r = subprocess.run([sys.executable, "-m", "swarm", "replay", str(out), "--out", str(tmp_path / "rep")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    rep = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert rep["identical"] and rep["frames"] == s["formation_frames"] > 500
