"""Fault injection of the SITL links (loss, latency), reboots, the fixed ground-station stream and several
vehicles side by side."""
from __future__ import annotations

import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from conftest import free_port
from face_helpers import ACCEPTED, GUIDED, STABILIZE, Gcs, sent_times, sitl, spec

from sitl.spec import LinkFaults


def test_loss_drops_about_half_of_the_datagrams():
    sp = spec(1, link=LinkFaults(loss=0.5), seed=3)
    with sitl(sp, speed=40.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.hb_period = 1.0  # several tries: our own heartbeats are dropped too
        g.wait("HEARTBEAT", timeout=10.0)
        t0 = sw.t
        g.run(60.0)
        t1 = sw.t
        g.pump(0.1)
        sent = sent_times(sw, M.MAVLINK_MSG_ID_HEARTBEAT)
        sent = sent[(sent >= t0) & (sent < t1)]
        got = len([t for t, m in g.msgs("HEARTBEAT", t0) if t0 <= t < t1 + 0.5])
        assert len(sent) in range(59, 62)
        # Binomial(60, 0.5): mean 30, sigma 3.9; 4.4 sigma either side
        assert 13 <= got <= 47, got
        face = sw.faces[0]
        assert 0.4 < face.stats["dropped_out"] / (face.stats["dropped_out"] + face.stats["tx"]) < 0.6
        assert face.stats["dropped_in"] >= 10  # about half of our ~60 heartbeats
        g.close()


def test_latency_delays_acks_and_telemetry_in_simulated_time():
    """0.25 s each way: an ack comes 0.5 s (simulated) after the command, telemetry is 0.25 s old."""
    L = 0.25
    sp = spec(1, link=LinkFaults(latency=L))
    with sitl(sp, speed=2.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.connect()
        rtts = []
        for mode in (GUIDED, STABILIZE, GUIDED):
            t_send = sw.t
            g.send_cmd(M.MAV_CMD_DO_SET_MODE, 1, mode)
            ack = g.wait("COMMAND_ACK", timeout=3.0)
            t_ack = next(t for t, m in reversed(g.log) if m is ack)
            rtts.append(t_ack - t_send)
            assert ack.result == ACCEPTED
        # >= 2 L by construction; + one 10 ms control tick each way + the test thread's reading delay
        assert all(2 * L - 0.005 <= r <= 2 * L + 0.1 for r in rtts), rtts
        ages = [t - m.time_boot_ms / 1000.0 for t, m in g.msgs("ATTITUDE")[-10:]]
        assert np.median(ages) == pytest.approx(L, abs=0.06)
        g.close()
    # the same without latency
    sp = spec(1)
    with sitl(sp, speed=2.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.connect()
        t_send = sw.t
        g.send_cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        ack = g.wait("COMMAND_ACK")
        t_ack = next(t for t, m in reversed(g.log) if m is ack)
        assert t_ack - t_send < 0.08
        g.close()


def test_reboot_at_a_configured_time():
    # everything below is in simulated time except the set-up: three command round trips (milliseconds of
    # work) must end before the reboot at t = 4 s; at speed 4 that is one wall second, not 0.4 s (speed 10
    # failed on a busy 2-core machine: "too slow to arm"); marked timing (tests/conftest.py)
    sp = spec(1, reboot_at=(4.0,), reboot_duration=2.0)
    with sitl(sp, speed=4.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.hb_period = 0.5
        g.connect()
        assert g.cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
        assert g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        g.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 2.0, M.MAV_PARAM_TYPE_REAL32)
        g.run(1.0)
        assert sw.t < 4.0, "too slow to arm before the reboot"
        while sw.t < 8.0:
            g.pump(0.005)
        hb = sent_times(sw, M.MAVLINK_MSG_ID_HEARTBEAT)
        before, after = hb[hb < 4.0], hb[hb >= 4.0]
        assert after[0] - before[-1] == pytest.approx(3.0, abs=0.05)  # last at ~3 s, silent 4..6 s, then 1 Hz
        assert after[0] == pytest.approx(6.0, abs=0.02)
        assert not [m for t, m in g.log if 4.05 < t < 5.95]  # nothing at all while rebooting
        face = sw.faces[0]
        first = next(m for t, m in g.log if t >= 6.0 and m.get_type() == "HEARTBEAT")
        assert first.custom_mode == STABILIZE and not first.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        att = next(m for t, m in g.log if t >= 6.0 and m.get_type() == "ATTITUDE")
        assert att.time_boot_ms < 300  # the boot clock restarted
        assert not face.armed and face.mode == STABILIZE
        assert face.params["GUID_TIMEOUT"] == 2.0  # parameters survive (EEPROM)
        assert any("reboot" in e for _, e in face.events)
        assert g.cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
        g.close()


def test_reboot_command_refused_when_armed():
    sp = spec(1)
    with sitl(sp, speed=10.0) as sw:
        g = Gcs(sw, sp.vehicles[0].port)
        g.connect()
        assert g.cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
        assert g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        assert g.cmd(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == 4  # FAILED: disarm first
        assert g.cmd(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2) == 3  # UNSUPPORTED (2: shutdown)
        assert g.cmd(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, 0, 0, 0, 0, 20190226) == ACCEPTED
        g.run(0.5)
        assert not sw.faces[0].armed and sw.faces[0].rebooting_until > sw.t
        g.close()


def test_gcs_stream_without_any_peer():
    """sitl gcs_stream: telemetry goes to a fixed address (as ArduPilot SITL to :14550) before anyone talks."""
    port = free_port()
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", port))
    rx.settimeout(3.0)
    sp = spec(1, gcs_stream=("127.0.0.1", port))
    with sitl(sp, speed=10.0):
        data, addr = rx.recvfrom(2048)
        mav = M.MAVLink(None)
        msg = mav.parse_char(data)
        assert msg is not None and msg.get_srcSystem() == 1
        assert addr[1] == sp.vehicles[0].port  # sent from the vehicle's own socket
    rx.close()


def test_several_vehicles_each_on_its_own_port_and_sysid():
    sp = spec(3)
    with sitl(sp, speed=10.0) as sw:
        gs = [Gcs(sw, v.port, target=v.sysid) for v in sp.vehicles]
        for k, g in enumerate(gs):
            hb = g.connect()
            assert hb.get_srcSystem() == k + 1
        assert gs[1].cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED) == ACCEPTED
        assert gs[1].cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
        # vehicle 3 ignores a command for sysid 2 sent to its port
        assert gs[2].cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED, target=2, timeout=1.0) is None
        assert [f.mode for f in sw.faces] == [STABILIZE, GUIDED, STABILIZE]
        assert [f.armed for f in sw.faces] == [False, True, False]
        for g in gs:
            g.pump(0.05)
            assert {m.get_srcSystem() for _, m in g.log} == {g.target}
            g.close()
