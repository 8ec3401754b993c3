"""The child -> parent record protocol of swarm.mocap.live, without a mocap server: the decoder on
its own (random frames, arbitrary read boundaries, garbage), and a LiveSource whose child is a fake
worker writing chosen bytes into the real pipe (poll / iteration / messages)."""

from __future__ import annotations

import json
import select
import time

import numpy as np
import pytest

from swarm.errors import UserError
from swarm.mocap import axes, live
from swarm.mocap.live import (FRAME, GarbledStream, LiveSource, RecordReader, _to_world, decode_frame,
                              encode_frame, encode_json, encode_record)
from swarm.mocap.source import PoseFrame


def random_raw(rng: np.random.Generator, k: int, p_lost: float = 0.25) -> np.ndarray:
    """(k, 7) rows as the child packs them: position, a non-unit quaternion, NaN rows for lost."""
    raw = np.empty((k, 7))
    raw[:, :3] = rng.normal(scale=3.0, size=(k, 3))
    raw[:, 3:] = rng.normal(size=(k, 4)) * rng.uniform(0.5, 2.0, size=(k, 1))
    raw[rng.random(k) < p_lost] = np.nan
    return raw


def reference_to_world(pos: np.ndarray, quat: np.ndarray, up_axis: str):
    """The conversion spelled out with swarm.mocap.axes (what live.py did before it used matrices)."""
    q = axes.quat_to_world(quat, up_axis)
    return axes.position_to_world(pos, up_axis, "m"), np.where(q[..., :1] < 0, -q, q)


def expected(raw: np.ndarray, up_axis: str):
    ok = np.isfinite(raw).all(axis=1)
    q = raw[:, 3:] / np.linalg.norm(raw[:, 3:], axis=1, keepdims=True)
    pos, quat = reference_to_world(raw[:, :3], q, up_axis)
    pos[~ok], quat[~ok] = np.nan, np.nan
    return pos, quat, ok


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_to_world_is_the_axes_conversion(up_axis):
    rng = np.random.default_rng(11)
    pos = rng.normal(size=(50, 3))
    quat = rng.normal(size=(50, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    for p, q in ((pos, quat), (pos[0], quat[0])):  # stacks and one pose
        got_p, got_q = _to_world(p, q, up_axis)
        ref_p, ref_q = reference_to_world(p, q, up_axis)
        np.testing.assert_allclose(got_p, ref_p, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got_q, ref_q, rtol=0, atol=1e-15)
    # Y-up by hand: (x, y, z) -> (x, -z, y), [w, x, y, z] -> [w, x, -z, y]
    p, q = _to_world(np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.5, 0.5, -0.5]), up_axis)
    np.testing.assert_allclose(p, [1.0, -3.0, 2.0] if up_axis == "y" else [1.0, 2.0, 3.0])
    np.testing.assert_allclose(q, [0.5, 0.5, 0.5, 0.5] if up_axis == "y" else [0.5, 0.5, 0.5, -0.5])


def split(data: bytes, rng: np.random.Generator) -> list[bytes]:
    """`data` cut at random byte boundaries, single bytes included."""
    cuts = np.sort(rng.choice(np.arange(1, len(data)), size=min(len(data) - 1, 40), replace=False))
    cuts = np.concatenate([cuts, np.arange(1, 12)])  # some one-byte pieces at the start
    cuts = np.unique(cuts)
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]


def check_frame(frame: PoseFrame, t: float, raw: np.ndarray, names: tuple[str, ...], up_axis: str):
    pos, quat, ok = expected(raw, up_axis)
    assert frame.t == t and frame.stacked
    order = tuple(reversed(names))
    p, q, v = frame.arrays(order)
    np.testing.assert_array_equal(v, ok[::-1])
    np.testing.assert_allclose(p, pos[::-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(q, quat[::-1], rtol=0, atol=1e-12)
    assert np.all(q[v, 0] >= 0) and np.allclose(np.linalg.norm(q[v], axis=1), 1.0)
    b = frame.bodies[names[0]]
    assert b.valid == ok[0]


@pytest.mark.parametrize("k,up_axis", [(1, "z"), (4, "y"), (20, "z"), (100, "y")])
def test_round_trip_of_a_backlog_cut_at_arbitrary_boundaries(k, up_axis):
    rng = np.random.default_rng(k)
    names = tuple(f"rb{i}" for i in range(k))
    sent = [(1000.0 + 0.01 * j, random_raw(rng, k)) for j in range(12)]
    sent[3][1][:] = np.nan  # a frame where nothing was tracked
    stream = encode_json({"connected": True}) + b"".join(encode_frame(t, raw) for t, raw in sent)
    for trial in range(3):
        reader = RecordReader(max(1 << 16, 8 + 56 * k))
        records = []
        pieces = [stream] if trial == 0 else split(stream, rng)
        for piece in pieces:
            records += reader.feed(piece)
        assert records[0][0] == ord("J") and json.loads(bytes(records[0][1])) == {"connected": True}
        frames = [decode_frame(payload, names, up_axis, received=5.0) for _, payload in records[1:]]
        assert len(frames) == len(sent)
        for frame, (t, raw) in zip(frames, sent):
            check_frame(frame, t, raw, names, up_axis)
            assert frame.received == 5.0


def test_frame_payloads_that_do_not_fit_are_skipped_not_raised():
    names = ("a", "b")
    raw = random_raw(np.random.default_rng(0), 2, p_lost=0.0)
    good = encode_frame(1.0, raw)[live.HEADER.size:]
    assert decode_frame(good, names, "z") is not None
    assert decode_frame(good, ("a",), "z") is None  # one body too many
    assert decode_frame(good[:-8], names, "z") is None  # short
    assert decode_frame(good + b"\0" * 56, names, "z") is None  # long
    assert decode_frame(encode_frame(np.nan, raw)[live.HEADER.size:], names, "z") is None
    zero = raw.copy()
    zero[1, 3:] = 0.0  # a zero quaternion is not a pose
    f = decode_frame(encode_frame(2.0, zero)[live.HEADER.size:], names, "z")
    np.testing.assert_array_equal(f.arrays(names)[2], [True, False])
    assert np.isnan(f.arrays(names)[0][1]).all()


def test_random_garbage_never_escapes_as_anything_but_garbled_stream():
    rng = np.random.default_rng(1)
    names = tuple(f"rb{i}" for i in range(3))
    for trial in range(300):
        reader = RecordReader(1 << 16)
        junk = bytes(rng.integers(0, 256, size=int(rng.integers(1, 3000)), dtype=np.uint8))
        if trial % 3 == 0:  # plausible headers, junk payloads
            junk = encode_record(FRAME, junk[: 8 + 56 * 3]) + encode_record(int(junk[0]), junk[:20])
        for piece in split(junk, rng) if len(junk) > 1 else [junk]:
            if reader.broken is not None:
                with pytest.raises(GarbledStream):  # and stays so
                    reader.feed(piece)
                break
            for kind, payload in reader.feed(piece):
                if kind == FRAME:
                    with np.errstate(all="ignore"):
                        decode_frame(payload, names, "y")


def test_lost_framing_is_reported_with_the_length():
    reader = RecordReader(1000)
    bad = live.HEADER.pack(10**6, FRAME)
    assert reader.feed(encode_json({"connected": True}) + bad[:3])[0][0] == ord("J")
    assert reader.broken is None
    assert reader.feed(bad[3:] + encode_json({"connected": True})) == []  # nothing after it counts
    assert reader.broken == "a record of 1000000 bytes, more than any record of this source (1000)"
    with pytest.raises(GarbledStream, match=r"a record of 1000000 bytes, more than any record of this source"):
        reader.feed(encode_json({"connected": True}))
    # the records before the bad length in the same chunk are still handed out
    reader = RecordReader(1000)
    frame = encode_frame(1.0, np.zeros((2, 7)))
    got = reader.feed(frame + bad + frame)
    assert len(got) == 1 and bytes(got[0][1]) == frame[live.HEADER.size:] and reader.broken


# -- a LiveSource whose child is a fake worker ----------------------------------------------------
FAKE_WORKER = r"""
import json, os, sys, time
out = os.dup(1)
os.dup2(2, 1)
for hex_chunk, pause in json.loads(os.environ["FAKE_WRITES"]):
    os.write(out, bytes.fromhex(hex_chunk))
    time.sleep(pause)
sys.exit(int(os.environ.get("FAKE_EXIT", "0")))
"""
NAMES = {1: "cf1", 2: "cf2", 3: "cf3"}
CONNECTED = encode_json({"connected": True})


@pytest.fixture
def fake(monkeypatch):
    """fake(writes, exit_code=0, **kw) -> a LiveSource ('Vicon client for fake') whose child writes
    each bytes of `writes` (optionally (bytes, pause s)) then exits with exit_code."""
    monkeypatch.setattr(live, "_WORKER", FAKE_WORKER)
    opened = []

    def make(writes, exit_code=0, **kw):
        plan = [(w.hex(), 0.0) if isinstance(w, bytes) else (w[0].hex(), w[1]) for w in writes]
        monkeypatch.setenv("FAKE_WRITES", json.dumps(plan))
        monkeypatch.setenv("FAKE_EXIT", str(exit_code))
        kw.setdefault("connect_timeout", 5.0)
        src = LiveSource("vicon", NAMES, {"hostname": "fake"}, **kw)
        opened.append(src)
        return src

    yield make
    for src in opened:
        src.close()


def frames_of(rng, n, t0=100.0):
    return [(t0 + j / 120, random_raw(rng, 3)) for j in range(n)]


def select_ready(src: LiveSource) -> bool:
    return bool(select.select([src.fileno()], [], [], 2.0)[0])


def poll_until(src: LiveSource, n: int, timeout: float = 5.0) -> list[PoseFrame]:
    got: list[PoseFrame] = []
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        got += src.poll()
        time.sleep(0.002)
    return got


def test_a_backlog_arrives_whole_in_one_poll_and_bad_records_are_skipped(fake):
    rng = np.random.default_rng(2)
    sent = frames_of(rng, 50)
    junk = [encode_record(ord("X"), b"future"), encode_record(FRAME, b"\0" * 17),
            encode_record(ord("J"), b"{not json"), encode_record(ord("J"), b"[1, 2]")]
    backlog = b"".join(encode_frame(t, raw) for t, raw in sent[:20]) + b"".join(junk)
    backlog += b"".join(encode_frame(t, raw) for t, raw in sent[20:])
    src = fake([(CONNECTED, 0.1), (backlog, 30.0)])
    select_ready(src)
    time.sleep(0.2)  # the whole backlog sits in the pipe
    frames = src.poll()
    assert len(frames) == 50 and src.skipped_records == 4
    assert len({f.received for f in frames}) == 1  # one read completed them all
    for f, (t, raw) in zip(frames, sent):
        check_frame(f, t, raw, src.names, "z")
    assert src.poll() == []


def test_records_trickled_at_arbitrary_boundaries_through_the_pipe(fake):
    rng = np.random.default_rng(3)
    sent = frames_of(rng, 30)
    stream = b"".join(encode_frame(t, raw) for t, raw in sent)
    src = fake([CONNECTED] + [(piece, 0.003) for piece in split(stream, rng)] + [(b"", 30.0)])
    frames = poll_until(src, 30)
    assert len(frames) == 30 and src.skipped_records == 0
    for f, (t, raw) in zip(frames, sent):
        check_frame(f, t, raw, src.names, "z")
    assert all(a.received <= b.received for a, b in zip(frames, frames[1:]))


def test_iteration_reads_the_same_records(fake):
    rng = np.random.default_rng(4)
    sent = frames_of(rng, 5)
    src = fake([CONNECTED, b"".join(encode_frame(t, raw) for t, raw in sent), (b"", 30.0)],
               frame_timeout=0.3)
    it = iter(src)
    for t, raw in sent:
        f = next(it)
        check_frame(f, t, raw, src.names, "z")
        assert f.received is not None
    with pytest.raises(UserError, match=r"^Vicon stream from fake stopped: no frame for 0.3 s$"):
        next(it)


@pytest.mark.parametrize("use_poll", [True, False])
def test_lost_framing_is_a_broken_client(fake, use_poll):
    rng = np.random.default_rng(5)
    (t, raw), = frames_of(rng, 1)
    bad = live.HEADER.pack(0xFFFFFFFF, FRAME) + b"garbage"
    src = fake([(CONNECTED, 0.1), encode_frame(t, raw) + bad, (b"", 30.0)])
    message = (r"^Vicon client for fake: unreadable record from the client process \(a record of "
               r"4294967295 bytes, more than any record of this source \(65536\)\)$")
    if use_poll:
        with pytest.raises(UserError, match=message):
            poll_until(src, 2)
        with pytest.raises(UserError, match=message):  # and stays broken
            src.poll()
    else:
        it = iter(src)
        check_frame(next(it), t, raw, src.names, "z")
        with pytest.raises(UserError, match=message):
            next(it)


def test_lost_framing_with_reconnect_restarts_and_keeps_the_good_frames(fake):
    rng = np.random.default_rng(6)
    (t, raw), = frames_of(rng, 1)
    src = fake([(CONNECTED, 0.1), encode_frame(t, raw) + b"\xff" * 9, (b"", 30.0)], reconnect=True)
    frames = []
    deadline = time.monotonic() + 5.0
    while src.restarts == 0 and time.monotonic() < deadline:
        frames += src.poll()  # the frame and the garbage come in one read: one poll has both
        time.sleep(0.005)
    assert src.restarts == 1
    assert len(frames) == 1
    check_frame(frames[0], t, raw, src.names, "z")
    assert poll_until(src, 1)[0].t == t  # the restarted (fake) child says the same again


def test_a_record_cut_short_by_the_client_dying_is_a_dead_client(fake):
    rng = np.random.default_rng(7)
    (t, raw), = frames_of(rng, 1)
    src = fake([CONNECTED, encode_frame(t, raw)[:-5]], exit_code=4)
    deadline = time.monotonic() + 5.0
    with pytest.raises(UserError, match=r"^Vicon client for fake died \(code 4\)$"):
        while time.monotonic() < deadline:
            assert src.poll() == []
            time.sleep(0.01)


def test_an_error_record_raises_the_clients_message(fake):
    src = fake([CONNECTED, (encode_json({"error": "boom"}), 30.0)])
    with pytest.raises(UserError, match=r"^Vicon client for fake: boom$"):
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            src.poll()
            time.sleep(0.01)


def test_connect_messages_through_the_binary_records(fake):
    with pytest.raises(UserError, match=r"^Vicon connection to fake failed: no route$"):
        fake([encode_json({"error": "no route"})])
    with pytest.raises(UserError, match=r"^Vicon client at fake exited \(code 3\) before connecting$"):
        fake([], exit_code=3)
    with pytest.raises(UserError, match=r"^Vicon connection to fake failed: unreadable record"):
        fake([b"\xff" * 16, (b"", 30.0)])
    with pytest.raises(UserError, match=r"^no Vicon server answered at fake within 0.5 s$"):
        fake([(b"", 30.0)], connect_timeout=0.5)
