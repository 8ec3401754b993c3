"""sitl.natnet: the NatNet server, checked with a raw UDP client on 127.0.0.1 and by its packets.

Ports: every test picks free ports on 127.0.0.1 (a NatNet client binds the data port on all
interfaces, so nothing here uses 1510/1511).
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from sitl import natnet
from sitl.natnet import (
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_ECHOREQUEST,
    NAT_ECHORESPONSE,
    NAT_FRAMEOFDATA,
    NAT_MODELDEF,
    NAT_REQUEST_MODELDEF,
    NAT_SERVERINFO,
    NAT_UNRECOGNIZED_REQUEST,
    NatNetServer,
    decode_frame,
    decode_model_def,
    decode_server_info,
)

HOST = "127.0.0.1"


from conftest import free_port  # noqa: E402  (tests/conftest.py)


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


POS = np.array([[1.0, 2.0, 0.5], [-1.5, 0.25, 1.25], [0.0, -3.0, 2.0]])
YAWS = np.radians([30.0, -100.0, 170.0])
QUAT = np.stack([yaw_quat(y) for y in YAWS])
BODIES = [(1, "cf1"), (7, "cf7"), (3, "leader")]


def static_poses(t=None):
    def get():
        return (t() if callable(t) else t), POS, QUAT, np.ones(3, dtype=bool)

    return get


class RawClient:
    """A minimal NatNet unicast client: command socket + data socket bound on 127.0.0.1."""

    def __init__(self, command_port: int, data_port: int):
        self.server = (HOST, command_port)
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind((HOST, 0))
        self.cmd.settimeout(2.0)
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data.bind((HOST, data_port))
        self.data.settimeout(2.0)

    def request(self, message_id: int, payload: bytes = b"") -> bytes:
        self.cmd.sendto(struct.pack("<HH", message_id, len(payload)) + payload, self.server)
        reply, _ = self.cmd.recvfrom(65535)
        return reply

    def frames(self, n: int) -> list[tuple[float, bytes]]:
        out = []
        while len(out) < n:
            pkt, _ = self.data.recvfrom(65535)
            out.append((time.monotonic(), pkt))
        return out

    def close(self):
        self.cmd.close()
        self.data.close()


@pytest.fixture
def ports():
    return 0, free_port()


@pytest.mark.parametrize("version", [(4, 1), (3, 1)])
def test_connect_serverinfo_modeldef_and_frames_carry_the_truth(ports, version):
    cmd_port, data_port = ports
    with NatNetServer(BODIES, static_poses(12.5), rate_hz=240, command_port=cmd_port,
                      data_port=data_port, natnet_version=version) as srv:
        c = RawClient(srv.command_port, data_port)
        try:
            info = c.request(NAT_CONNECT)
            assert len(info) == 4 + 279  # sServerDescription payload
            d = decode_server_info(info)
            assert d["natnet_version"][:2] == version
            assert d["data_port"] == data_port and d["multicast"] is False
            assert d["clock_frequency"] == natnet.CLOCK_FREQUENCY
            assert d["multicast_group"] == "239.255.42.99"
            assert decode_model_def(c.request(NAT_REQUEST_MODELDEF), version) == BODIES
            frames = [decode_frame(p, version) for _, p in c.frames(20)]
        finally:
            c.close()
    numbers = [f["frame_number"] for f in frames]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
    for f in frames:
        assert f["timestamp"] == 12.5
        assert f["stamps"][0] == 12.5 * natnet.CLOCK_FREQUENCY
        assert [b["id"] for b in f["bodies"]] == [1, 7, 3]
        for k, b in enumerate(f["bodies"]):
            assert b["tracked"]
            np.testing.assert_allclose(b["pos"], POS[k], atol=1e-6)
            np.testing.assert_allclose(b["quat_xyzw"], QUAT[k][[1, 2, 3, 0]], atol=1e-6)


def test_frame_layout_byte_counts():
    """Sizes of the NatNet 4.1 / 3.1 frame with n rigid bodies (38 bytes each) and empty sections."""
    pos = POS[:2]
    q = QUAT[:2][:, [1, 2, 3, 0]]
    p41 = natnet.frame_packet(5, [1, 2], pos, q, [True, False], 1.0, (4, 1))
    p31 = natnet.frame_packet(5, [1, 2], pos, q, [True, False], 1.0, (3, 1))
    # 4.1: frame# 4 + (count, size) x 2 + rb count/size 8 + 2*38 + (count,size) x 5 + suffix
    #      suffix: timecode 8 + timestamp 8 + 3 stamps 24 + precision 8 + params 2 + eod 4
    assert len(p41) == 4 + 4 + 16 + 8 + 76 + 40 + 54
    # 3.1: no byte counts, no assets section, no precision timestamp
    assert len(p31) == 4 + 4 + 8 + 4 + 76 + 16 + 46
    struct.unpack_from("<HH", p41)
    assert struct.unpack_from("<HH", p41) == (NAT_FRAMEOFDATA, len(p41) - 4)
    assert [b["tracked"] for b in decode_frame(p41)["bodies"]] == [True, False]


def test_y_up_positions_and_a_yawed_body(ports):
    srv = NatNetServer(BODIES, static_poses(0.0), up_axis="y")
    f = decode_frame(srv.build_frame()[0])
    for k, b in enumerate(f["bodies"]):
        x, y, z = POS[k]
        np.testing.assert_allclose(b["pos"], [x, z, -y], atol=1e-6)
        # a yaw about the world's up (+z) is a rotation about Motive's up (+y)
        qx, qy, qz, qw = b["quat_xyzw"]
        ang = 2 * np.arctan2(qy, qw)
        assert abs(qx) < 1e-6 and abs(qz) < 1e-6
        assert np.isclose(np.angle(np.exp(1j * (ang - YAWS[k]))), 0.0, atol=1e-6)


def test_noise_is_seeded_and_has_the_configured_size():
    def run(seed):
        srv = NatNetServer(BODIES, static_poses(0.0), noise_pos=0.01, noise_rot=0.02, seed=seed)
        return [srv.build_frame()[0] for _ in range(400)]

    a, b, c = run(1), run(1), run(2)
    assert a == b and a != c
    errs, angs = [], []
    for pkt in a:
        for k, body in enumerate(decode_frame(pkt)["bodies"]):
            errs.append(np.asarray(body["pos"]) - POS[k])
            qx, qy, qz, qw = body["quat_xyzw"]
            w = abs(np.dot([qw, qx, qy, qz], QUAT[k]))
            angs.append(2 * np.arccos(min(1.0, w)))
    errs = np.array(errs)
    assert np.all(np.abs(errs.mean(axis=0)) < 0.002)
    np.testing.assert_allclose(errs.std(axis=0), 0.01, rtol=0.1)
    # rotation-vector noise of 0.02 rad per axis: RMS angle 0.02 * sqrt(3)
    assert np.sqrt(np.mean(np.square(angs))) == pytest.approx(0.02 * np.sqrt(3), rel=0.1)


def test_occlusion_windows_flag_or_omit():
    t = {"now": 0.0}
    get = static_poses(lambda: t["now"])
    for mode in ("flag", "omit"):
        srv = NatNetServer(BODIES, get, occlusions=[("cf7", 1.0, 2.0)], occlusion_mode=mode)
        seen = {}
        for now in (0.5, 1.0, 1.5, 2.0):
            t["now"] = now
            f = decode_frame(srv.build_frame()[0])
            seen[now] = {b["id"]: b for b in f["bodies"]}
        for now in (0.5, 2.0):
            assert all(b["tracked"] for b in seen[now].values()) and len(seen[now]) == 3
        for now in (1.0, 1.5):
            assert seen[now][1]["tracked"] and seen[now][3]["tracked"]
            if mode == "flag":
                assert seen[now][7]["tracked"] is False and seen[now][7]["pos"] == (0.0, 0.0, 0.0)
            else:
                assert 7 not in seen[now]


def test_untracked_and_nan_truth_are_flagged():
    pos = POS.copy()
    pos[2, 1] = np.nan
    srv = NatNetServer(BODIES, lambda: (0.0, pos, QUAT, np.array([True, False, True])))
    f = decode_frame(srv.build_frame()[0])
    assert [b["tracked"] for b in f["bodies"]] == [True, False, False]


def test_dropped_frames_keep_the_frame_count_advancing():
    srv = NatNetServer(BODIES, static_poses(0.0), drop_prob=0.3, seed=3)
    out = [srv.build_frame()[0] for _ in range(3000)]
    dropped = sum(p is None for p in out)
    assert dropped / len(out) == pytest.approx(0.3, abs=0.03)
    numbers = [decode_frame(p)["frame_number"] for p in out if p is not None]
    assert numbers == [k + 1 for k, p in enumerate(out) if p is not None]
    assert srv.stats["dropped"] == dropped


def test_rate_and_latency_on_the_wire(ports):
    cmd_port, data_port = ports
    with NatNetServer(BODIES, static_poses(time.monotonic), rate_hz=120, latency=0.05,
                      command_port=cmd_port, data_port=data_port) as srv:
        c = RawClient(srv.command_port, data_port)
        try:
            c.request(NAT_CONNECT)
            c.frames(5)
            got = c.frames(121)
        finally:
            c.close()
    arrival = np.array([a for a, _ in got])
    rate = (len(got) - 1) / (arrival[-1] - arrival[0])
    assert rate == pytest.approx(120, rel=0.05)
    # the frame's timestamp is its (simulated) exposure time; it arrives `latency` later
    lag = np.array([a - decode_frame(p)["timestamp"] for a, p in got])
    assert np.median(lag) == pytest.approx(0.05, abs=0.01)
    f = decode_frame(got[0][1])
    assert (f["stamps"][2] - f["stamps"][0]) / natnet.CLOCK_FREQUENCY == pytest.approx(0.05)


def test_bad_options_are_refused():
    with pytest.raises(ValueError):
        NatNetServer(BODIES, static_poses(0.0), rate_hz=400)
    with pytest.raises(ValueError):
        NatNetServer(BODIES, static_poses(0.0), up_axis="x")
    with pytest.raises(ValueError):
        NatNetServer(BODIES, static_poses(0.0), occlusions=[("nobody", 0, 1)])
    with pytest.raises(ValueError):
        NatNetServer([(1, "a"), (1, "b")], static_poses(0.0))
    with pytest.raises(ValueError):
        NatNetServer(BODIES, static_poses(0.0), natnet_version="2.9")


def test_disconnect_stops_the_unicast_stream(ports):
    cmd_port, data_port = ports
    with NatNetServer(BODIES, static_poses(0.0), rate_hz=200, command_port=cmd_port,
                      data_port=data_port) as srv:
        a = RawClient(srv.command_port, data_port)
        try:
            a.request(NAT_CONNECT)
            a.frames(3)
            assert srv.clients == [(HOST, data_port)]
            a.cmd.sendto(struct.pack("<HH", NAT_DISCONNECT, 0), a.server)
            time.sleep(0.2)
            assert srv.clients == []
            while True:  # drain what was in flight
                a.data.settimeout(0.05)
                try:
                    a.data.recvfrom(65535)
                except socket.timeout:
                    break
            with pytest.raises(socket.timeout):
                a.data.settimeout(0.2)
                a.data.recvfrom(65535)
        finally:
            a.close()


def test_unicast_to_the_connect_source_as_motive_3_does(ports):
    """unicast_to='source': frames go to the NAT_CONNECT sender (NatNetClient.py reads them on its
    command socket); nothing reaches the data port."""
    cmd_port, data_port = ports
    with NatNetServer(BODIES, static_poses(0.0), rate_hz=200, command_port=cmd_port,
                      data_port=data_port, unicast_to="source") as srv:
        c = RawClient(srv.command_port, data_port)
        try:
            c.request(NAT_CONNECT)
            got = []
            while len(got) < 5:
                pkt, src = c.cmd.recvfrom(65535)
                if struct.unpack_from("<H", pkt)[0] == NAT_FRAMEOFDATA:
                    got.append(decode_frame(pkt))
            assert src == (HOST, srv.command_port)
            c.data.settimeout(0.1)
            with pytest.raises(socket.timeout):
                c.data.recvfrom(65535)
        finally:
            c.close()


def test_client_timeout_drops_silent_clients_and_keepalive_keeps_them(ports):
    cmd_port, data_port = ports
    with NatNetServer(BODIES, static_poses(0.0), rate_hz=100, command_port=cmd_port,
                      data_port=data_port, client_timeout=0.3) as srv:
        c = RawClient(srv.command_port, data_port)
        try:
            c.request(NAT_CONNECT)
            for _ in range(6):  # 0.6 s of keep-alives every 0.1 s
                time.sleep(0.1)
                c.cmd.sendto(struct.pack("<HH", natnet.NAT_KEEPALIVE, 0), c.server)
            assert srv.clients == [(HOST, data_port)]
            time.sleep(0.5)
            assert srv.clients == []
        finally:
            c.close()


def test_garbage_on_the_command_port_never_stops_the_server(ports):
    cmd_port, data_port = ports
    rng = np.random.default_rng(0)
    with NatNetServer(BODIES, static_poses(0.0), rate_hz=120, command_port=cmd_port,
                      data_port=data_port) as srv:
        c = RawClient(srv.command_port, data_port)
        try:
            junk = [b"", b"\x00", b"\x00\x00\x00", b"\xff" * 4, struct.pack("<HH", 0, 60000),
                    struct.pack("<HH", 2, 3) + b"ab", struct.pack("<HH", 2, 4) + b"\xff\xfe\xfd\xfc",
                    struct.pack("<HH", 6, 0), struct.pack("<HH", 12, 2) + b"xy"]
            junk += [bytes(rng.integers(0, 256, size=int(n), dtype=np.uint8))
                     for n in rng.integers(1, 2000, size=300)]
            junk += [struct.pack("<HH", int(m), int(n)) + bytes(rng.integers(0, 256, size=int(n) % 64,
                                                                             dtype=np.uint8))
                     for m, n in zip(rng.integers(0, 16, 200), rng.integers(0, 65535, 200))]
            for j in junk:
                c.cmd.sendto(j, c.server)
            time.sleep(0.3)
            # drain replies the junk provoked, then check that the server still answers
            c.cmd.settimeout(0.05)
            try:
                while True:
                    c.cmd.recvfrom(65535)
            except socket.timeout:
                pass
            c.cmd.settimeout(2.0)
            assert decode_server_info(c.request(NAT_CONNECT))["data_port"] == data_port
            assert struct.unpack_from("<H", c.request(NAT_REQUEST_MODELDEF))[0] == NAT_MODELDEF
            echo = c.request(NAT_ECHOREQUEST, struct.pack("<Q", 1234))
            assert struct.unpack_from("<HHQ", echo) == (NAT_ECHORESPONSE, 16, 1234)
            assert struct.unpack_from("<H", c.request(99))[0] == NAT_UNRECOGNIZED_REQUEST
            frames = c.frames(10)
            assert all(struct.unpack_from("<H", p)[0] == NAT_FRAMEOFDATA for _, p in frames)
            assert srv.stats["bad_packets"] > 0
            assert all(th.is_alive() for th in srv._threads)
        finally:
            c.close()


def test_cli_streams_circles():
    cmd_port, data_port = free_port(), free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.natnet", "--bodies", "cf1,cf2", "--command-port", str(cmd_port),
         "--data-port", str(data_port), "--rate", "100", "--duration", "3", "--radius", "1.5"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert "command port" in proc.stdout.readline()
        c = RawClient(cmd_port, data_port)
        try:
            assert decode_model_def(c.request(NAT_REQUEST_MODELDEF)) == [
                (1, "cf1"), (2, "cf2")]
            assert decode_server_info(c.request(NAT_CONNECT))["data_port"] == data_port
            f = decode_frame(c.frames(1)[0][1])
        finally:
            c.close()
    finally:
        proc.kill()
        proc.wait()
    for b in f["bodies"]:
        x, y, z = b["pos"]
        assert np.hypot(x, y) == pytest.approx(1.5, abs=1e-5) and z == pytest.approx(1.0)


def test_sitl_natnet_never_imports_swarm():
    code = "import sys, sitl.natnet; sys.exit(any(m.split('.')[0] == 'swarm' for m in sys.modules))"
    env = dict(os.environ)
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0
    assert NAT_SERVERINFO == 1 and NAT_FRAMEOFDATA == 7
