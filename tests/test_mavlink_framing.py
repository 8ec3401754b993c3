"""The per-datagram MAVLink parser and the UDP link's endpoint filter (issue 18): junk interleaved with
valid frames at the byte level never costs a valid frame; a datagram never leaves a half-frame behind;
only the vehicle's endpoint is read."""
from __future__ import annotations

import os
import random
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from swarm.vehicles.mavlink import framing  # noqa: E402
from swarm.vehicles.mavlink import link as link_mod  # noqa: E402
from swarm.vehicles.mavlink.link import VehicleLink  # noqa: E402


def encoder(sysid=1, key: bytes | None = None):
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int(time.time() * 1e5)
    return mav


def decoder(key: bytes | None = None):
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
    return mav


def frames(mav, n: int) -> list[bytes]:
    out = []
    for k in range(n):
        if k % 2:
            msg = mavlink2.MAVLink_heartbeat_message(2, 3, 0, k, 4, 3)
        else:
            msg = mavlink2.MAVLink_attitude_message(k, 0.1, 0.2, 0.3 * k, 0, 0, 0)
        out.append(bytes(msg.pack(mav)))
    return out


def junk(rng: random.Random) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:
        return rng.randbytes(rng.randrange(1, 40))
    if kind == 1:  # a MAVLink 2 start claiming a long frame
        return bytes([0xFD, rng.randrange(100, 256), 0]) + rng.randbytes(rng.randrange(0, 20))
    if kind == 2:  # a MAVLink 1 start
        return bytes([0xFE, rng.randrange(256)]) + rng.randbytes(rng.randrange(0, 10))
    good = frames(encoder(), 1)[0]  # a whole frame with a bad CRC
    return good[:-1] + bytes([good[-1] ^ 0x5A])


def fields(msgs):
    return [(m.get_type(), getattr(m, "time_boot_ms", getattr(m, "custom_mode", None))) for m in msgs]


def test_one_frame_per_datagram_and_an_empty_buffer_after_each():
    mav = decoder()
    for f in frames(encoder(), 6):
        msgs, junk_bytes = framing.parse_datagram(mav, f)
        assert len(msgs) == 1 and junk_bytes == 0
        assert len(mav.buf) - mav.buf_index == 0


def test_a_long_frame_start_does_not_swallow_the_next_datagram():
    """The issue's mechanism: a datagram beginning a 255-byte MAVLink 2 frame, then real datagrams."""
    mav = decoder()
    msgs, junk_bytes = framing.parse_datagram(mav, bytes([0xFD, 255, 0, 0, 0, 1, 1, 0, 0, 0]))
    assert msgs == [] and junk_bytes == 10
    real = frames(encoder(), 4)
    assert [len(framing.parse_datagram(mav, f)[0]) for f in real] == [1, 1, 1, 1]


@pytest.mark.parametrize("seed", range(6))
def test_junk_interleaved_at_the_byte_level_costs_no_valid_frame(seed):
    rng = random.Random(seed)
    good = frames(encoder(), 12)
    data = bytearray()
    for f in good:
        data += junk(rng)
        data += f
    data += junk(rng)
    msgs, junk_bytes = framing.parse_datagram(decoder(), bytes(data))
    assert fields(msgs) == fields(framing.parse_datagram(decoder(), b"".join(good))[0])
    assert len(msgs) == 12 and junk_bytes == len(data) - sum(map(len, good))


@pytest.mark.parametrize("seed", range(4))
def test_a_stream_finds_the_frame_behind_a_corrupt_run_in_any_chunking(seed):
    """Serial: the same bytes fed in random chunks give the same frames; a corrupt run delays the next
    valid frame only until the bytes that disprove the run (its own claimed length) have arrived."""
    rng = random.Random(seed)
    good = frames(encoder(), 10)
    data = bytearray()
    for f in good:
        data += junk(rng) + f
    framer = framing.StreamFramer(decoder())
    got, i = [], 0
    while i < len(data):
        step = rng.randrange(1, 60)
        got += framer.feed(bytes(data[i:i + step]))
        i += step
    got += framer.feed(bytes(framing.MAX_FRAME))  # the line goes on (idle bytes): every claimed span is in
    assert len(got) == 10
    assert len(framer.pending) == 0
    # bounded delay: a frame behind a lying 255-byte header comes out once the claimed span is in
    framer = framing.StreamFramer(decoder())
    f = good[0]
    lie = bytes([0xFD, 255, 0]) + bytes(7)
    assert framer.feed(lie + f) == []  # might still be a 267-byte frame
    assert len(framer.feed(bytes(255 + 12 - len(f) - 7))) == 1


def test_signed_frames_pass_and_bad_signatures_are_junk():
    key = bytes(range(32))
    good = frames(encoder(key=key), 4)
    mav = decoder(key)
    assert sum(len(framing.parse_datagram(mav, f)[0]) for f in good) == 4
    wrong = frames(encoder(key=bytes(32)), 2)
    assert all(framing.parse_datagram(decoder(key), f)[0] == [] for f in wrong)


# ------------------------------------------------------------------ the link's endpoint filter
def _udp():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _source_port(link: VehicleLink, vehicle: socket.socket) -> tuple[str, int]:
    link.heartbeat()
    vehicle.settimeout(2.0)
    _, addr = vehicle.recvfrom(4096)
    return addr


def _settle():
    time.sleep(0.02)


def test_udpout_takes_only_the_vehicles_address_and_no_half_frame_survives():
    vehicle, stranger = _udp(), _udp()
    link = VehicleLink("1", f"udpout:127.0.0.1:{vehicle.getsockname()[1]}", 1)
    try:
        gs = _source_port(link, vehicle)
        enc = encoder(1)
        hb = bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(enc))
        stranger.sendto(hb, gs)  # a valid frame, from the wrong address
        vehicle.sendto(bytes([0xFD, 255, 0, 0]), gs)  # the vehicle's own half-frame
        vehicle.sendto(hb, gs)
        _settle()
        link.poll()
        assert link.state.heartbeat_t is not None and link.stats["rx"] == 1
        assert link.stats["foreign"] == 1 and link.stats["bad"] == 1 and link.stats["junk_bytes"] == 4
        assert link.last_foreign == stranger.getsockname()
    finally:
        link.close()
        vehicle.close()
        stranger.close()


def test_udpin_locks_on_the_first_valid_frame_of_its_sysid_and_relocks_after_silence(monkeypatch):
    monkeypatch.setattr(link_mod, "RELOCK_S", 0.2)
    probe = _udp()
    port = probe.getsockname()[1]
    probe.close()
    link = VehicleLink("1", f"udpin:127.0.0.1:{port}", 1)
    a, b, c = _udp(), _udp(), _udp()
    to = ("127.0.0.1", port)
    try:
        hb1 = bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(encoder(1)))
        hb9 = bytes(mavlink2.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3).pack(encoder(9)))
        c.sendto(b"\xfd\xff junk", to)  # junk first: it cannot claim the link
        c.sendto(hb9, to)  # another sysid cannot either
        a.sendto(hb1, to)
        _settle()
        link.poll()
        assert link.peer == a.getsockname() and link.conn.clients == {a.getsockname()}
        assert link.stats["foreign"] == 2
        b.sendto(hb1, to)  # the vehicle's sysid from another port while a is live: foreign
        _settle()
        link.poll()
        assert link.peer == a.getsockname() and link.stats["foreign"] == 3
        time.sleep(0.25)  # a falls silent (a reboot, a bridge that changed its port)
        b.sendto(hb1, to)
        _settle()
        link.poll()
        assert link.peer == b.getsockname() and link.stats["relocks"] == 1
        assert link.conn.clients == {b.getsockname()}
    finally:
        link.close()
        for s in (a, b, c):
            s.close()
