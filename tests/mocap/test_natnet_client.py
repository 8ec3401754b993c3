"""swarm.mocap.natnet_client: the in-process NatNet client against the SITL's NatNet server
(sitl.natnet, NatNet 4.1 and 3.1, Z-up and Y-up), against the real motioncapture client on the
same stream, on hand-built packets with every frame section filled (the parsers of its wire
format, swarm.mocap.natnet_wire), and under garbage.

Every test takes its own free ports on 127.0.0.1. Truth: the server's get_poses callback records
what it returned for each frame number (the server numbers frames 1, 2, ... in build_frame, right
after calling it), so each decoded frame is checked against the poses of its own frame number.
"""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest

from conftest import free_port, require
from sitl.natnet import (NAT_FRAMEOFDATA, NAT_MODELDEF, NatNetServer, decode_frame, frame_packet,
                         model_def_packet, server_info_packet)
from swarm.errors import ConfigError, UserError
from swarm.mocap import axes
from swarm.mocap import natnet_wire as nw
from swarm.mocap.natnet_client import NatNetSource, open_natnet_source
from swarm.mocap.natnet_wire import NatNetFormatError
from swarm.core.rotations import quat_multiply

HOST = "127.0.0.1"
NAMES = ["cf1", "cf2", "cf3", "cf4"]
IDS = [11, 3, 27, 5]  # streaming ids not in name order: the id -> name map must be used
RATE = 240.0


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


class Truth:
    """A get_poses callback of moving bodies (general rotations, not only yaw) that records the
    world-frame truth of every frame number it is sampled for."""

    def __init__(self, n: int = len(NAMES), seed: int = 0):
        self.rng = np.random.default_rng(seed)
        self.n = n
        self.base = self.rng.uniform(-3, 3, size=(n, 3))
        self.q0 = random_quats(self.rng, n)
        self.frames: dict[int, tuple[float, np.ndarray, np.ndarray, np.ndarray]] = {}
        self.server: NatNetServer | None = None
        self.valid = np.ones(n, dtype=bool)

    def __call__(self):
        k = self.server.frame_number + 1  # the number build_frame gives this sample
        t = k / RATE
        pos = self.base + 0.01 * k * np.array([1.0, -0.5, 0.25])
        spin = np.array([np.cos(0.01 * k), np.sin(0.01 * k) * 0.6, np.sin(0.01 * k) * 0.8, 0.0])
        quat = quat_multiply(spin, self.q0)
        self.frames[k] = (t, pos, quat, self.valid.copy())
        return t, pos, quat, self.valid.copy()


def serve(truth: Truth, names=NAMES, ids=IDS, **kw) -> NatNetServer:
    kw.setdefault("rate_hz", RATE)
    srv = NatNetServer(list(zip(ids, names)), truth, command_port=0, data_port=free_port(),
                       host=HOST, **kw)
    truth.server = srv
    return srv


def client(srv: NatNetServer, names=NAMES, **kw) -> NatNetSource:
    kw.setdefault("connect_timeout", 3.0)
    return NatNetSource({k + 1: n for k, n in enumerate(names)}, hostname=HOST,
                        port_command=srv.command_port, **kw)


def collect(src: NatNetSource, count: int) -> list:
    out = []
    for f in src:
        out.append(f)
        if len(out) >= count:
            return out
    raise AssertionError("stream ended")


def drain(src: NatNetSource, seconds: float) -> list:
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        out += src.poll()
        time.sleep(0.002)
    return out


def same_rotation(q: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """|<q, q_true>| per row: 1 for the same rotation (either sign)."""
    return np.abs(np.einsum("ij,ij->i", q, q_true))


def assert_matches_truth(frames, truth: Truth, names=NAMES, tol_pos=2e-6, tol_q=2e-7):
    """Every body of every frame equals the server's truth of that frame number to float32
    precision; invalid exactly where the truth was untracked."""
    assert frames
    rows = [NAMES.index(n) for n in names]
    for f in frames:
        t, pos, quat, valid = (a[rows] if isinstance(a, np.ndarray) else a
                               for a in truth.frames[f.frame_number])
        p, q, v = f.arrays(tuple(names))
        np.testing.assert_array_equal(v, valid)
        assert np.all(np.isnan(p[~v])) and np.all(np.isnan(q[~v]))
        assert np.abs(p[v] - pos[v]).max(initial=0) < tol_pos, f.frame_number
        assert np.all(q[v, 0] >= 0)
        assert np.all(np.abs(np.linalg.norm(q[v], axis=1) - 1) < 1e-12)
        assert np.all(1 - same_rotation(q[v], quat[v]) < tol_q), f.frame_number


# ---------------------------------------------------------------------------------------------
# Against the SITL server


@pytest.mark.parametrize("version", ["4.1", "3.1"])
@pytest.mark.parametrize("up_axis", ["z", "y"])
def test_every_pose_equals_the_servers_truth(version, up_axis):
    truth = Truth(seed=1)
    with serve(truth, up_axis=up_axis, natnet_version=version) as srv:
        with client(srv, up_axis=up_axis) as src:
            assert src.version == tuple(int(c) for c in version.split("."))
            frames = collect(src, 60)
            # (a poll may have decoded a few frames past the 60th: the iterator holds them)
            assert src.last_frame_number >= frames[-1].frame_number
            # the server's f64 timestamp of the newest frame (its truth time), not the arrival
            assert src.last_timestamp == truth.frames[src.last_frame_number][0]
            assert src.bad == 0 and src.stale == 0
    numbers = [f.frame_number for f in frames]
    assert all(b > a for a, b in zip(numbers, numbers[1:]))
    assert numbers[-1] - numbers[0] + 1 == len(numbers)  # loopback at 240 Hz: none lost
    assert_matches_truth(frames, truth)
    t = np.array([f.t for f in frames])
    assert np.all(np.diff(t) >= 0) and abs(t[-1] - time.monotonic()) < 5  # arrival, monotonic clock
    assert all(f.received is not None for f in frames)


def test_y_up_stream_read_as_z_up_is_caught():
    """The conversion is not a no-op: a Y-up stream read as Z-up is far from the truth."""
    truth = Truth(seed=2)
    with serve(truth, up_axis="y") as srv, client(srv, up_axis="z") as src:
        frames = collect(src, 5)
    with pytest.raises(AssertionError):
        assert_matches_truth(frames, truth)


@pytest.mark.parametrize("mode", ["flag", "omit"])
@pytest.mark.parametrize("version", ["4.1", "3.1"])
def test_occluded_bodies_come_back_invalid(mode, version):
    """Occlusion windows (frame time) of the server: flagged bodies (tracking-valid bit cleared,
    zero pose) and omitted bodies are invalid and NaN; the others stay exact."""
    truth = Truth(seed=3)
    occl = [("cf2", 40 / RATE, 70 / RATE), ("cf4", 60 / RATE, 1e9)]
    with serve(truth, occlusions=occl, occlusion_mode=mode, natnet_version=version) as srv:
        with client(srv, up_axis="z") as src:
            frames = [f for f in collect(src, 100) if f.frame_number <= 100]
    for k, (t, *_rest) in truth.frames.items():
        for name, t0, t1 in occl:
            if t0 <= t < t1:
                truth.frames[k][3][NAMES.index(name)] = False
    seen = {name: [] for name in NAMES}
    for f in frames:
        for name in NAMES:
            seen[name].append(f.bodies[name].valid)
    assert not all(seen["cf2"]) and any(seen["cf2"]) and not all(seen["cf4"])
    assert all(seen["cf1"]) and all(seen["cf3"])
    assert_matches_truth(frames, truth)


def test_frames_carry_only_configured_bodies_in_configured_order():
    """Bodies streamed but not configured are ignored; configured ones the server does not
    describe are invalid in every frame and listed in `missing`."""
    truth = Truth(seed=4)
    wanted = ["cf3", "ghost", "cf1"]
    with serve(truth) as srv, client(srv, names=wanted, up_axis="z") as src:
        frames = collect(src, 10)
        assert src.missing == ("ghost",)
    for f in frames:
        assert f.stacked and list(f.bodies) == wanted
        _t, pos, _q, _v = truth.frames[f.frame_number]
        p, _q2, v = f.arrays(("cf3", "ghost", "cf1"))
        assert v.tolist() == [True, False, True]
        assert np.abs(p[[0, 2]] - pos[[2, 0]]).max() < 2e-6


def test_server_latency_stamps_and_clock():
    """The suffix's high-resolution stamps: transmit - mid-exposure = the server's latency."""
    truth = Truth(seed=5)
    with serve(truth, latency=0.004) as srv, client(srv, up_axis="z") as src:
        collect(src, 5)
        assert src.clock_frequency == 10_000_000
        mid, received, transmit = src.last_stamps
        assert (transmit - mid) / src.clock_frequency == pytest.approx(0.004, abs=1e-7)
        assert mid / src.clock_frequency == pytest.approx(src.last_timestamp, abs=1e-7)


@pytest.mark.parametrize("unicast_to", ["data_port", "source", "both"])
@pytest.mark.parametrize("own_port", [False, True])
def test_unicast_either_way_the_server_sends(unicast_to, own_port):
    """Frames reach the one socket whether the server streams to the advertised data port or to
    the NAT_CONNECT source; with data_port set to another port, only 'source' servers reach it."""
    truth = Truth(seed=6)
    with serve(truth, unicast_to=unicast_to) as srv:
        kw = {"data_port": free_port()} if own_port else {}
        if own_port and unicast_to == "data_port":
            with client(srv, up_axis="z", frame_timeout=0.3, **kw) as src:
                with pytest.raises(UserError, match="stopped: no frame for 0.3 s"):
                    collect(src, 3)
            return
        with client(srv, up_axis="z", **kw) as src:
            assert src.receive_port == (kw["data_port"] if own_port else srv.data_port)
            # the throw-away handshake socket was disconnected: one registration (two with our own
            # port and a server registering both the data port and the source)
            assert len(srv.clients) == (2 if own_port and unicast_to == "both" else 1)
            frames = collect(src, 20)
        time.sleep(0.1)
        assert srv.clients == []  # close() said NAT_DISCONNECT
    assert_matches_truth(frames, truth)


def test_keepalive_keeps_a_unicast_client_that_would_be_dropped():
    """A server dropping clients silent for 2.5 s (as Motive does) keeps streaming to us."""
    truth = Truth(seed=7)
    with serve(truth, client_timeout=2.5, rate_hz=60) as srv, client(srv, up_axis="z") as src:
        frames = collect(src, int(60 * 4.0))
    assert frames[-1].frame_number - frames[0].frame_number + 1 == len(frames)


def test_multicast_on_loopback():
    """A multicast server: the client follows NAT_SERVERINFO's group (or the configured one) and
    joins it on interface_ip."""
    group = f"239.255.{np.random.default_rng().integers(1, 250)}.{np.random.default_rng().integers(1, 250)}"
    truth = Truth(seed=8)
    with serve(truth, multicast=True, multicast_group=group) as srv:
        for configured in (None, group):
            try:
                src = client(srv, up_axis="z", interface_ip=HOST, multicast=configured)
            except UserError as e:
                pytest.skip(f"no multicast on loopback here: {e}")
            with src:
                assert src.group == group and src.receive_port == srv.data_port
                frames = collect(src, 20)
            assert_matches_truth(frames, truth)


# ---------------------------------------------------------------------------------------------
# The real libmotioncapture client on the same stream


def test_agrees_with_libmotioncapture_on_the_same_stream():
    """The SITL server streams to both clients at once (unicast_to='both': libmotioncapture gets
    the advertised data port, this client its own port through the NAT_CONNECT source). Bodies
    move by a distinct step per frame, so each libmotioncapture frame (which has no frame number)
    is matched to this client's frame of the same number; both decode the same float32 numbers.

    The stream starts only once both clients are connected: libmotioncapture reads its model
    definitions on the socket its NAT_CONNECT came from, which a 'source' server also streams
    frames to, and takes a frame that arrives first for them (then every body is nameless; seen on
    a loaded host; Motive 3.x unicast would do the same, see docs/natnet.md)."""
    require("motioncapture")
    from swarm.mocap.live import LiveSource

    truth = Truth(seed=9)
    srv = serve(truth, unicast_to="both", rate_hz=120, up_axis="y").start(stream=False)
    stop = threading.Event()

    def stream():
        while not stop.wait(1 / 120):
            srv.send(srv.build_frame()[0])

    streamer = threading.Thread(target=stream, daemon=True)
    try:
        bodies = {k + 1: n for k, n in enumerate(NAMES)}
        with LiveSource("optitrack", bodies, {"hostname": HOST, "port_command": srv.command_port},
                        up_axis="y", connect_timeout=5) as ref:
            with client(srv, up_axis="y", data_port=free_port()) as src:
                streamer.start()
                ours, theirs = {}, []
                it = iter(ref)
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    theirs.append(next(it))
                    ours.update((f.frame_number, f) for f in src.poll())
                ours.update((f.frame_number, f) for f in drain(src, 0.1))
    finally:
        stop.set()
        if streamer.is_alive():
            streamer.join()
        srv.stop()
    assert len(theirs) > 30 and len(ours) >= 0.95 * srv.stats["frames"] > 50
    names = tuple(NAMES)
    matched = both = empty = 0
    for f in theirs:
        p_ref, q_ref, v_ref = f.arrays(names)
        if not v_ref.all():
            empty += 1
            continue
        # frame number from the position: truth moves by 0.01 m per frame along x
        k = int(round((p_ref[0, 0] - truth.base[0, 0]) / 0.01))
        if not min(ours) <= k <= max(ours):
            continue  # sent before this client connected (libmotioncapture connected first)
        both += 1
        if k not in ours:
            continue
        p, q, v = ours[k].arrays(names)
        assert v.all() and v_ref.all()
        assert np.abs(p - p_ref).max() < 1e-6  # libmotioncapture hands out float32
        assert np.all(1 - same_rotation(q, q_ref) < 1e-6)
        matched += 1
    assert empty == 0 and both > 0.9 * len(theirs) and matched == both  # we missed none
    assert_matches_truth(list(ours.values()), truth)


# ---------------------------------------------------------------------------------------------
# Parsers on hand-built packets


def _sec(count: int, items: bytes, sized: bool) -> bytes:
    return struct.pack("<i", count) + (struct.pack("<i", len(items)) if sized else b"") + items


def _rb_records(ids, pos, q_xyzw, tracked) -> bytes:
    return b"".join(struct.pack("<i3f4ffh", i, *p, *q, 0.001, 1 if tr else 0)
                    for i, p, q, tr in zip(ids, pos, q_xyzw, tracked))


def full_frame(version, frame_number, ids, pos, q_xyzw, tracked, timestamp) -> bytes:
    """A NAT_FRAMEOFDATA with every section filled (marker sets, legacy markers, skeletons with
    bones, assets, labeled markers, force plates and devices with channels), per the SDK layout,
    written independently of the parser under test."""
    sized = version >= (4, 1)
    rng = np.random.default_rng(frame_number)
    f3 = lambda k: rng.normal(size=3 * k).astype("<f4").tobytes()  # noqa: E731
    markersets = b"".join(name + b"\0" + struct.pack("<i", k) + f3(k)
                          for name, k in ((b"cf1", 4), (b"all", 9), (b"", 0)))
    skel_bones = _rb_records([0x10001, 0x10002], rng.normal(size=(2, 3)), random_quats(rng, 2), [1, 0])
    skeletons = struct.pack("<ii", 1, 2) + skel_bones + struct.pack("<ii", 2, 0)
    labeled = b"".join(struct.pack("<i3ffhf", 100 + j, *rng.normal(size=3), 0.014, 0x08, 1e-4)
                       for j in range(7))

    def channels(ident, nch, nframes):
        return struct.pack("<ii", ident, nch) + b"".join(
            struct.pack("<i", nframes) + rng.normal(size=nframes).astype("<f4").tobytes()
            for _ in range(nch))

    plates = channels(1, 3, 2) + channels(2, 1, 0)
    devices = channels(9, 2, 5)
    out = [struct.pack("<i", frame_number), _sec(3, markersets, sized), _sec(5, f3(5), sized),
           _sec(len(ids), _rb_records(ids, pos, q_xyzw, tracked), sized), _sec(2, skeletons, sized)]
    if sized:
        asset = struct.pack("<ii", 77, 1) + _rb_records([5], [[1, 2, 3]], [[0, 0, 0, 1]], [1])
        asset += struct.pack("<i", 2) + b"".join(struct.pack("<i3ffhf", j, 0, 0, 0, 0.01, 0, 0)
                                                 for j in range(2))
        out.append(_sec(1, asset, sized))
    out += [_sec(7, labeled, sized), _sec(2, plates, sized), _sec(1, devices, sized)]
    ticks = int(timestamp * 1e7)
    out.append(struct.pack("<IIdQQQ", 0x01020304, 2, timestamp, ticks, ticks + 10, ticks + 20))
    if sized:
        out.append(struct.pack("<II", int(timestamp), 0))
    out.append(struct.pack("<hi", 0x02, 0))
    payload = b"".join(out)
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload


@pytest.mark.parametrize("version", [(4, 1), (3, 1), (3, 0), (4, 0)])
def test_parser_skips_every_other_section(version):
    rng = np.random.default_rng(10)
    ids = [4, 9, -2]
    pos = rng.normal(size=(3, 3))
    q = random_quats(rng, 3)
    pkt = full_frame(version, 1234, ids, pos, q, [True, False, True], 12.5)
    fr = nw.parse_frame(pkt, version)
    assert fr.frame_number == 1234 and fr.timestamp == 12.5 and fr.params == 0x02
    assert fr.stamps == (125000000, 125000010, 125000020)
    assert fr.bodies["id"].tolist() == ids
    np.testing.assert_array_equal(fr.bodies["pos"], pos.astype(np.float32))
    np.testing.assert_array_equal(fr.bodies["quat"], q.astype(np.float32))
    assert (fr.bodies["params"] & 1).tolist() == [1, 0, 1]
    # one byte short anywhere in the walk is caught, never read past the datagram
    for cut in range(4, len(pkt), 7):
        with pytest.raises(NatNetFormatError):
            nw.parse_frame(pkt[:cut], version)


@pytest.mark.parametrize("version", [(4, 1), (3, 1)])
def test_parser_agrees_with_the_servers_builder_and_decoder(version):
    rng = np.random.default_rng(11)
    for n in (0, 1, 7, 100):
        ids = rng.permutation(1000)[:n]
        pos = rng.normal(size=(n, 3)) * 5
        q = random_quats(rng, n)
        tracked = rng.random(n) < 0.7
        pkt = frame_packet(42 + n, ids, pos, q, tracked, 3.25 + n, version,
                           mean_errors=rng.random(n), stamps=(1, 2, 3))
        ref = decode_frame(pkt, version)
        fr = nw.parse_frame(bytearray(pkt) + bytearray(100), version, len(pkt))  # a larger buffer
        assert fr.frame_number == ref["frame_number"] and fr.timestamp == ref["timestamp"]
        assert fr.stamps == ref["stamps"] == (1, 2, 3)
        assert fr.bodies["id"].tolist() == [b["id"] for b in ref["bodies"]]
        for rec, b in zip(fr.bodies, ref["bodies"]):
            assert tuple(rec["pos"]) == b["pos"] and tuple(rec["quat"]) == b["quat_xyzw"]
            assert bool(rec["params"] & 1) == b["tracked"]
            assert rec["error"] == np.float32(b["error"])


def test_parser_rejects_wrong_kind_size_and_version():
    pkt = frame_packet(1, [1], np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]), [True], 0.0)
    with pytest.raises(NatNetFormatError, match="message id"):
        nw.parse_frame(b"\x05\x00" + pkt[2:], (4, 1))
    with pytest.raises(NatNetFormatError, match="payload bytes"):
        nw.parse_frame(pkt + b"\0", (4, 1))
    with pytest.raises(NatNetFormatError, match="2.9"):
        nw.parse_frame(pkt, (2, 9))
    # a rigid-body byte count that is no whole number of records
    bad = bytearray(pkt)
    off = 4 + 4 + 8 + 8 + 4
    struct.pack_into("<i", bad, off, 37)
    with pytest.raises(NatNetFormatError):
        nw.parse_frame(bytes(bad), (4, 1))


def test_wider_rigid_body_records_of_a_later_version_are_read_by_their_stride():
    """NatNet >= 4.1 gives the section's byte size: 42-byte records (a future trailing field)
    are read with that stride, not misaligned."""
    ids, pos = [1, 2], np.array([[1.0, 2, 3], [4, 5, 6]])
    recs = b"".join(struct.pack("<i3f4ffhi", i, *p, 0, 0, 0, 1, 0, 1, 99) for i, p in zip(ids, pos))
    e = struct.pack("<ii", 0, 0)
    payload = (struct.pack("<i", 7) + e + e + struct.pack("<ii", 2, len(recs)) + recs + e * 5
               + struct.pack("<IIdQQQII", 0, 0, 1.0, 0, 0, 0, 0, 0) + struct.pack("<hi", 0, 0))
    fr = nw.parse_frame(struct.pack("<HH", 7, len(payload)) + payload, (4, 2))
    np.testing.assert_array_equal(fr.bodies["pos"], pos)


@pytest.mark.parametrize("version", [(4, 1), (3, 1)])
def test_model_def_from_the_server_builder(version):
    bodies = [(11, "cf1"), (3, "drone two"), (27, "ünï")]
    descs = nw.parse_model_def(model_def_packet(bodies, version), version)
    assert [(d.id, d.name) for d in descs] == bodies
    assert all(d.parent_id == -1 and d.offset == (0, 0, 0) for d in descs)


def _model_def(datasets: list[tuple[int, bytes]], sized: bool) -> bytes:
    out = [struct.pack("<i", len(datasets))]
    for kind, body in datasets:
        out.append(struct.pack("<i", kind) + (struct.pack("<i", len(body)) if sized else b"") + body)
    payload = b"".join(out)
    return struct.pack("<HH", NAT_MODELDEF, len(payload)) + payload


def _rb_desc(name: bytes, rb_id: int, markers: int, major: int, rot: bool = False) -> bytes:
    d = name + b"\0" + struct.pack("<ii3f", rb_id, -1, 0.1, 0.2, 0.3)
    if rot:
        d += struct.pack("<4f", 0, 0, 0, 1)
    d += struct.pack("<i", markers) + struct.pack(f"<{3 * markers}f", *range(3 * markers))
    d += struct.pack(f"<{markers}i", *range(markers))
    if major >= 4:
        d += b"".join(b"m%d\0" % j for j in range(markers))
    return d


@pytest.mark.parametrize("version", [(3, 1), (4, 0)])
def test_model_def_walks_every_dataset_type_of_unsized_versions(version):
    major = version[0]
    markerset = b"cf1\0" + struct.pack("<i", 3) + b"a\0bb\0\0"
    skeleton = b"sk\0" + struct.pack("<ii", 5, 2) + _rb_desc(b"hip", 1, 2, major) + _rb_desc(b"leg", 2, 0, major)
    plate = (struct.pack("<i", 1) + b"SN-1\0" + struct.pack("<2f3f144f12fii", *([0.0] * 161), 0, 0)
             + struct.pack("<i", 2) + b"Fx\0Fy\0")
    device = struct.pack("<i", 4) + b"daq\0" + b"SN-2\0" + struct.pack("<iii", 0, 0, 1) + b"ch\0"
    camera = b"cam\0" + struct.pack("<7f", *range(7))
    pkt = _model_def([(0, markerset), (1, _rb_desc(b"cf1", 11, 4, major)), (2, skeleton), (3, plate),
                      (4, device), (5, camera), (1, _rb_desc(b"cf2", 12, 0, major))], sized=False)
    descs = nw.parse_model_def(pkt, version)
    assert [(d.id, d.name) for d in descs] == [(11, "cf1"), (12, "cf2")]
    assert descs[0].offset == pytest.approx((0.1, 0.2, 0.3))
    # an unknown dataset type cannot be skipped without a size: the bodies before it are kept
    pkt = _model_def([(1, _rb_desc(b"cf1", 11, 1, major)), (42, b"??"), (1, _rb_desc(b"cf2", 12, 0, major))],
                     sized=False)
    assert [d.name for d in nw.parse_model_def(pkt, version)] == ["cf1"]


def test_model_def_of_sized_versions_skips_unknown_datasets():
    pkt = _model_def([(6, b"\x01" * 33), (1, _rb_desc(b"cf1", 11, 2, 4, rot=True)), (99, b""),
                      (1, _rb_desc(b"cf2", 12, 0, 4, rot=True))], sized=True)
    assert [(d.id, d.name) for d in nw.parse_model_def(pkt, (4, 2))] == [(11, "cf1"), (12, "cf2")]
    for cut in range(4, len(pkt) - 1, 5):
        with pytest.raises(NatNetFormatError):
            nw.parse_model_def(pkt[:cut], (4, 2))


def test_server_info_fields_present_or_absent():
    info = nw.parse_server_info(server_info_packet((4, 1), 4321, True, "239.1.2.3"))
    assert (info.name, info.version, info.data_port, info.multicast, info.multicast_group,
            info.clock_frequency) == ("Motive", (4, 1), 4321, True, "239.1.2.3", 10_000_000)
    short = server_info_packet((3, 0))[:4 + 264]
    short = struct.pack("<HH", 1, 264) + short[4:]
    info = nw.parse_server_info(short)
    assert info.version == (3, 0) and info.data_port is None and info.multicast is None
    with pytest.raises(NatNetFormatError):
        nw.parse_server_info(struct.pack("<HH", 1, 100) + bytes(100))


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_record_maps_are_the_axes_module_conversion(up_axis):
    """[x y z qx qy qz qw] @ M = position and [w x y z] quaternion through swarm.mocap.axes."""
    rng = np.random.default_rng(17)
    p = rng.normal(size=(50, 3))
    q = random_quats(rng, 50)
    out = np.hstack([p, q[:, [1, 2, 3, 0]]]) @ nw.record_maps(up_axis)
    np.testing.assert_allclose(out[:, :3], axes.position_to_world(p, up_axis, "m"), atol=1e-15)
    np.testing.assert_allclose(out[:, 3:], axes.quat_to_world(q, up_axis), atol=1e-15)


def test_decoder_follows_the_id_order_of_every_frame():
    """Record order changing frame to frame, bodies left out, unknown and unconfigured ids,
    NaN, zero and non-unit quaternions: each frame decoded on its own terms (the cached id ->
    row plans are keyed by the id sequence)."""
    rng = np.random.default_rng(18)
    names = ("a", "b", "c")
    dec = nw.BodyDecoder(names, "z")
    dec.describe({7: nw.RigidBodyDescription(7, "a", -1, (0, 0, 0)),
                  2: nw.RigidBodyDescription(2, "b", -1, (0, 0, 0)),
                  9: nw.RigidBodyDescription(9, "c", -1, (0, 0, 0)),
                  4: nw.RigidBodyDescription(4, "other", -1, (0, 0, 0))})
    id_of = {"a": 7, "b": 2, "c": 9}
    for j in range(60):
        streamed = [nm for nm in names if rng.random() < 0.8]
        extra = [4] if rng.random() < 0.5 else []
        unknown = [55] if rng.random() < 0.3 else []
        ids = [id_of[nm] for nm in streamed] + extra + unknown
        order = rng.permutation(len(ids))
        ids = [ids[o] for o in order]
        pos = rng.normal(size=(len(ids), 3))
        q = random_quats(rng, len(ids))
        if len(ids) and rng.random() < 0.3:
            q[0] = [np.nan, 0, 0, 1] if rng.random() < 0.5 else [0, 0, 0, 0]
        if len(ids) > 1 and rng.random() < 0.3:
            q[1] *= 1.5
        fr = nw.parse_frame(frame_packet(j + 1, ids, pos, q, [True] * len(ids), 0.0), (4, 1))
        frame, unk = dec.pose_frame(fr, 0.0, None)
        assert (unk is None and not unknown) or unk.tolist() == unknown
        p_out, q_out, v_out = frame.arrays(names)
        for r, nm in enumerate(names):
            if nm not in streamed:
                assert not v_out[r]
                continue
            rec = ids.index(id_of[nm])
            good = np.isfinite(q[rec]).all() and abs(np.linalg.norm(q[rec]) - 1) < 1e-2
            assert v_out[r] == good
            if good:
                np.testing.assert_allclose(p_out[r], pos[rec], atol=1e-6)
                assert 1 - same_rotation(q_out[r:r + 1], q[rec:rec + 1, [3, 0, 1, 2]])[0] < 1e-7
    assert 1 < len(dec._plans) <= dec._PLANS_MAX


def test_axis_maps_are_the_axes_module_conversion():
    rng = np.random.default_rng(12)
    p = rng.normal(size=(50, 3))
    q = random_quats(rng, 50)
    pm, qm = nw.axis_maps("y")
    np.testing.assert_allclose(p @ pm, axes.position_to_world(p, "y", "m"), atol=1e-15)
    np.testing.assert_allclose(q @ qm, axes.quat_to_world(q, "y"), atol=1e-15)
    assert nw.axis_maps("z") is None


# ---------------------------------------------------------------------------------------------
# Robustness: garbage on the data socket, stale frames, no server


def _flip(pkt: bytes, rng: np.random.Generator, k: int) -> bytes:
    b = bytearray(pkt)
    for _ in range(k):
        i = int(rng.integers(len(b)))
        b[i] ^= 1 << int(rng.integers(8))
    return bytes(b)


@pytest.mark.parametrize("version", ["4.1", "3.1"])
def test_fuzz_never_raises_counts_garbage_and_keeps_the_stream(version):
    """4000 datagrams to the data socket while the server streams (from another port of the server's
    address: once the stream is locked they are dropped as foreign; decoding junk from the stream's own
    endpoint: test_junk_interleaved_with_frames_from_the_stream_endpoint_costs_no_frame): random bytes, random payloads
    behind a NAT_FRAMEOFDATA header, truncated frames and bit-flipped frames. Injected frames use
    frame numbers >= 2^21 so that even with one bit flipped they never pass for a server frame.
    poll() never raises, the counters add up, every truncated or random datagram is counted bad,
    and every server frame in the window is decoded exactly."""
    ver = tuple(int(c) for c in version.split("."))
    rng = np.random.default_rng(13)
    truth = Truth(seed=13)
    injected_base = 3 << 20
    with serve(truth, natnet_version=version, rate_hz=120) as srv, client(srv, up_axis="z") as src:
        collect(src, 3)
        target = (HOST, src.receive_port)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        frames, sure_bad, first_server = [], 0, srv.frame_number + 1
        for j in range(4000):
            kind = j % 4
            fake = frame_packet(injected_base + j, IDS, rng.normal(size=(4, 3)), random_quats(rng, 4),
                                [True] * 4, 1.0, ver)
            if kind == 0:
                pkt = rng.bytes(int(rng.integers(0, 300)))
                sure_bad += len(pkt) < 4 or (pkt[0] | pkt[1] << 8) not in nw.SERVER_MESSAGES
            elif kind == 1:
                body = rng.bytes(int(rng.integers(0, 400)))
                pkt = struct.pack("<HH", NAT_FRAMEOFDATA, len(body)) + body
            elif kind == 2:
                pkt = fake[: int(rng.integers(0, len(fake)))]
                sure_bad += 1
            else:
                pkt = _flip(fake, rng, int(rng.integers(1, 4)))
            tx.sendto(pkt, target)
            if j % 20 == 19:
                frames += src.poll()  # must not raise
                time.sleep(0.001)
        frames += drain(src, 0.2)
        last_server = srv.frame_number
        tx.close()
    assert src.datagrams == src.frames + src.bad + src.stale + src.ignored
    assert src.bad >= sure_bad > 1500
    genuine = [f for f in frames if 0 < f.frame_number < 1 << 20]
    assert_matches_truth(genuine, truth)
    got = {f.frame_number for f in genuine}
    expected = set(range(first_server, last_server + 1))
    assert len(got & expected) >= 0.95 * len(expected), (len(got & expected), len(expected))


def _bare_server(version="4.1") -> NatNetServer:
    """Answers the handshake, streams nothing (the test sends the frames)."""
    truth = Truth()
    srv = NatNetServer(list(zip(IDS, NAMES)), truth, command_port=0, data_port=free_port(), host=HOST,
                       natnet_version=version)
    truth.server = srv
    return srv.start(stream=False)


def _frame(fn: int, ids=IDS) -> bytes:
    n = len(ids)
    return frame_packet(fn, ids, np.arange(3 * n, dtype=float).reshape(n, 3),
                        np.tile([0, 0, 0, 1.0], (n, 1)), [True] * n, fn / 100)


def test_stale_duplicate_reset_and_resync():
    srv = _bare_server()
    try:
        with client(srv, up_axis="z") as src:
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

            def feed(*numbers):
                for k in numbers:
                    tx.sendto(_frame(k), (HOST, src.receive_port))
                time.sleep(0.05)
                return [f.frame_number for f in src.poll()]

            assert feed(10, 11, 9, 12, 12) == [10, 11, 12]  # late and duplicate frames skipped
            assert src.stale == 2
            assert feed(100_000, 3) == [100_000, 3]  # far back: a server restart, taken at once
            # a bogus jump ahead (e.g. a corrupted number) blocks the stream for 2 frames only
            assert feed(500, 4, 5, 6, 7) == [500, 6, 7]
            assert src.stale == 4 and src.resyncs == 1
            assert src.last_timestamp == pytest.approx(0.07)
            tx.close()
    finally:
        srv.stop()


def _junk(rng: np.random.Generator, j: int) -> bytes:
    """Junk of issue 18: random bytes, a NAT_FRAMEOFDATA header with a lying length, a cut frame."""
    kind = j % 3
    if kind == 0:
        return rng.bytes(int(rng.integers(0, 300)))
    if kind == 1:
        return struct.pack("<HH", NAT_FRAMEOFDATA, int(rng.integers(1000, 65536))) + rng.bytes(int(rng.integers(0, 60)))
    full = _frame(1 << 22)
    return full[: int(rng.integers(4, len(full) - 1))]


def test_junk_interleaved_with_frames_from_the_stream_endpoint_costs_no_frame():
    """Junk from the stream's own endpoint between every two frames: each datagram is decoded on its own,
    so every junk datagram is counted bad and every frame behind it is decoded."""
    srv = _bare_server()
    rng = np.random.default_rng(18)
    try:
        with client(srv, up_axis="z") as src:
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            got = []
            for k in range(1, 301):
                tx.sendto(_frame(k), (HOST, src.receive_port))
                tx.sendto(_junk(rng, k), (HOST, src.receive_port))
                if k % 25 == 0:
                    time.sleep(0.01)
                    got += [f.frame_number for f in src.poll()]
            got += [f.frame_number for f in drain(src, 0.1)]
            tx.close()
        assert got == list(range(1, 301))
        assert src.bad == 300 and src.foreign == 0
    finally:
        srv.stop()


def test_frames_from_another_sender_are_foreign_until_the_stream_falls_silent():
    """The stream is locked to the endpoint of its first valid frame: valid-looking frames from another
    port (or host) are dropped unread while it streams; after RELOCK_S of silence a new endpoint
    (a restarted server's socket) takes over."""
    from swarm.mocap.natnet_client import RELOCK_S

    srv = _bare_server()
    try:
        with client(srv, up_axis="z") as src:
            real = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            to = (HOST, src.receive_port)
            got = []
            for k in range(1, 21):
                real.sendto(_frame(k), to)
                other.sendto(_frame(1000 + k), to)
                time.sleep(0.005)
                got += [f.frame_number for f in src.poll()]
            assert got == list(range(1, 21)) and src.foreign == 20
            time.sleep(RELOCK_S + 0.1)
            other.sendto(_frame(2000), to)
            real.sendto(_frame(21), to)
            time.sleep(0.02)
            assert [f.frame_number for f in src.poll()] == [2000]
            assert src.foreign == 21
            real.close()
            other.close()
    finally:
        srv.stop()


def test_unknown_ids_refresh_the_model_def_at_most_once_a_second():
    srv = _bare_server()
    try:
        with client(srv, up_axis="z") as src:
            tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            time.sleep(1.05)  # the handshake's request counts for the once-a-second limit
            before = src.modeldef_requests
            src.poll()  # the handshake's second NAT_MODELDEF answer
            ignored = src.ignored

            def feed(first):
                for k in range(first, first + 5):
                    tx.sendto(_frame(k, ids=[*IDS, 99]), (HOST, src.receive_port))
                time.sleep(0.05)
                return src.poll() + drain(src, 0.05)

            frames = feed(1)
            assert len(frames) == 5 and all(f.bodies["cf1"].valid for f in frames)
            assert src.modeldef_requests == before + 1  # five unknown frames, one request
            # both request forms were answered on the data socket: the first is taken (refreshed:
            # 99 now known to be undescribed, not unknown), the second ignored
            assert src.ignored == ignored + 2 and src.unknown_ids == set()
            assert feed(6) and src.unknown_ids == {99}  # still undescribed by the server...
            assert src.modeldef_requests == before + 1  # ...but not asked again within 1 s
            tx.close()
    finally:
        srv.stop()


def test_no_server_is_one_clear_error_within_the_timeout():
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # holds the port, never answers
    silent.bind((HOST, 0))
    port = silent.getsockname()[1]
    try:
        t0 = time.monotonic()
        with pytest.raises(UserError) as e:
            NatNetSource({1: "cf1"}, hostname=HOST, port_command=port, connect_timeout=0.5)
        took = time.monotonic() - t0
    finally:
        silent.close()
    assert 0.5 <= took < 0.8
    assert str(e.value) == f"no OptiTrack server answered at {HOST}:{port} within 0.5 s"
    assert "\n" not in str(e.value)


def test_server_without_model_definitions_is_a_clear_error():
    """A server that answers NAT_CONNECT but never NAT_REQUEST_MODELDEF."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((HOST, 0))
    stop = threading.Event()

    def answer():
        sock.settimeout(0.05)
        while not stop.is_set():
            try:
                data, addr = sock.recvfrom(1000)
            except OSError:
                continue
            if data[:2] == b"\0\0":
                sock.sendto(server_info_packet((4, 1), free_port()), addr)

    th = threading.Thread(target=answer, daemon=True)
    th.start()
    try:
        with pytest.raises(UserError, match="answered but sent no model definitions within 0.4 s"):
            NatNetSource({1: "cf1"}, hostname=HOST, port_command=sock.getsockname()[1],
                         connect_timeout=0.4)
    finally:
        stop.set()
        th.join()
        sock.close()


def test_data_port_held_by_another_socket_is_a_clear_error():
    srv = _bare_server()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("0.0.0.0", srv.data_port))
    try:
        with pytest.raises(UserError, match=f"cannot bind the NatNet data port {srv.data_port}"):
            client(srv)
    finally:
        holder.close()
        srv.stop()


def test_stream_stop_raises_or_reconnects():
    truth = Truth(seed=14)
    srv = serve(truth).start()
    cmd, data = srv.command_port, srv.data_port
    src = client(srv, up_axis="z", frame_timeout=0.3)
    collect(src, 5)
    srv.stop()
    with pytest.raises(UserError, match=f"OptiTrack stream from {HOST}:{cmd} stopped: no frame for 0.3 s"):
        collect(src, 100)
    src.close()
    # with reconnect: iteration reconnects to a restarted server (a new one, same ports)
    srv = NatNetServer(list(zip(IDS, NAMES)), truth, command_port=cmd, data_port=data, host=HOST,
                       rate_hz=RATE)
    truth.server = srv
    srv.start()
    src = client(srv, up_axis="z", frame_timeout=0.3, reconnect=True)
    try:
        collect(src, 5)
        srv.stop()
        srv = NatNetServer(list(zip(IDS, NAMES)), truth, command_port=cmd, data_port=data, host=HOST,
                           rate_hz=RATE)
        truth.server = srv
        srv.start()
        frames = collect(src, 10)
        assert src.restarts >= 1
        assert src.stale == 0  # a new connection forgets the old numbering
        assert_matches_truth(frames, truth)
    finally:
        src.close()
        srv.stop()


def test_poll_mode_re_registers_with_a_restarted_server():
    """With reconnect, poll()/maintain() re-send NAT_CONNECT while the stream is silent, so an
    event loop that never iterates gets the frames of a restarted unicast server."""
    truth = Truth(seed=15)
    srv = serve(truth).start()
    cmd, data = srv.command_port, srv.data_port
    src = client(srv, up_axis="z", frame_timeout=0.2, reconnect=True)
    try:
        assert drain(src, 0.2)
        srv.stop()
        srv = NatNetServer(list(zip(IDS, NAMES)), truth, command_port=cmd, data_port=data, host=HOST,
                           rate_hz=RATE)
        truth.server = srv
        srv.start()
        frames = drain(src, 0.8)
        assert frames and src.restarts == 0 and src.stale == 0  # the new numbering: no stale
        assert_matches_truth(frames, truth)
    finally:
        src.close()
        srv.stop()


# ---------------------------------------------------------------------------------------------
# Config


def test_open_natnet_source_from_a_mapping():
    truth = Truth(seed=16)
    with serve(truth, up_axis="y") as srv:
        cfg = {"type": "natnet", "hostname": HOST, "port_command": srv.command_port, "up_axis": "Y",
               "connect_timeout": 2, "frame_timeout": 1, "reconnect": False, "multicast": None,
               "data_port": None, "interface_ip": "0.0.0.0", "bodies": {1: "cf1", 2: "cf2"}}
        with open_natnet_source(cfg) as src:
            assert src.names == ("cf1", "cf2") and src.agent_of == {"cf1": 1, "cf2": 2}
            assert_matches_truth(collect(src, 5), truth, names=["cf1", "cf2"])


@pytest.mark.parametrize("cfg, match", [
    ({"bodies": {1: "a"}, "hostnme": "x"}, "unknown natnet mocap key.*hostnme"),
    ({"bodies": {1: "a"}, "type": "optitrack"}, "not 'natnet'"),
    ({}, "'bodies' must map"),
    ({"bodies": {}}, "at least one"),
    ({"bodies": {1: "a", 2: "a"}}, "share one rigid body name"),
    ({"bodies": {1: "a"}, "up_axis": "x"}, "up_axis"),
    ({"bodies": {1: "a"}, "port_command": 0}, "port_command"),
    ({"bodies": {1: "a"}, "data_port": 70000}, "data_port"),
    ({"bodies": {1: "a"}, "data_port": "x"}, "data_port"),
    ({"bodies": {1: "a"}, "multicast": "10.0.0.1"}, "multicast group"),
    ({"bodies": {1: "a"}, "interface_ip": "eth0"}, "interface_ip"),
    ({"bodies": {1: "a"}, "connect_timeout": 0}, "connect_timeout"),
    ({"bodies": {1: "a"}, "frame_timeout": "soon"}, "frame_timeout"),
])
def test_config_errors_name_the_key(cfg, match):
    with pytest.raises(ConfigError, match=match):
        open_natnet_source(cfg)
