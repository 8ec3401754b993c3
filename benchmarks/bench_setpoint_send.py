"""Cost of sending one SET_POSITION_TARGET_LOCAL_NED to every vehicle (one mocap frame's setpoints).

pymavlink's ``set_position_target_local_ned_send`` once per link (the arguments already Python
floats, as favourable to it as it gets) against ``swarm.vehicles.mavlink.mavpack.SetpointSender.send`` for all links
at once; plain, with a tlog (one shared TlogWriter, as the daemon has), and with signing.  Each link is
a VehicleLink on udpout to its own bound loopback socket, drained between timed batches.

Run: python benchmarks/bench_setpoint_send.py [--batches 2000]
"""
from __future__ import annotations

import argparse
import socket
import tempfile
import time
from pathlib import Path

import numpy as np

from swarm.vehicles.mavlink.link import MASK_VELOCITY_YAW, TlogWriter, VehicleLink
from swarm.vehicles.mavlink.mavpack import SetpointSender

KEY = bytes(range(32))


class Rig:
    """n links to n drained receivers."""

    def __init__(self, n: int, tlog: TlogWriter | None, signing: bool):
        self.rx, self.links = [], []
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.rx.append(s)
            self.links.append(VehicleLink(f"cf{i}", f"udpout:127.0.0.1:{s.getsockname()[1]}", i + 1, 1,
                                          tlog=tlog, signing_key=KEY if signing else None))

    def drain(self) -> None:
        for s in self.rx:
            try:
                while True:
                    s.recv(4096)
            except BlockingIOError:
                pass

    def close(self) -> None:
        for link in self.links:
            link.close()
        for s in self.rx:
            s.close()


def timed(rig: Rig, batch, batches: int) -> np.ndarray:
    """Seconds per batch of `batches` calls of batch(b) (receivers drained every 20, untimed)."""
    out = np.empty(batches)
    for b in range(batches):
        if b % 20 == 0:
            rig.drain()
        t0 = time.perf_counter()
        batch(b)
        out[b] = time.perf_counter() - t0
    return out


def pymavlink_batch(rig: Rig, vel: np.ndarray, yaw: np.ndarray):
    rows = [(link.conn.mav, link.sysid, link.compid, *map(float, v), float(y))
            for link, v, y in zip(rig.links, vel, yaw)]

    def batch(b: int) -> None:
        for mav, sysid, compid, vx, vy, vz, y in rows:
            mav.set_position_target_local_ned_send(b, sysid, compid, 1, MASK_VELOCITY_YAW, 0.0, 0.0, 0.0,
                                                   vx, vy, vz, 0.0, 0.0, 0.0, y, 0.0)
    return batch


def sender_batch(rig: Rig, vel: np.ndarray, yaw: np.ndarray):
    sender = SetpointSender(rig.links)
    n = len(rig.links)
    idx, pos, t = np.arange(n), np.zeros((n, 3)), np.zeros(n, np.int64)

    def batch(b: int) -> None:
        t[:] = b
        sender.send(idx, t, MASK_VELOCITY_YAW, pos, vel, yaw)
    return batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batches", type=int, default=2000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"median (p99) over {args.batches} batches; us per batch / us per vehicle")
    print(f"{'links':>5} {'variant':<14} {'pymavlink per link':>30} {'SetpointSender':>30} {'speed-up':>8}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (4, 20, 100):
            vel, yaw = rng.normal(0, 1, (n, 3)), rng.uniform(-3, 3, n)
            for variant in ("plain", "tlog", "signing", "signing+tlog"):
                cells = []
                for make in (pymavlink_batch, sender_batch):
                    tlog = TlogWriter(Path(tmp) / f"{n}-{variant}-{make.__name__}.tlog") if "tlog" in variant else None
                    rig = Rig(n, tlog, "signing" in variant)
                    try:
                        batch = make(rig, vel, yaw)
                        timed(rig, batch, 100)  # warm up
                        dt = timed(rig, batch, args.batches)
                    finally:
                        rig.close()
                        if tlog is not None:
                            tlog.close()
                    med, p99 = np.median(dt) * 1e6, np.percentile(dt, 99) * 1e6
                    cells.append(med)
                    text = f"{med:8.1f} ({p99:7.1f}) / {med / n:5.2f}"
                    cells.append(text)
                print(f"{n:5d} {variant:<14} {cells[1]:>30} {cells[3]:>30} {cells[0] / cells[2]:7.1f}x")


if __name__ == "__main__":
    main()
