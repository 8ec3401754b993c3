"""`swarm sitl` streams every vehicle's pose over NatNet, paced in simulated time, and the real
motioncapture (libmotioncapture) OptiTrack client receives them: every rigid body, at the
configured rate x the speed-up, where the SITL's truth holds them, Z-up and Y-up."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import require  # noqa: E402  (tests/conftest.py)

require("motioncapture")  # a required component: missing, the session fails (tests/conftest.py)

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "daemon"))
from daemon_helpers import free_udp_block  # noqa: E402

from swarm.mocap.live import LiveSource  # noqa: E402


def sitl_config(tmp_path, up_axis, noise):
    base = free_udp_block(5)
    doc = {
        "name": "natnet_stream",
        "vehicles": {a: {"sysid": k + 1, "mavlink": f"udpout:127.0.0.1:{base + k}", "rigid_body": f"body{a}"}
                     for k, a in enumerate(["a", "b", "c"])},
        "sitl": {"start": {"a": [0.0, 0.0], "b": [1.5, -0.5], "c": [-0.7, 2.0]},
                 "natnet": {"command_port": base + 3, "data_port": base + 4, "rate": 120, "up_axis": up_axis,
                            "noise_position": noise}},
    }
    p = tmp_path / "natnet.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p, base + 3, doc["sitl"]["start"]


@pytest.mark.parametrize("up_axis, noise", [("z", 0.0), ("y", 0.002)])
def test_sitl_streams_every_body_at_rate_times_speed(tmp_path, up_axis, noise):
    cfg, cmd_port, starts = sitl_config(tmp_path, up_axis, noise)
    speed = 2.0
    proc = subprocess.Popen([sys.executable, "-m", "swarm", "sitl", str(cfg), "--speed", str(speed), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=ROOT)
    try:
        while not proc.stdout.readline().startswith("sitl: running"):
            pass
        names = {"a": "bodya", "b": "bodyb", "c": "bodyc"}
        src = LiveSource("optitrack", names, {"hostname": "127.0.0.1", "port_command": cmd_port}, up_axis=up_axis,
                         connect_timeout=10, frame_timeout=3)
        try:
            frames = []
            it = iter(src)
            for _ in range(20):  # settle
                next(it)
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0:
                frames.append(next(it))
        finally:
            src.close()
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    rate = (len(frames) - 1) / (frames[-1].t - frames[0].t)
    # 120 Hz of simulated time at 2x: 240 frames per wall second (the client's arrival clock)
    assert rate == pytest.approx(120 * speed, rel=0.08), rate
    for a, name in names.items():
        p = np.array([fr.bodies[name].position for fr in frames])
        assert all(fr.bodies[name].valid for fr in frames)
        truth = np.array([*starts[a], 0.0])  # resting on the floor where it started
        err = p - truth
        if noise == 0:
            assert np.abs(err).max() < 1e-6
        else:  # seeded Gaussian noise of the configured standard deviation per axis
            assert np.abs(err.mean(axis=0)).max() < 4 * noise / np.sqrt(len(p))
            assert err.std(axis=0) == pytest.approx([noise] * 3, rel=0.15)
        q = np.array([fr.bodies[name].quaternion for fr in frames])
        assert np.allclose(np.abs(q[:, 0]), 1.0, atol=1e-6)  # level, yaw 0: identity in the Z-up world
