"""Ground-station CPU per live mocap frame: ``LiveSource.poll()`` + the stacked arrays the daemon
needs, with the real motioncapture (libmotioncapture) OptiTrack client in its child process fed by
the SITL's NatNet server (sitl/natnet.py, run in a process of its own) at 120 Hz.

Per wake-up of an event loop that selects on ``src.fileno()``, the main thread's CPU time
(``time.thread_time``: user + kernel, so the ``os.read`` counts) of

* binary (this tree): ``frames = src.poll()`` then ``frame.arrays(names)`` for each frame;
* json (the last tree whose child printed JSON lines, loaded from git): ``src.poll()`` then the
  daemon's former loop over ``frame.bodies`` building the same (n, 3), (n, 4), (n,) arrays.

``names`` is the daemon's order (here the reverse of the source's, so the index is a real
permutation). Bodies fly on a circle. Median and p99 in microseconds, per wake-up with one frame
(wake-ups with two or more frames are counted, not mixed in).

A second table gives the same decoding work warm: records (or JSON lines) already in memory,
decoded back to back in this process, no pipe, no sleeping between frames. On a machine whose CPU
idles between 120 Hz frames (a VM, power saving), the live numbers are several times the warm ones:
every frame starts on a cold CPU, and that penalty grows with the code each frame touches.

Run: python benchmarks/bench_mocap_live.py [--seconds 8] [--bodies 4 20 100] [--up-axis z]
     [--no-json] [--out results.json]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import multiprocessing as mp
import select
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.mocap.live import LiveSource  # noqa: E402

HOST = "127.0.0.1"
RATE_HZ = 120.0
WARMUP_FRAMES = 60


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, 0))
    port = s.getsockname()[1]
    s.close()
    return port


def serve(names: list[str], data_port: int, up_axis: str, ports: mp.Queue, stop: mp.Event) -> None:
    """A NatNet server (own process, so its threads do not share this process's GIL) streaming
    `names` on a circle; reports its command port on `ports`."""
    sys.path.insert(0, str(ROOT))
    from sitl.natnet import NatNetServer, circle_poses

    get = circle_poses(names, radius=2.0, height=1.0, period=10.0)
    with NatNetServer(list(enumerate(names, start=1)), get, rate_hz=RATE_HZ, command_port=0,
                      data_port=data_port, host=HOST, up_axis=up_axis) as srv:
        ports.put(srv.command_port)
        stop.wait()


def json_era_module() -> ModuleType | None:
    """swarm/mocap/live.py as it was before the binary protocol (from git), or None."""
    try:
        first = subprocess.run(
            ["git", "log", "--format=%H", "-S", 'HEADER = struct.Struct("<IB")', "--",
             "swarm/mocap/live.py"], cwd=ROOT, capture_output=True, text=True, check=True,
        ).stdout.split()
        if not first:
            return None
        text = subprocess.run(["git", "show", f"{first[-1]}^:swarm/mocap/live.py"], cwd=ROOT,
                              capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "live_json_era.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("live_json_era", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def old_daemon_arrays(frame, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What swarm/daemon.py's _on_frame did with a dict frame before PoseFrame.arrays."""
    n = len(names)
    pos = np.full((n, 3), np.nan)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    valid = np.zeros(n, dtype=bool)
    get = frame.bodies.get
    for k, name in enumerate(names):
        bp = get(name)
        if bp is not None and bp.valid:
            pos[k], quat[k], valid[k] = bp.position, bp.quaternion, True
    return pos, quat, valid


def measure(source_cls: type, k: int, seconds: float, up_axis: str,
            to_arrays: Callable) -> dict:
    names = [f"cf{i:03d}" for i in range(k)]
    ctx = mp.get_context("spawn")
    ports, stop = ctx.Queue(), ctx.Event()
    data_port = free_port()
    server = ctx.Process(target=serve, args=(names, data_port, up_axis, ports, stop), daemon=True)
    server.start()
    try:
        cmd_port = ports.get(timeout=30)
        src = source_cls("optitrack", {i: n for i, n in enumerate(names)},
                         {"hostname": HOST, "port_command": cmd_port}, up_axis=up_axis,
                         connect_timeout=10.0, frame_timeout=2.0)
        try:
            return run_loop(src, tuple(reversed(names)), seconds, to_arrays)
        finally:
            src.close()
    finally:
        stop.set()
        server.join(timeout=5)
        if server.is_alive():
            server.kill()


def run_loop(src, order: tuple[str, ...], seconds: float, to_arrays: Callable) -> dict:
    """Select on the source, poll, build the arrays; CPU per wake-up with one frame."""
    fd = src.fileno()
    cpu_one: list[float] = []
    multi = frames = 0
    t_first = t_last = None
    thread_time = time.thread_time
    deadline = time.monotonic() + seconds + WARMUP_FRAMES / RATE_HZ + 2.0
    while time.monotonic() < deadline:
        if not select.select([fd], [], [], 1.0)[0]:
            continue
        c0 = thread_time()
        got = src.poll()
        for frame in got:
            pos, quat, valid = to_arrays(frame, order)
        c1 = thread_time()
        frames += len(got)
        if frames <= WARMUP_FRAMES or not got:
            continue
        if t_first is None:
            t_first = got[0].t
            deadline = time.monotonic() + seconds
        t_last = got[-1].t
        if len(got) == 1:
            cpu_one.append(c1 - c0)
        else:
            multi += 1
        assert valid.all(), "a body was lost"
    us = np.array(cpu_one) * 1e6
    rate = (frames - WARMUP_FRAMES - 1) / (t_last - t_first) if t_first is not None else 0.0
    return {"wakeups": len(us), "multi_frame_wakeups": multi, "rate_hz": rate,
            "median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "max_us": float(us.max())}


def warm(old: ModuleType | None, k: int, frames: int = 3000) -> dict[str, float]:
    """Median CPU (us) per frame of the decoding alone, back to back in this process."""
    from swarm.mocap.live import RecordReader, decode_frame, encode_frame

    names = tuple(f"cf{i:03d}" for i in range(k))
    order = tuple(reversed(names))
    rng = np.random.default_rng(0)
    raw = np.hstack([rng.normal(size=(k, 3)), np.tile([1.0, 0.0, 0.0, 0.0], (k, 1))])
    record = encode_frame(1.0, raw)
    reader = RecordReader(1 << 20)

    def binary() -> None:
        for _, payload in reader.feed(record):
            decode_frame(payload, names, "z", 0.0).arrays(order)

    out = {"binary": _median_cpu(binary, frames)}
    if old is not None:
        src = old.LiveSource.__new__(old.LiveSource)  # only _frame() is used: no child
        src.bodies, src.up_axis = dict(enumerate(names)), "z"
        line = json.dumps({"t": 1.0, "b": {n: list(map(float, raw[i])) for i, n in enumerate(names)}})
        data = line.encode()

        def json_era() -> None:
            old_daemon_arrays(src._frame(json.loads(data), 0.0), order)

        out["json"] = _median_cpu(json_era, frames)
    return out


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
    ap.add_argument("--no-json", action="store_true", help="skip the JSON-era comparison")
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args()

    paths: list[tuple[str, type, Callable]] = [
        ("binary", LiveSource, lambda frame, order: frame.arrays(order))]
    old = None if args.no_json else json_era_module()
    if old is not None:
        paths.append(("json", old.LiveSource, old_daemon_arrays))
    elif not args.no_json:
        print("(no JSON-era swarm/mocap/live.py found in git: binary path only)")

    results = []
    print(f"poll() + arrays per wake-up with one frame, {RATE_HZ:g} Hz, {args.up_axis}-up, "
          f"{args.seconds:g} s per case (main-thread CPU, us)")
    print(f"{'bodies':>6} {'path':>7} {'median':>8} {'p99':>8} {'max':>8} {'wake-ups':>9} "
          f"{'multi':>6} {'rate Hz':>8}")
    for k in args.bodies:
        for label, cls, to_arrays in paths:
            r = measure(cls, k, args.seconds, args.up_axis, to_arrays)
            r.update(bodies=k, path=label)
            results.append(r)
            print(f"{k:6d} {label:>7} {r['median_us']:8.1f} {r['p99_us']:8.1f} {r['max_us']:8.1f} "
                  f"{r['wakeups']:9d} {r['multi_frame_wakeups']:6d} {r['rate_hz']:8.1f}", flush=True)
    print("\nthe same decoding warm (records in memory, back to back): median us per frame")
    print(f"{'bodies':>6} " + " ".join(f"{label:>7}" for label, _, _ in paths))
    for k in args.bodies:
        w = warm(old, k)
        for label, _, _ in paths:
            results.append({"bodies": k, "path": label, "warm_median_us": w[label]})
        print(f"{k:6d} " + " ".join(f"{w[label]:7.1f}" for label, _, _ in paths))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
