"""swarm.vehicles.mavlink.mavpack.SetpointSender: packets byte-identical to pymavlink's, link state kept consistent.

The reference is always pymavlink itself: a "twin" MAVLink object with a copy of the link's state
(seq, source ids, signing) that builds the same messages with set_position_target_local_ned_send.
What the sender produced is read where it really goes: a UDP socket on loopback, or the tlog file.
"""
from __future__ import annotations

import math
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.vehicles.mavlink.link import MASK_POSITION_YAW, MASK_VELOCITY_YAW, TlogWriter, VehicleLink, mavlink, mavutil
from swarm.vehicles.mavlink.mavpack import CRC_EXTRA, MSG_ID, ROW_DTYPE, SetpointSender, finish_rows, x25crc

KEY = bytes(range(32))
RNG_SEED = 20240611


# ---------------------------------------------------------------- helpers
class Capture:
    """A file-like pymavlink writes to: every packet it 'sends'."""

    def __init__(self):
        self.packets: list[bytes] = []

    def write(self, buf) -> None:
        self.packets.append(bytes(buf))


def twin(link: VehicleLink) -> tuple[object, Capture]:
    """A pymavlink MAVLink object with the same state as the link's (seq, ids, signing)."""
    src = link.conn.mav
    cap = Capture()
    mav = mavlink.MAVLink(cap, srcSystem=src.srcSystem, srcComponent=src.srcComponent)
    mav.seq = src.seq
    s, d = src.signing, mav.signing
    d.secret_key, d.sign_outgoing, d.link_id, d.timestamp = s.secret_key, s.sign_outgoing, s.link_id, s.timestamp
    return mav, cap


def same_state(link: VehicleLink, ref) -> None:
    mav = link.conn.mav
    assert (mav.seq, mav.total_packets_sent, mav.total_bytes_sent) == (
        ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
    assert mav.signing.timestamp == ref.signing.timestamp


def ref_send(ref, link: VehicleLink, t: int, mask: int, p, v, yaw: float, frame: int = 1) -> None:
    ref.set_position_target_local_ned_send(int(t) & 0xFFFFFFFF, link.sysid, link.compid, frame, int(mask),
                                           float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]),
                                           float(v[2]), 0.0, 0.0, 0.0, float(yaw), 0.0)


def receiver() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def drain(sock: socket.socket, timeout: float = 0.05) -> list[bytes]:
    """Every datagram waiting on sock (waits up to `timeout` for the first)."""
    out = []
    sock.settimeout(timeout)
    try:
        while True:
            out.append(sock.recv(4096))
            sock.settimeout(0.01)
    except (TimeoutError, BlockingIOError):
        pass
    return out


class Fleet:
    """VehicleLinks on udpout to loopback receivers, closed at the end of the test."""

    def __init__(self):
        self.links: list[VehicleLink] = []
        self.rx: list[socket.socket] = []

    def add(self, sysid: int, compid: int = 1, *, gcs=(255, 190), key: bytes | None = None,
            link_id: int = 0, timestamp: int = 1_000_000, tlog: TlogWriter | None = None) -> VehicleLink:
        sock = receiver()
        link = VehicleLink(f"v{len(self.links)}", f"udpout:127.0.0.1:{sock.getsockname()[1]}", sysid, compid,
                           gcs_sysid=gcs[0], gcs_compid=gcs[1], signing_key=key, tlog=tlog)
        if key is not None:
            link.conn.mav.signing.link_id = link_id
            link.conn.mav.signing.timestamp = timestamp
        self.links.append(link)
        self.rx.append(sock)
        return link

    def close(self) -> None:
        for link in self.links:
            link.close()
        for sock in self.rx:
            sock.close()


@pytest.fixture
def fleet():
    f = Fleet()
    yield f
    f.close()


def random_batch(rng: np.random.Generator, k: int):
    t = rng.integers(-2**40, 2**40, k)
    t[0] = 2**32 + 12345  # > 2^32: masked
    pos = rng.normal(0, 50, (k, 3))
    vel = rng.normal(0, 3, (k, 3))
    yaw = rng.uniform(-4, 4, k)
    yaw[rng.random(k) < 0.3] = math.nan
    pos[rng.random((k, 3)) < 0.1] = -0.0
    return t, pos, vel, yaw


# ---------------------------------------------------------------- layout and kernel
def test_row_layout_is_pymavlinks_payload():
    """The structured row's payload bytes are what pymavlink's struct packs for the same fields."""
    row = np.zeros(1, ROW_DTYPE)
    vals = dict(time_boot_ms=0xDEADBEEF, pos=(1.5, -2.25, 3e-3), vel=(-4.0, 5.5, -6e5), acc=(7.0, -8.0, 9.0),
                yaw=-1.25, yaw_rate=0.5, type_mask=0xBEEF, target_system=17, target_component=201,
                coordinate_frame=7)
    for name, v in vals.items():
        row[name] = v
    ref = mavlink.MAVLink_set_position_target_local_ned_message.unpacker.pack(
        vals["time_boot_ms"], *vals["pos"], *vals["vel"], *vals["acc"], vals["yaw"], vals["yaw_rate"],
        vals["type_mask"], vals["target_system"], vals["target_component"], vals["coordinate_frame"])
    assert row.tobytes()[10:63] == ref
    assert (MSG_ID, CRC_EXTRA) == (84, mavlink.MAVLink_set_position_target_local_ned_message.crc_extra)


def test_kernel_crc_and_truncation_match_pymavlink_on_random_rows():
    rng = np.random.default_rng(RNG_SEED)
    n = 300
    u8 = np.zeros((n, ROW_DTYPE.itemsize), np.uint8)
    u8[:, 0] = 0xFD
    u8[:, 2:63] = rng.integers(0, 256, (n, 61))
    u8[:, 2] &= 1
    for j in range(n):  # zero a random tail of the payload (and sometimes all of it)
        u8[j, 10 + int(rng.integers(0, 54)):63] = 0
    lengths = np.zeros(n, np.int64)
    expect = []
    for r in u8:
        payload = bytes(r[10:63])
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        head = bytes([r[0], plen]) + bytes(r[2:10])
        crc = mavlink.x25crc(head[1:] + payload[:plen])
        crc.accumulate(bytes([CRC_EXTRA]))
        expect.append((plen, crc.crc, 10 + plen + 2 + (13 if r[2] & 1 else 0)))
    finish_rows(u8, n, CRC_EXTRA, lengths)
    for j, (plen, crc, length) in enumerate(expect):
        assert u8[j, 1] == plen
        assert int(u8[j, 10 + plen]) | int(u8[j, 11 + plen]) << 8 == crc
        assert lengths[j] == length
    assert x25crc(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value


# ---------------------------------------------------------------- byte identity
def test_packets_byte_identical_to_pymavlink_over_many_batches_and_a_seq_wrap(fleet):
    """Different target and source ids, signing on two links (one at the 48-bit timestamp wrap),
    random values with NaN yaw and -0.0, masked time_boot_ms; seq starts at 250 on some links."""
    fleet.add(1, 1)
    fleet.add(7, 1, gcs=(254, 191))
    fleet.add(42, 3, gcs=(1, 0), key=KEY, link_id=3, timestamp=123_456_789)
    fleet.add(200, 250, key=b"\xAA" * 32, link_id=200, timestamp=2**48 - 3)
    fleet.add(0, 0, gcs=(0, 0))  # zero targets: payload tail is zero when the frame is 0
    links = fleet.links
    for link in links[::2]:
        link.conn.mav.seq = 250
    refs = [twin(link) for link in links]
    sender = SetpointSender(links)
    rng = np.random.default_rng(RNG_SEED)
    n_batches = 12
    for b in range(n_batches):
        idx = rng.permutation(len(links))[: rng.integers(1, len(links) + 1)]
        if b == 4:
            idx = rng.permutation(len(links))
        k = len(idx)
        t, pos, vel, yaw = random_batch(rng, k)
        frame = [1, 0, 7][b % 3]
        mask = np.where(rng.random(k) < 0.5, MASK_VELOCITY_YAW, MASK_POSITION_YAW)
        if b == 4:  # frame 0, all-zero values: zero-target link's payload is all zeros, pymavlink keeps 1 byte
            t[:], pos[:], vel[:], yaw[:], mask[:] = 0, 0.0, 0.0, 0.0, 0
        assert sender.send(idx, t, mask, pos, vel, yaw, frame=frame) == k
        for j, i in enumerate(idx):
            ref, cap = refs[i]
            ref_send(ref, links[i], t[j], mask[j], pos[j], vel[j], yaw[j], frame)
            got = fleet.rx[i].recv(4096)
            assert got == cap.packets[-1], f"batch {b} link {i}"
            same_state(links[i], ref)
    for (ref, cap), link in zip(refs, links):
        same_state(link, ref)
        assert link.stats["tx"] == len(cap.packets)
        assert link.stats.get("tx_err", 0) == 0
    wrapped = [cap.packets for ref, cap in refs[::2]]
    assert any(p[4] == 255 for ps in wrapped for p in ps) and any(p[4] < 10 for ps in wrapped for p in ps[1:])
    assert any(p[1] == 1 for _, cap in refs for p in cap.packets)  # the all-zero batch truncated to 1 byte
    assert any(1 < p[1] < 53 for _, cap in refs for p in cap.packets)  # some partial truncation
    assert refs[3][0].signing.timestamp > 2**48  # the 48-bit field wrapped on the wire


def test_repeated_index_sends_two_packets_in_order(fleet):
    a, b = fleet.add(1), fleet.add(2, key=KEY)
    (ra, ca), (rb, cb) = twin(a), twin(b)
    sender = SetpointSender(fleet.links)
    idx = [0, 1, 0, 0, 1]
    t = np.arange(5) * 10
    vel = np.arange(15.0).reshape(5, 3)
    assert sender.send(idx, t, MASK_VELOCITY_YAW, np.zeros((5, 3)), vel, np.full(5, 0.5)) == 5
    for j, i in enumerate(idx):
        ref, link = (ra, a) if i == 0 else (rb, b)
        ref_send(ref, link, t[j], MASK_VELOCITY_YAW, (0, 0, 0), vel[j], 0.5)
    assert drain(fleet.rx[0]) == ca.packets and [p[4] for p in ca.packets] == [0, 1, 2]
    assert drain(fleet.rx[1]) == cb.packets
    same_state(a, ra)
    same_state(b, rb)


# ---------------------------------------------------------------- interleaving and decoding
def parse_all(datagrams: list[bytes], mav=None) -> list:
    mav = mav or mavlink.MAVLink(None)
    out = []
    for d in datagrams:
        msgs = mav.parse_buffer(d)
        assert msgs is not None and len(msgs) == 1, d
        out.append(msgs[0])
    return out


def test_interleaves_with_pymavlink_sends_and_decodes(fleet):
    link = fleet.add(5, 1)
    other = fleet.add(6, 1)
    sender = SetpointSender([other, link])
    rng = np.random.default_rng(1)
    sent = []
    link.heartbeat()
    for _ in range(3):
        t, pos, vel, yaw = random_batch(rng, 2)
        sender.send([1, 0], t, MASK_VELOCITY_YAW, pos, vel, yaw)
        sent.append((t[0], pos[0], vel[0], yaw[0]))
        link.heartbeat()
    link.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4)
    msgs = parse_all(drain(fleet.rx[0]))
    types = [m.get_type() for m in msgs]
    assert types == ["HEARTBEAT"] + ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"] * 3 + ["COMMAND_LONG"]
    assert [m.get_seq() for m in msgs] == list(range(len(msgs)))  # consecutive, nothing lost
    assert link.conn.mav.seq == len(msgs) and link.stats["tx"] == len(msgs)
    f32 = lambda x: struct.unpack("<f", struct.pack("<f", x))[0]  # noqa: E731
    for m, (t, p, v, yaw) in zip([m for m in msgs if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"], sent):
        assert (m.get_srcSystem(), m.get_srcComponent()) == (255, 190)
        assert (m.target_system, m.target_component, m.coordinate_frame) == (5, 1, 1)
        assert m.type_mask == MASK_VELOCITY_YAW and m.time_boot_ms == int(t) & 0xFFFFFFFF
        assert [m.x, m.y, m.z, m.vx, m.vy, m.vz] == [f32(x) for x in (*p, *v)]
        assert (math.isnan(m.yaw) and math.isnan(yaw)) or m.yaw == f32(yaw)
        assert [m.afx, m.afy, m.afz, m.yaw_rate] == [0.0] * 4


def test_signed_packets_verify_with_the_key_and_fail_with_another(fleet):
    link = fleet.add(9, 1, key=KEY, link_id=4, timestamp=5_000_000)
    sender = SetpointSender([link])
    link.heartbeat()
    for j in range(4):
        sender.send([0], [j], MASK_VELOCITY_YAW, np.zeros((1, 3)), [[0.1 * j, 0, 0]], [0.0])
        link.heartbeat()  # pymavlink signs after us: its timestamps must keep increasing
    datagrams = drain(fleet.rx[0])
    assert len(datagrams) == 9 and all(d[2] == 1 and len(d) == d[1] + 25 for d in datagrams)
    good = mavlink.MAVLink(None)
    good.signing.secret_key = KEY
    msgs = parse_all(datagrams, good)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] + ["SET_POSITION_TARGET_LOCAL_NED", "HEARTBEAT"] * 4
    assert good.signing.goodsig_count == 9 and good.signing.badsig_count == 0
    stamps = [int.from_bytes(d[-12:-6], "little") for d in datagrams]
    assert stamps == list(range(5_000_000, 5_000_009)) and link.conn.mav.signing.timestamp == 5_000_009
    assert {d[-13] for d in datagrams} == {4}
    bad = mavlink.MAVLink(None)
    bad.signing.secret_key = bytes(32)
    for d in datagrams:
        with pytest.raises(mavlink.MAVError, match="Invalid signature"):
            bad.parse_buffer(d)
    assert bad.signing.goodsig_count == 0


# ---------------------------------------------------------------- tlog
def test_tlog_parses_into_the_same_messages(fleet, tmp_path: Path):
    path = tmp_path / "session.tlog"
    tlog = TlogWriter(path)
    a = fleet.add(1, tlog=tlog)
    b = fleet.add(2, tlog=tlog, key=KEY, link_id=1)
    c = fleet.add(3)  # no tlog
    sender = SetpointSender([a, b, c])
    rng = np.random.default_rng(2)
    order = []  # every packet in the order it was written to the tlog
    a.heartbeat()
    order.append(drain(fleet.rx[0]))
    for _ in range(3):
        t, pos, vel, yaw = random_batch(rng, 3)
        assert sender.send([2, 1, 0], t, MASK_POSITION_YAW, pos, vel, yaw) == 3
        order += [drain(fleet.rx[1]), drain(fleet.rx[0])]
        assert len(drain(fleet.rx[2])) == 1
    b.heartbeat()
    order.append(drain(fleet.rx[1]))
    packets = [p for ps in order for p in ps]
    assert len(packets) == 8
    assert tlog.count == 8
    tlog.close()
    raw = path.read_bytes()
    # the records: 8-byte big-endian usec with the low 2 bits clear, then exactly the packet sent
    pos_, records = 0, []
    for p in packets:
        usec = struct.unpack(">Q", raw[pos_:pos_ + 8])[0]
        assert usec & 3 == 0 and abs(usec / 1e6 - time.time()) < 60
        assert raw[pos_ + 8:pos_ + 8 + len(p)] == p
        records.append(usec)
        pos_ += 8 + len(p)
    assert pos_ == len(raw)
    log = mavutil.mavlink_connection(str(path))
    parsed = []
    while (m := log.recv_msg()) is not None:
        parsed.append(m)
    log.close()
    assert [bytes(m.get_msgbuf()) for m in parsed] == packets
    assert [m.get_type() for m in parsed].count("SET_POSITION_TARGET_LOCAL_NED") == 6
    live = parse_all(packets)
    key = lambda m: (m.get_type(), m.get_seq(), m.get_srcSystem(), str(m.to_dict()))  # noqa: E731 - str: NaN
    assert [key(m) for m in parsed] == [key(m) for m in live]
    assert [m._timestamp for m in parsed] == pytest.approx([u / 1e6 for u in records], abs=2e-6)


def test_closed_tlog_is_skipped_without_raising(fleet, tmp_path: Path):
    tlog = TlogWriter(tmp_path / "x.tlog")
    link = fleet.add(1, tlog=tlog)
    tlog.close()
    sender = SetpointSender([link])
    assert sender.send([0], [1], MASK_VELOCITY_YAW, np.zeros((1, 3)), np.zeros((1, 3)), [0.0]) == 1
    assert tlog.count == 0 and sender.tlog_errors == 0


# ---------------------------------------------------------------- transports and failures
def test_udpin_sends_to_the_client_only_after_it_spoke():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    link = VehicleLink("u", f"udpin:127.0.0.1:{port}", 3, 1)
    client = receiver()
    try:
        ref, cap = twin(link)
        sender = SetpointSender([link])
        args = ([0], [77], MASK_VELOCITY_YAW, np.zeros((1, 3)), [[1.0, 2.0, 3.0]], [0.25])
        assert sender.send(*args) == 0  # nobody to send to: dropped, like pymavlink
        ref_send(ref, link, 77, MASK_VELOCITY_YAW, (0, 0, 0), (1, 2, 3), 0.25)
        same_state(link, ref)  # pymavlink consumes the seq of a dropped packet too
        assert link.stats["tx"] == 0 and link.stats["tx_drop"] == 1 and link.stats.get("tx_err", 0) == 0
        hello = mavlink.MAVLink(None, srcSystem=3, srcComponent=1).heartbeat_encode(2, 3, 0, 0, 4)
        client.sendto(hello.pack(mavlink.MAVLink(None, srcSystem=3, srcComponent=1)), ("127.0.0.1", port))
        for _ in range(100):
            link.poll()
            if link.conn.clients:
                break
            time.sleep(0.01)
        assert link.conn.clients == {client.getsockname()}
        assert drain(client) == []  # the dropped packet never arrives
        assert sender.send(*args) == 1
        ref_send(ref, link, 77, MASK_VELOCITY_YAW, (0, 0, 0), (1, 2, 3), 0.25)
        assert drain(client) == [cap.packets[-1]] and cap.packets[-1][4] == 1
        same_state(link, ref)
    finally:
        link.close()
        client.close()


def test_closed_socket_counts_tx_err_and_the_others_still_get_theirs(fleet):
    for s in (1, 2, 3):
        fleet.add(s)
    fleet.links[1].close()
    sender = SetpointSender(fleet.links)
    for _ in range(2):
        assert sender.send([0, 1, 2], [1, 2, 3], MASK_VELOCITY_YAW, np.zeros((3, 3)), np.ones((3, 3)),
                           np.zeros(3)) == 2
    assert fleet.links[1].stats["tx_err"] == 2 and fleet.links[1].stats["tx"] == 0
    assert [len(drain(fleet.rx[i])) for i in (0, 2)] == [2, 2]
    assert [fleet.links[i].stats["tx"] for i in (0, 2)] == [2, 2]


def test_unpackable_rows_and_broken_links_are_skipped_like_pymavlink_fails(fleet):
    ok, nokey, overflow, broken = fleet.add(1), fleet.add(2, key=KEY), fleet.add(3), fleet.add(4)
    nokey.conn.mav.signing.secret_key = None  # pymavlink's sign_packet asserts on this
    broken.conn = None
    ref_nokey, _ = twin(nokey)
    ref_over, _ = twin(overflow)
    vel = np.zeros((4, 3))
    vel[2, 2] = 1e39  # finite but no float32 (the overflow link's row): pymavlink's struct.pack raises
    with pytest.raises(AssertionError):
        ref_send(ref_nokey, nokey, 0, MASK_VELOCITY_YAW, (0, 0, 0), (0, 0, 0), 0.0)
    with pytest.raises(OverflowError):
        ref_send(ref_over, overflow, 0, MASK_VELOCITY_YAW, (0, 0, 0), vel[2], 0.0)
    sender = SetpointSender(fleet.links)
    n = sender.send([0, 1, 2, 3], [5] * 4, MASK_VELOCITY_YAW, np.zeros((4, 3)), vel, np.zeros(4))
    assert n == 1 and len(drain(fleet.rx[0])) == 1
    for link, ref in ((nokey, ref_nokey), (overflow, ref_over)):
        assert link.stats["tx_err"] == 1 and drain(fleet.rx[fleet.links.index(link)]) == []
        same_state(link, ref)  # pymavlink raised before advancing anything: so did we
    assert broken.stats["tx_err"] == 1
    with pytest.raises(struct.error):  # a type_mask beyond uint16: pymavlink cannot pack it either
        ref_send(ref_over, overflow, 0, 70000, (0, 0, 0), (0, 0, 0), 0.0)
    assert sender.send([0, 2], [0, 0], [MASK_VELOCITY_YAW, 70000], np.zeros((2, 3)), np.zeros((2, 3)),
                       np.zeros(2)) == 1
    assert overflow.stats["tx_err"] == 2 and ok.stats["tx"] == 2 and overflow.conn.mav.seq == 0
    inf = np.array([[0.0, math.inf, -math.inf]])  # inf itself packs fine in pymavlink
    assert sender.send([2], [0], MASK_VELOCITY_YAW, np.zeros((1, 3)), inf, [0.0]) == 1


def test_mavlink1_link_falls_back_to_pymavlink(fleet):
    from pymavlink.dialects.v10 import ardupilotmega as v10

    link = fleet.add(8)
    link.conn.mav = v10.MAVLink(link.conn, srcSystem=255, srcComponent=190)
    link.conn.mav.set_send_callback(link._sent)
    ref = v10.MAVLink(Capture(), srcSystem=255, srcComponent=190)
    sender = SetpointSender([link])
    assert sender.send([0], [9], MASK_VELOCITY_YAW, np.zeros((1, 3)), [[1.0, 0, 0]], [0.5]) == 1
    ref_send(ref, link, 9, MASK_VELOCITY_YAW, (0, 0, 0), (1, 0, 0), 0.5)
    got = drain(fleet.rx[0])
    assert got == ref.file.packets and got[0][0] == 0xFE
    assert link.stats["tx"] == 1


def test_calling_errors_raise_value_error(fleet):
    fleet.add(1)
    sender = SetpointSender(fleet.links)
    z = np.zeros((1, 3))
    with pytest.raises(ValueError):
        sender.send([1], [0], MASK_VELOCITY_YAW, z, z, [0.0])  # no such link
    with pytest.raises(ValueError):
        sender.send([0], [0], MASK_VELOCITY_YAW, np.zeros((2, 3)), z, [0.0])  # shapes
    with pytest.raises(ValueError):
        sender.send([0], [0], MASK_VELOCITY_YAW, z, z, [0.0], frame=256)
    assert sender.send([], [], MASK_VELOCITY_YAW, np.zeros((0, 3)), np.zeros((0, 3)), []) == 0
    assert fleet.links[0].conn.mav.seq == 0 and drain(fleet.rx[0]) == []


def test_hostname_destination_is_resolved_once_like_mavudp_write():
    rx = receiver()
    port = rx.getsockname()[1]
    ours, theirs = (VehicleLink(n, f"udpout:localhost:{port}", 1, 1) for n in ("ours", "theirs"))
    try:
        SetpointSender([ours]).send([0], [0], MASK_VELOCITY_YAW, np.zeros((1, 3)), np.zeros((1, 3)), [0.0])
        theirs.heartbeat()  # pymavlink's own mavudp.write
        assert len(drain(rx)) == 2
        assert ours.conn.destination_addr == theirs.conn.destination_addr == (socket.gethostbyname("localhost"), port)
        assert ours.conn.resolved_destination_addr == theirs.conn.resolved_destination_addr == "localhost"
    finally:
        ours.close()
        theirs.close()
        rx.close()
