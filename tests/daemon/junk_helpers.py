"""A local junk sender for the link-hygiene tests (issue 18): random bytes, NatNet headers with lying
lengths, MAVLink 2 frame starts with random lengths and bad CRCs; to 127.0.0.1 only, in loops bounded
by count and time.  And the UDP ports a process has open (from /proc), to find the daemon's own
udpout source ports."""
from __future__ import annotations

import os
import random
import re
import socket
import struct
import threading
import time

MAVLINK2_MARKER = 0xFD


def junk_datagram(rng: random.Random) -> bytes:
    kind = rng.randrange(4)
    if kind == 0:  # random bytes
        return rng.randbytes(rng.randrange(1, 600))
    if kind == 1:  # a NatNet header (frame of data, model def, server info ...) whose length lies
        mid = rng.choice((7, 5, 1, 3, 8, 10))
        return struct.pack("<HH", mid, rng.randrange(65536)) + rng.randbytes(rng.randrange(0, 200))
    if kind == 2:  # a MAVLink 2 frame start claiming up to 255 bytes of payload, cut short
        return bytes([MAVLINK2_MARKER, rng.randrange(256), rng.choice((0, 1))]) + rng.randbytes(rng.randrange(0, 40))
    # a whole-looking MAVLink 2 frame (right length, real message ids) with a bad CRC
    n = rng.randrange(0, 60)
    head = bytes([MAVLINK2_MARKER, n, 0, 0, rng.randrange(256), rng.randrange(1, 4), 1])
    return head + struct.pack("<I", rng.choice((0, 30, 32, 2, 253)))[:3] + rng.randbytes(n) + rng.randbytes(2)


class Jammer(threading.Thread):
    """`rate` junk datagrams per second to each of `ports` on 127.0.0.1 for at most `duration` s and
    `rate * duration` datagrams per port (stop() ends it early); `sent` counts them."""

    def __init__(self, ports, rate: float = 400.0, duration: float = 8.0, seed: int = 18):
        super().__init__(daemon=True)
        self.ports = sorted(set(int(p) for p in ports))
        self.rate, self.duration = rate, duration
        self.rng = random.Random(seed)
        self.sent = 0
        self._halt = threading.Event()

    def run(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            t0 = time.monotonic()
            limit = int(self.rate * self.duration)
            for i in range(limit):
                if self._halt.is_set() or time.monotonic() - t0 > self.duration + 1.0:
                    break
                for port in self.ports:
                    try:
                        sock.sendto(junk_datagram(self.rng), ("127.0.0.1", port))
                        self.sent += 1
                    except OSError:
                        pass
                delay = t0 + (i + 1) / self.rate - time.monotonic()
                if delay > 0:
                    self._halt.wait(delay)
        finally:
            sock.close()

    def stop(self) -> None:
        self._halt.set()
        self.join(timeout=5)


def udp_ports_of(pid: int) -> set[int]:
    """The local ports of the UDP (IPv4) sockets process `pid` has open."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            m = re.match(r"socket:\[(\d+)\]", os.readlink(f"/proc/{pid}/fd/{fd}"))
        except OSError:
            continue
        if m:
            inodes.add(m.group(1))
    ports = set()
    with open("/proc/net/udp") as fh:
        next(fh)
        for line in fh:
            cols = line.split()
            if cols[9] in inodes:
                ports.add(int(cols[1].split(":")[1], 16))
    return ports
