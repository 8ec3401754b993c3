"""swarm.mocap.live with the real `motioncapture` client (libmotioncapture) against sitl.natnet.

The OptiTrack client binds the data port on all interfaces: every test picks its own free ports on
127.0.0.1 and the tests run one after the other (never in parallel).
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from sitl.natnet import NatNetServer, circle_poses
from swarm.errors import ConfigError, UserError
from swarm.mocap.live import LiveSource, open_live_source
from swarm.core.rotations import quat_from_yaw, quat_multiply, quat_conjugate, yaw_of_quat

from conftest import require  # noqa: E402  (tests/conftest.py)

require("motioncapture")  # a required component: missing, the session fails (tests/conftest.py)

HOST = "127.0.0.1"
NAMES = ["cf1", "cf2", "cf3"]
POS = np.array([[1.0, 2.0, 0.5], [-1.5, 0.25, 1.25], [0.3, -2.0, 2.0]])
YAWS = np.radians([30.0, -100.0, 170.0])
QUAT = quat_from_yaw(YAWS)


from conftest import free_port  # noqa: E402  (tests/conftest.py)


def static(valid=None):
    v = np.ones(3, dtype=bool) if valid is None else valid
    return lambda: (None, POS, QUAT, v)


def server(**kw) -> NatNetServer:
    kw.setdefault("rate_hz", 120)
    return NatNetServer(list(enumerate(NAMES, start=1)), kw.pop("get", static()), command_port=0,
                        data_port=free_port(), host=HOST, **kw)


def live(srv: NatNetServer, **kw) -> LiveSource:
    return LiveSource("optitrack", {k + 1: n for k, n in enumerate(NAMES)},
                      {"hostname": HOST, "port_command": srv.command_port}, **kw)


def collect(src: LiveSource, seconds: float, warmup: int = 10):
    frames = []
    for k, f in enumerate(src):
        if k < warmup:
            continue
        frames.append(f)
        if f.t - frames[0].t >= seconds:
            return frames
    raise AssertionError("stream ended")


@pytest.mark.parametrize(
    "up_axis,version,rate",
    [("z", "4.1", 120), ("y", "4.1", 120), ("y", "3.1", 120), ("z", "4.1", 360)],
)
def test_optitrack_client_gets_every_body_at_rate_position_and_yaw(up_axis, version, rate):
    sigma_p, sigma_r = 0.002, 0.002
    with server(up_axis=up_axis, natnet_version=version, rate_hz=rate, noise_pos=sigma_p,
                noise_rot=sigma_r, seed=4) as srv:
        t0 = time.monotonic()
        with live(srv, up_axis=up_axis) as src:
            assert time.monotonic() - t0 < 3.0
            frames = collect(src, 1.0)
    measured = (len(frames) - 1) / (frames[-1].t - frames[0].t)
    assert measured == pytest.approx(rate, rel=0.10)
    assert all(set(f.bodies) == set(NAMES) and all(b.valid for b in f.bodies.values())
               for f in frames)
    for k, name in enumerate(NAMES):
        p = np.array([f.bodies[name].position for f in frames])
        q = np.array([f.bodies[name].quaternion for f in frames])
        err = p - POS[k]
        assert np.all(np.abs(err) < 5 * sigma_p + 1e-6), name
        assert np.all(np.abs(err.mean(axis=0)) < 4 * sigma_p / np.sqrt(len(frames)) + 1e-6)
        assert err.std() == pytest.approx(sigma_p, rel=0.25)
        dyaw = np.angle(np.exp(1j * (yaw_of_quat(q) - YAWS[k])))
        assert np.all(np.abs(dyaw) < 6 * sigma_r), name
        # the whole rotation, not only its yaw: angle of q_true^-1 q below the noise bound
        rel = quat_multiply(quat_conjugate(QUAT[k]), q)
        ang = 2 * np.arccos(np.clip(np.abs(rel[:, 0]), 0, 1))
        assert np.all(ang < 6 * sigma_r * np.sqrt(3)), name
    print(f"[{up_axis}-up NatNet {version}] rate {measured:.1f} Hz (server {rate}); "
          f"position error rms {np.sqrt(np.mean(np.square(err))) * 1e3:.2f} mm")


def test_moving_bodies_arrive_where_the_truth_is_at_arrival_time():
    """Bodies on a circle (0.63 m/s): with no latency, each pose matches the truth sampled at the
    frame's arrival time to within a few milliseconds of motion."""
    names = ["a", "b"]
    get = circle_poses(names, radius=1.0, height=1.0, period=10.0, clock=time.monotonic)
    t_origin = get()[0]  # circle_poses counts t from its creation; recover the origin
    origin = time.monotonic() - t_origin
    with NatNetServer(list(enumerate(names, start=1)), get, rate_hz=120, command_port=0,
                      data_port=free_port(), host=HOST) as srv:
        with LiveSource("optitrack", {1: "a", 2: "b"},
                        {"hostname": HOST, "port_command": srv.command_port}, up_axis="z") as src:
            frames = collect(src, 0.5)
    for k, name in enumerate(names):
        err = []
        for f in frames:
            phase = 2 * np.pi * ((f.t - origin) / 10.0 + k / 2)
            truth = [np.cos(phase), np.sin(phase), 1.0]
            err.append(np.linalg.norm(f.bodies[name].position - truth))
            yaw_err = np.angle(np.exp(1j * (yaw_of_quat(f.bodies[name].quaternion)
                                            - (phase + np.pi / 2))))
            assert abs(yaw_err) < 0.02
        # 0.63 m/s x (delivery + scheduling delay): well under 1 cm on loopback
        print(f"{name}: median {np.median(err) * 1e3:.2f} mm, max {max(err) * 1e3:.2f} mm")
        assert np.median(err) < 0.005 and max(err) < 0.02, name


def test_wrong_up_axis_would_be_caught():
    """A Y-up stream read as Z-up puts the body elsewhere: the conversion is not a no-op."""
    with server(up_axis="y") as srv, live(srv, up_axis="z") as src:
        f = collect(src, 0.0, warmup=3)[0]
    assert not np.allclose(f.bodies["cf1"].position, POS[0], atol=0.1)
    np.testing.assert_allclose(f.bodies["cf1"].position, [1.0, 0.5, -2.0], atol=1e-5)


def test_occluded_and_untracked_bodies_come_out_invalid():
    get = static(np.array([True, False, True]))
    with server(get=get, occlusions=[("cf3", 0.0, 1e9)]) as srv, live(srv, up_axis="z") as src:
        frames = collect(src, 0.2)
    for f in frames:
        assert f.bodies["cf1"].valid
        np.testing.assert_allclose(f.bodies["cf1"].position, POS[0], atol=1e-6)
        for name in ("cf2", "cf3"):
            b = f.bodies[name]
            assert not b.valid and np.all(np.isnan(b.position)) and np.all(np.isnan(b.quaternion))


def test_no_server_gives_the_clear_timeout_error_within_the_timeout():
    port = free_port()
    t0 = time.monotonic()
    with pytest.raises(UserError) as e:
        LiveSource("optitrack", {1: "cf1"}, {"hostname": HOST, "port_command": port},
                   connect_timeout=1.0)
    elapsed = time.monotonic() - t0
    assert str(e.value) == f"no OptiTrack server answered at {HOST} within 1 s"
    assert 1.0 <= elapsed < 5.0  # the 1 s timeout ends the wait (slack for a loaded CI machine)
    # the refused source released its slot: another one may be opened
    with server() as srv, live(srv, up_axis="z") as src:
        assert collect(src, 0.0, warmup=1)


def test_stream_that_stops_raises_instead_of_hanging():
    srv = server().start()
    try:
        with live(srv, up_axis="z", frame_timeout=0.3) as src:
            it = iter(src)
            next(it)
            srv.stop()
            t0 = time.monotonic()
            with pytest.raises(UserError, match="no frame for 0.3 s"):
                for _ in it:
                    pass
            assert time.monotonic() - t0 < 1.5
    finally:
        srv.stop()


def test_garbage_on_the_data_port_never_takes_the_ground_station_down():
    """libmotioncapture does not bounds-check frames: malformed ones can hang its process. The
    ground station survives: a clear UserError, or with reconnect=True the stream resumes."""
    rng = np.random.default_rng(0)
    junk = [bytes(rng.integers(0, 256, size=int(n), dtype=np.uint8))
            for n in rng.integers(1, 1500, size=100)]
    junk += [struct.pack("<HH", 7, 100) + bytes(rng.integers(0, 256, size=100, dtype=np.uint8))
             for _ in range(100)]
    client_broke = False  # set by the reconnect=False pass, read by the reconnect=True one
    for reconnect in (False, True):
        with server() as srv, live(srv, up_axis="z", frame_timeout=0.5,
                                   reconnect=reconnect) as src:
            it = iter(src)
            next(it)
            g = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            for j in junk:  # trickled: the client parses only the newest packet it finds
                g.sendto(j, (HOST, srv.data_port))
                time.sleep(0.002)
            g.close()
            t0 = time.monotonic()
            try:
                while time.monotonic() - t0 < 2.0:
                    f = next(it)
                outcome = "frames"
            except UserError as e:
                outcome = str(e)
            print(f"reconnect={reconnect}: {outcome}, restarts {src.restarts}")
            if reconnect:
                assert outcome == "frames"
                assert f.bodies["cf1"].valid
                np.testing.assert_allclose(f.bodies["cf1"].position, POS[0], atol=1e-6)
                # libmotioncapture 1.1 segfaults on these packets; the restart is what saved us
                assert src.restarts >= (1 if client_broke else 0)
            else:
                assert outcome == "frames" or outcome.startswith("OptiTrack client for 127.0.0.1 "
                                                                 "died") or "stopped" in outcome
                client_broke = outcome != "frames"


def test_a_dead_client_process_is_reported():
    with server() as srv, live(srv, up_axis="z") as src:
        it = iter(src)
        next(it)
        src._proc.kill()
        with pytest.raises(UserError, match=r"client for 127.0.0.1 died \(code -9\)"):
            for _ in it:
                pass


def test_one_live_optitrack_source_per_process():
    with server() as srv, live(srv, up_axis="z"):
        with pytest.raises(UserError, match="already open"):
            live(srv, up_axis="z")


def test_mock_type_through_open_live_source():
    cfg = {"type": "mock", "bodies": {7: "a"}, "frequency": 50,
           "rigid_bodies": "a(1,2,3,0.7071068,0,0,0.7071068)"}
    with open_live_source(cfg) as src:
        frames = collect(src, 0.3, warmup=2)
    assert src.agent_of == {"a": 7}
    rate = (len(frames) - 1) / (frames[-1].t - frames[0].t)
    assert rate == pytest.approx(50, rel=0.2)
    b = frames[-1].bodies["a"]
    np.testing.assert_allclose(b.position, [1, 2, 3], atol=1e-6)
    assert yaw_of_quat(b.quaternion) == pytest.approx(np.pi / 2, abs=1e-5)


def test_configuration_mistakes_are_config_errors():
    with pytest.raises(ConfigError, match="unknown mocap type"):
        LiveSource("optitrak", {1: "cf1"})
    with pytest.raises(ConfigError, match="host_name"):
        LiveSource("optitrack", {1: "cf1"}, {"host_name": HOST})
    with pytest.raises(ConfigError, match="up_axis"):
        LiveSource("vicon", {1: "cf1"}, up_axis="x")
    with pytest.raises(ConfigError, match="bodies"):
        open_live_source({"type": "optitrack", "hostname": HOST})
    with pytest.raises(ConfigError, match="share"):
        LiveSource("mock", {1: "cf1", 2: "cf1"})


def test_poll_gives_stacked_frames_in_any_body_order():
    """The event-loop path: select on fileno(), poll(); frames are stacked (PoseFrame.arrays), a
    body the system does not stream comes back invalid, and each frame carries its receipt time."""
    import select

    get = static(np.array([True, False, True]))
    with server(get=get) as srv, live(srv, up_axis="z") as src:
        assert src.names == tuple(NAMES)
        frames = []
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            if select.select([src.fileno()], [], [], 0.1)[0]:
                before = time.perf_counter()
                got = src.poll()
                after = time.perf_counter()
                assert all(before - 1.0 <= f.received <= after for f in got)  # (or at connect)
                frames += got
    assert len(frames) > 30
    order = ("cf3", "nobody", "cf1", "cf2")
    for f in frames:
        assert f.stacked and abs(f.t - time.monotonic()) < 5.0
        p, q, v = f.arrays(order)
        np.testing.assert_array_equal(v, [True, False, True, False])
        np.testing.assert_allclose(p[[0, 2]], POS[[2, 0]], atol=1e-6)
        np.testing.assert_allclose(np.abs(np.sum(q[[0, 2]] * QUAT[[2, 0]], axis=1)), 1.0, atol=1e-6)
        assert np.isnan(p[[1, 3]]).all() and np.isnan(q[[1, 3]]).all()
    last = frames[-1]
    assert not last.bodies["cf2"].valid  # the lazily built dict says the same
    np.testing.assert_allclose(last.bodies["cf1"].position, POS[0], atol=1e-6)
