"""Ground-station CPU per mocap frame of the in-process NatNet client (swarm.mocap.natnet_client):
``NatNetSource.poll()`` + the stacked arrays the daemon needs, fed by the SITL's NatNet server
(sitl/natnet.py) running in a process of its own (spawned, so its threads never take this
process's GIL) at 120 Hz.

Per wake-up of an event loop that selects on ``src.fileno()``: the main thread's CPU time
(``time.thread_time``: user + kernel, so the ``recv_into`` syscall counts) of ``frames =
src.poll()`` then ``frame.arrays(names)`` for each frame, ``names`` in the reverse of the source's
order (a real permutation, as the daemon's). Median, p99 and max in microseconds over wake-ups
with exactly one frame (wake-ups with two or more are counted, not mixed in). Bodies fly on a
circle; every body must be valid in every frame.

``--live`` measures :class:`swarm.mocap.live.LiveSource` (libmotioncapture in its child process)
the same way in the same run, for comparison (as benchmarks/bench_mocap_live.py does). The "hop"
columns are ``frame.received - frame.t`` (both CLOCK_MONOTONIC on Linux): for LiveSource the
child-to-parent delay after libmotioncapture's receive; for NatNetSource both are read right
after the ``recv_into``, so it is ~0 by construction (what the in-process client removes).

A second table gives the decoding warm: the same NAT_FRAMEOFDATA datagram decoded back to back
from memory (no socket, no sleep between frames); the live numbers include the cold CPU of a
machine that idles between 120 Hz frames.

Run: python benchmarks/bench_natnet_client.py [--seconds 8] [--bodies 4 20 100] [--up-axis z]
     [--natnet 4.1] [--live] [--out results.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import select
import socket
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.mocap.natnet_client import NatNetSource  # noqa: E402

HOST = "127.0.0.1"
RATE_HZ = 120.0
WARMUP_FRAMES = 60


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def serve(names: list[str], data_port: int, up_axis: str, version: str, ports: mp.Queue,
          stop: mp.Event) -> None:
    """A NatNet server (own process) streaming `names` on a circle; reports its command port."""
    sys.path.insert(0, str(ROOT))
    from sitl.natnet import NatNetServer, circle_poses

    get = circle_poses(names, radius=2.0, height=1.0, period=10.0)
    with NatNetServer(list(enumerate(names, start=1)), get, rate_hz=RATE_HZ, command_port=0,
                      data_port=data_port, host=HOST, up_axis=up_axis,
                      natnet_version=version) as srv:
        ports.put(srv.command_port)
        stop.wait()


def open_natnet(bodies: dict, cmd_port: int, up_axis: str):
    return NatNetSource(bodies, hostname=HOST, port_command=cmd_port, up_axis=up_axis,
                        connect_timeout=10.0, frame_timeout=2.0)


def open_live(bodies: dict, cmd_port: int, up_axis: str):
    from swarm.mocap.live import LiveSource

    return LiveSource("optitrack", bodies, {"hostname": HOST, "port_command": cmd_port},
                      up_axis=up_axis, connect_timeout=10.0, frame_timeout=2.0)


def measure(opener: Callable, k: int, seconds: float, up_axis: str, version: str) -> dict:
    names = [f"cf{i:03d}" for i in range(k)]
    ctx = mp.get_context("spawn")
    ports, stop = ctx.Queue(), ctx.Event()
    server = ctx.Process(target=serve, args=(names, free_port(), up_axis, version, ports, stop),
                         daemon=True)
    server.start()
    try:
        src = opener({i: n for i, n in enumerate(names)}, ports.get(timeout=30), up_axis)
        try:
            return run_loop(src, tuple(reversed(names)), seconds)
        finally:
            src.close()
    finally:
        stop.set()
        server.join(timeout=5)
        if server.is_alive():
            server.kill()


def run_loop(src, order: tuple[str, ...], seconds: float) -> dict:
    """Select on the source, poll, build the arrays; CPU per wake-up with one frame."""
    fd = src.fileno()
    cpu_one: list[float] = []
    hops: list[float] = []
    multi = frames = 0
    t_first = t_last = None
    thread_time = time.thread_time
    deadline = time.monotonic() + seconds + WARMUP_FRAMES / RATE_HZ + 2.0
    valid = np.ones(1, dtype=bool)
    while time.monotonic() < deadline:
        if not select.select([fd], [], [], 1.0)[0]:
            continue
        c0 = thread_time()
        got = src.poll()
        for frame in got:
            pos, quat, valid = frame.arrays(order)
        c1 = thread_time()
        frames += len(got)
        if frames <= WARMUP_FRAMES or not got:
            continue
        hops.extend(f.received - f.t for f in got)
        if t_first is None:
            t_first = got[0].t
            deadline = time.monotonic() + seconds
        t_last = got[-1].t
        if len(got) == 1:
            cpu_one.append(c1 - c0)
        else:
            multi += 1
        if not valid.all():
            raise SystemExit("a body was lost")
    if not cpu_one:
        raise SystemExit("no frames measured")
    us = np.array(cpu_one) * 1e6
    rate = (frames - WARMUP_FRAMES - 1) / (t_last - t_first)
    return {"wakeups": len(us), "multi_frame_wakeups": multi, "rate_hz": rate,
            "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max()), "hop_median_us": float(np.median(hops) * 1e6),
            "hop_p99_us": float(np.percentile(hops, 99) * 1e6), "bad": getattr(src, "bad", 0),
            "stale": getattr(src, "stale", 0)}


def warm(k: int, up_axis: str, version: str, frames: int = 3000) -> dict[str, float]:
    """Median CPU (us) per frame of the decoding alone, from memory: ``parse_frame`` only, and
    what poll() does per datagram after its recv (``parse_frame`` + ``BodyDecoder.pose_frame``:
    id -> row, validity, axes, PoseFrame) followed by ``arrays(names)``."""
    from sitl.natnet import frame_packet
    from swarm.mocap.natnet_wire import BodyDecoder, RigidBodyDescription, parse_frame

    ver = tuple(int(c) for c in version.split("."))
    names = tuple(f"cf{i:03d}" for i in range(k))
    order = tuple(reversed(names))
    rng = np.random.default_rng(0)
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pkt = frame_packet(1, list(range(k)), rng.normal(size=(k, 3)), q, [True] * k, 1.0, ver)
    buf = bytearray(65536)
    buf[:len(pkt)] = pkt
    n = len(pkt)
    decoder = BodyDecoder(names, up_axis)
    decoder.describe({i: RigidBodyDescription(i, name, -1, (0.0, 0.0, 0.0))
                      for i, name in enumerate(names)})

    def parse() -> None:
        parse_frame(buf, ver, n)

    def whole() -> None:
        decoder.pose_frame(parse_frame(buf, ver, n), 0.0, 0.0)[0].arrays(order)

    return {"parse_frame": _median_cpu(parse, frames), "datagram+arrays": _median_cpu(whole, frames)}


def _median_cpu(fn: Callable[[], None], frames: int) -> float:
    for _ in range(200):
        fn()
    cpu = np.empty(frames)
    thread_time = time.thread_time
    for j in range(frames):
        c0 = thread_time()
        fn()
        cpu[j] = thread_time() - c0
    return float(np.median(cpu) * 1e6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="measured seconds per case")
    ap.add_argument("--bodies", type=int, nargs="+", default=[4, 20, 100])
    ap.add_argument("--up-axis", default="z", choices=["y", "z"])
    ap.add_argument("--natnet", default="4.1", choices=["4.1", "3.1"])
    ap.add_argument("--live", action="store_true", help="also measure LiveSource (libmotioncapture)")
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args()

    paths: list[tuple[str, Callable]] = [("natnet", open_natnet)]
    if args.live:
        paths.append(("live", open_live))
    results = []
    print(f"poll() + arrays per wake-up with one frame, {RATE_HZ:g} Hz, {args.up_axis}-up, NatNet "
          f"{args.natnet}, server in its own process, {args.seconds:g} s per case "
          "(main-thread CPU, us)")
    print(f"{'bodies':>6} {'path':>7} {'median':>8} {'p99':>8} {'max':>8} {'wake-ups':>9} "
          f"{'multi':>6} {'rate Hz':>8} {'bad':>4} {'stale':>5} {'hop p50':>8} {'hop p99':>8}")
    for k in args.bodies:
        for label, opener in paths:
            r = measure(opener, k, args.seconds, args.up_axis, args.natnet)
            r.update(bodies=k, path=label)
            results.append(r)
            print(f"{k:6d} {label:>7} {r['median_us']:8.1f} {r['p99_us']:8.1f} {r['max_us']:8.1f} "
                  f"{r['wakeups']:9d} {r['multi_frame_wakeups']:6d} {r['rate_hz']:8.1f} "
                  f"{r['bad']:4d} {r['stale']:5d} {r['hop_median_us']:8.1f} {r['hop_p99_us']:8.1f}",
                  flush=True)
    print("\nthe decoding warm (one datagram in memory, back to back): median us per frame")
    print(f"{'bodies':>6} {'parse_frame':>12} {'datagram+arrays':>16}")
    for k in args.bodies:
        w = warm(k, args.up_axis, args.natnet)
        results.append({"bodies": k, "path": "natnet-warm", **w})
        print(f"{k:6d} {w['parse_frame']:12.1f} {w['datagram+arrays']:16.1f}")
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
