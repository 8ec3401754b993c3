"""Links that survive junk (issue 18): during the formation phase a local sender sprays ~400 junk
datagrams per second per port for 8 s (random bytes, NatNet headers with lying lengths, MAVLink 2
frame starts with random lengths and bad CRCs, tests/daemon/junk_helpers.py) at one target at a time:
the vehicles' MAVLink ports (the SITL's faces), the SITL's NatNet command port, the ground station's
own udpout source ports, the mocap data port. Each run must end ok with the formation converged, and
the target's drop counters must show the junk was seen and dropped. `swarm sitl` and `swarm run` are
processes, as in a lab."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
import yaml

from daemon_helpers import ROOT, Sitl, deployment
from junk_helpers import Jammer, udp_ports_of

pytestmark = pytest.mark.e2e

SPEED = 4.0
RATE, SECONDS = 400.0, 8.0


def _wait_formation(out, proc, timeout=90.0) -> None:
    deadline = time.monotonic() + timeout
    events = out / "events.jsonl"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return
        if events.exists():
            for line in events.read_text().splitlines():
                try:
                    e = json.loads(line)
                except ValueError:
                    continue
                if e.get("kind") == "phase" and e.get("text") == "formation":
                    return
        time.sleep(0.05)
    raise AssertionError("the run never reached the formation phase")


def fly_jammed(tmp_path, target: str):
    cfg = deployment(tmp_path, "experiment_triangle_2d", {"flight": {"duration": 40.0}})
    doc = yaml.safe_load(cfg.read_text())
    data_port = int(doc["sitl"]["natnet"]["data_port"])
    out = tmp_path / "run"
    with Sitl(cfg, speed=SPEED, log=tmp_path / "sitl.log") as sitl:
        proc = subprocess.Popen([sys.executable, "-m", "swarm", "run", str(cfg), "--out", str(out), "--quiet"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        try:
            _wait_formation(out, proc)
            if target == "vehicles":
                ports = {int(v["mavlink"].rsplit(":", 1)[1]) for v in doc["vehicles"].values()}
            elif target == "natnet-server":
                ports = {int(doc["sitl"]["natnet"]["command_port"])}
            elif target == "daemon":  # its udpout source ports: every UDP socket but the mocap data socket
                ports = udp_ports_of(proc.pid) - {data_port}
                assert len(ports) == len(doc["vehicles"]), ports
            else:
                ports = {data_port}
            jammer = Jammer(ports, rate=RATE, duration=SECONDS)
            jammer.start()
            try:
                output, _ = proc.communicate(timeout=120)
            finally:
                jammer.stop()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        assert sitl.proc.poll() is None, "the SITL died"
    assert proc.returncode == 0, output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok", summary["failsafes"]
    assert summary["vehicles_armed_at_end"] == []
    # converged: the settled error is a small fraction of the initial one (as without junk)
    assert summary["error_norm_settled_mean"] < 0.25 * summary["error_norm_initial"], summary
    assert jammer.sent > 0.5 * RATE * len(ports), jammer.sent
    print(target, "sent", jammer.sent, "link_drops", summary["link_drops"], "mocap_drops", summary["mocap_drops"])
    return summary, jammer


def test_junk_to_the_vehicles_mavlink_ports(tmp_path):
    """The SITL's MAVLink faces shrug it off; the ground station's links see none of it."""
    s, _ = fly_jammed(tmp_path, "vehicles")
    assert all(d["foreign"] == 0 for d in s["link_drops"].values()), s["link_drops"]


def test_junk_to_the_sitls_natnet_command_port(tmp_path):
    """The SITL's NatNet server keeps streaming (and answering the daemon's keep-alives)."""
    s, _ = fly_jammed(tmp_path, "natnet-server")
    assert not any("mocap" in f["reason"] for f in s["failsafes"]), s["failsafes"]


def test_junk_to_the_ground_stations_mavlink_sockets(tmp_path):
    """Every link drops the junk by its source address (foreign > 0) and keeps its vehicle."""
    s, _ = fly_jammed(tmp_path, "daemon")
    assert set(s["link_drops"]) == {"1", "2", "3"}
    assert all(d["foreign"] > 0 for d in s["link_drops"].values()), s["link_drops"]
    assert not any(f["reason"].startswith("link") for f in s["failsafes"]), s["failsafes"]


def test_junk_to_the_mocap_data_port(tmp_path):
    """The in-process NatNet decoder (the shipped configs' OptiTrack path) drops it unread."""
    s, _ = fly_jammed(tmp_path, "mocap")
    assert s["mocap_drops"]["foreign"] > 0, s["mocap_drops"]
    assert not any("mocap" in f["reason"] for f in s["failsafes"]), s["failsafes"]
