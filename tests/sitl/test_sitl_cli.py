"""`swarm sitl CONFIG [--speed K] [--duration S] [--port-base P]` as a subprocess: vehicle lines, heartbeats on
the port, clean exits (duration, SIGINT), one-line errors (exit 2 for configs)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import free_port

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def swarm(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "swarm", *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def one_vehicle_copy(tmp_path: Path) -> Path:
    """configs/sitl/one_vehicle.yaml with its NatNet ports moved to free ones (1510 may be taken by others)."""
    raw = yaml.safe_load((ROOT / "configs" / "sitl" / "one_vehicle.yaml").read_text())
    raw["sitl"]["natnet"].update(command_port=free_port(), data_port=free_port())
    p = tmp_path / "one_vehicle.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def wait_lines(proc, n: int, timeout: float = 20.0) -> list[str]:
    lines, t_end = [], time.monotonic() + timeout
    while len(lines) < n and time.monotonic() < t_end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip("\n"))
    return lines


def heartbeat_from(port: int, timeout: float = 10.0):
    m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            m.mav.heartbeat_send(6, 8, 0, 0, 0)
            hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None:
                return hb
        return None
    finally:
        m.close()


def test_runs_for_a_duration_and_answers_heartbeats(tmp_path):
    cfg = one_vehicle_copy(tmp_path)
    port = free_port()
    t0 = time.monotonic()
    proc = swarm("sitl", cfg, "--duration", 3, "--speed", 5, "--port-base", port)
    try:
        lines = wait_lines(proc, 1)
        assert lines == [f"vehicle cf1: sysid 1 at udpout:127.0.0.1:{port}"]
        hb = heartbeat_from(port)
        assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == 3
        out, err = proc.communicate(timeout=20)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped at t = 3.00 s simulated" in out
    assert time.monotonic() - t0 < 10.0  # 3 s simulated at 5x: 0.6 s plus start-up
    assert "Traceback" not in err


def test_sigint_stops_cleanly(tmp_path):
    cfg = tmp_path / "two.yaml"
    p1, p2 = free_port(), free_port()
    cfg.write_text(f"""name: two
vehicles:
  a: {{sysid: 3, mavlink: "udpout:127.0.0.1:{p1}", rigid_body: a}}
  b: {{sysid: 4, mavlink: "udpout:127.0.0.1:{p2}", rigid_body: b}}
sitl: {{natnet: false}}
""")
    proc = swarm("sitl", cfg, "--speed", 2)
    try:
        lines = wait_lines(proc, 2)
        assert lines == [f"vehicle a: sysid 3 at udpout:127.0.0.1:{p1}", f"vehicle b: sysid 4 at udpout:127.0.0.1:{p2}"]
        assert heartbeat_from(p2).get_srcSystem() == 4
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "stopped at t =" in out and "Traceback" not in err


def test_port_base_moves_every_vehicle(tmp_path):
    cfg = tmp_path / "three.yaml"
    cfg.write_text("""vehicles:
  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}
  b: {sysid: 2, mavlink: "udpout:127.0.0.1:14570", rigid_body: b}
  c: {sysid: 3, mavlink: "udpout:127.0.0.1:14580", rigid_body: c}
sitl: {natnet: false}
""")
    base = free_port()
    while base > 65000:
        base = free_port()
    proc = swarm("sitl", cfg, "--duration", 30, "--speed", 10, "--port-base", base, "--quiet")
    try:
        lines = wait_lines(proc, 3)
        assert [ln.split(" at ")[1] for ln in lines] == [f"udpout:127.0.0.1:{base + k}" for k in range(3)]
        assert heartbeat_from(base + 2).get_srcSystem() == 3
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)


CONFIG_ERRORS = {
    "endpoint": 'vehicles:\n  cf1: {sysid: 1, mavlink: "udp-out:127.0.0.1:14560", rigid_body: cf1}\n',
    "dup_sysid": 'vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
                 '  b: {sysid: 1, mavlink: "udpout:127.0.0.1:14561", rigid_body: b}\n',
    "sitl_key": 'vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\nsitl: {speed: 3}\n',
    "param": 'vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\nsitl: {params: {X: 1}}\n',
    "natnet_rate": 'vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
                   'sitl: {natnet: {rate: -5}}\n',
    "signing": 'vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
               'signing: {key_env: FTISS_SURELY_UNSET_VAR}\n',
    "yaml": "vehicles: {a: [\n",
}


@pytest.mark.parametrize("case", sorted(CONFIG_ERRORS))
def test_config_errors_exit_2_with_one_line(tmp_path, case):
    cfg = tmp_path / f"{case}.yaml"
    cfg.write_text(CONFIG_ERRORS[case])
    proc = swarm("sitl", cfg, "--duration", 1)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and err.startswith("swarm sitl: error: ") and str(cfg) in err
    assert "Traceback" not in err and out == ""


def test_missing_file_and_bad_arguments(tmp_path):
    proc = swarm("sitl", tmp_path / "nope.yaml")
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 2 and "no such file" in err and len(err.strip().splitlines()) == 1
    cfg = tmp_path / "ok.yaml"
    cfg.write_text('vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
                   'sitl: {natnet: false}\n')
    two = tmp_path / "two.yaml"
    two.write_text('vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
                   '  b: {sysid: 2, mavlink: "udpout:127.0.0.1:14561", rigid_body: b}\nsitl: {natnet: false}\n')
    for c, args in ((cfg, ["--speed", "0"]), (cfg, ["--duration", "-1"]), (cfg, ["--port-base", "70000"]),
                    (two, ["--port-base", "65535"])):
        proc = swarm("sitl", c, *args)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 1 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)


def test_port_in_use_is_one_line(tmp_path):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    cfg = tmp_path / "busy.yaml"
    cfg.write_text(f'vehicles:\n  a: {{sysid: 1, mavlink: "udpout:127.0.0.1:{port}", rigid_body: a}}\n'
                   f'sitl: {{natnet: {{command_port: {port}}}}}\n')
    try:
        proc = swarm("sitl", cfg, "--duration", 1)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 1 and "cannot bind UDP" in err and len(err.strip().splitlines()) == 1
        proc = swarm("sitl", cfg, "--duration", 1, "--port-base", free_port())  # now NatNet's port is the busy one
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 1 and "NatNet" in err and len(err.strip().splitlines()) == 1, err
    finally:
        s.close()


def test_truth_csv(tmp_path):
    cfg = tmp_path / "t.yaml"
    cfg.write_text('vehicles:\n  a: {sysid: 1, mavlink: "udpout:127.0.0.1:14560", rigid_body: a}\n'
                   'sitl: {natnet: false}\n')
    truth = tmp_path / "out" / "truth.csv"
    proc = swarm("sitl", cfg, "--duration", 2, "--speed", 20, "--port-base", free_port(), "--truth", truth)
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    rows = truth.read_text().splitlines()
    assert rows[0].startswith("t,a_x,a_y,a_z") and 99 <= len(rows) - 1 <= 102  # 50 Hz for 2 s
    proc = swarm("sitl", cfg, "--duration", 1, "--truth", "/proc/no/such/truth.csv")
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 1 and "truth CSV" in err and "Traceback" not in err


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="Linux scheduling policies")
@pytest.mark.parametrize("sched", ["batch", "normal"])
def test_scheduling_policy_of_every_thread(tmp_path, sched):
    """swarm sitl runs SCHED_BATCH by default (the simulated vehicles never preempt the ground station on a
    shared host, as remote hardware would not); --sched normal leaves the OS default. Every thread."""
    cfg = tmp_path / "one.yaml"
    cfg.write_text(f'vehicles:\n  a: {{sysid: 1, mavlink: "udpout:127.0.0.1:{free_port()}", rigid_body: a}}\n'
                   "sitl: {natnet: false}\n")
    proc = swarm("sitl", cfg, "--sched", sched)
    try:
        lines = wait_lines(proc, 2)
        assert lines[-1].startswith("sitl: running") and (", SCHED_BATCH" in lines[-1]) == (sched == "batch")
        tids = [int(t) for t in os.listdir(f"/proc/{proc.pid}/task")]
        want = os.SCHED_BATCH if sched == "batch" else os.SCHED_OTHER
        assert len(tids) > 1 and {os.sched_getscheduler(t) for t in tids} == {want}
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=10)
    finally:
        proc.kill()
    assert proc.returncode == 0
