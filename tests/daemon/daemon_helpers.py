"""Run `swarm sitl` and `swarm run` as separate processes over real sockets (MAVLink on UDP,
NatNet through the motioncapture client), as a lab would, for the end-to-end tests."""
from __future__ import annotations

import copy
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from swarm.sim.demo import free_udp_block, on_free_ports  # noqa: F401 (tests import free_udp_block from here)

ROOT = Path(__file__).resolve().parents[2]
SITL_CONFIGS = ROOT / "configs" / "sitl"


def merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def deployment(tmp_path: Path, name: str, overrides: dict | None = None) -> Path:
    """configs/sitl/<name>.yaml on its own free MAVLink and NatNet ports, with deep-merged overrides."""
    doc = merge(on_free_ports(yaml.safe_load((SITL_CONFIGS / f"{name}.yaml").read_text())), overrides or {})
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


class Sitl:
    """`swarm sitl CONFIG --speed K` in a child process (stopped with SIGINT, as Ctrl-C)."""

    def __init__(self, config: Path, speed: float = 5.0, extra: list[str] | None = None, log: Path | None = None):
        self.log = open(log, "w") if log else subprocess.DEVNULL
        self.proc = subprocess.Popen([sys.executable, "-m", "swarm", "sitl", str(config), "--speed", str(speed),
                                      *(extra or [])], stdout=subprocess.PIPE, stderr=self.log, text=True, cwd=ROOT)
        self.lines = []
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                raise RuntimeError(f"swarm sitl exited early: {self.lines}")
            self.lines.append(line)
            if line.startswith("sitl: running"):
                return
        raise RuntimeError("swarm sitl did not start")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        rest = self.proc.stdout.read() if self.proc.stdout else ""
        self.lines += rest.splitlines(keepends=True)
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def swarm_run(config: Path, out: Path, *args: str, timeout: float = 240.0, **popen) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "swarm", "run", str(config), "--out", str(out), "--quiet", *args],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, **popen)


def read_csv(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))
