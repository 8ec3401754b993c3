"""Cost of the mocap health check per frame, ``MocapHealth.check(t, positions, quaternions, valid)``,
at 120 Hz with 4-100 bodies: this tree's compiled kernel, and the numpy version it replaced (loaded
from git into a temporary module) unless ``--no-baseline``.

Per call, ``time.perf_counter`` around ``check()`` only (the frame's arrays are made before, new
each frame as ``PoseFrame.arrays`` makes them; bodies move slowly, one is occluded now and then):

* warm: calls back to back, median (and p99) of ``--warm`` calls;
* cold: an 8 ms sleep before each call, median (and p99) of ``--cold`` calls. A 120 Hz frame
  wakes a CPU that idled since the last one (a VM, power saving): caches and branch predictors
  are cold and the CPU may be clocked down, and every small numpy call pays for it.

Run: python benchmarks/bench_mocap_health.py [--bodies 4 20 100] [--warm 5000] [--cold 500]
     [--baseline REV] [--no-baseline]
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from swarm.mocap import health  # noqa: E402

PATH = "swarm/mocap/health.py"
DT = 1.0 / 120.0
COLD_SLEEP = 0.008


def numpy_era_rev() -> str | None:
    """The last revision of swarm/mocap/health.py before the numba kernel, or None."""
    try:
        revs = subprocess.run(["git", "log", "--format=%H", "-S", "def _check_frame", "--", PATH],
                              cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return None
    return f"{revs[-1]}^" if revs else "HEAD"  # not committed yet: HEAD still is the numpy one


def module_at(rev: str) -> ModuleType:
    """swarm/mocap/health.py at git revision `rev`, imported from a temporary file."""
    text = subprocess.run(["git", "show", f"{rev}:{PATH}"], cwd=ROOT, capture_output=True,
                          text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "health_baseline.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("health_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (its dataclass looks the module up)
    spec.loader.exec_module(mod)
    return mod


def frame_arrays(p0: np.ndarray, k: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Frame k: positions (n, 3), quaternions (n, 4), valid (n,), new arrays as the daemon gets."""
    n = len(p0)
    p = p0 + 1e-3 * k  # 0.12 m/s
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    v = np.ones(n, dtype=bool)
    if rng.random() < 0.1:
        v[rng.integers(n)] = False
    return p, q, v


def time_calls(cls: type, n: int, calls: int, sleep: float) -> np.ndarray:
    """Seconds per check() call on a fresh monitor of n bodies, `sleep` s before each call."""
    h = cls([f"cf{i}" for i in range(n)], max_speed=5.0)
    rng = np.random.default_rng(0)
    p0 = rng.uniform(-3, 3, (n, 3))
    for k in range(50):  # past the first frames (and any first-call cost)
        h.check(k * DT, *frame_arrays(p0, k, rng))
    out = np.empty(calls)
    clock = time.perf_counter
    gc.disable()
    try:
        for j in range(calls):
            k = 50 + j
            p, q, v = frame_arrays(p0, k, rng)
            if sleep:
                time.sleep(sleep)
            t0 = clock()
            h.check(k * DT, p, q, v)
            out[j] = clock() - t0
    finally:
        gc.enable()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bodies", type=int, nargs="+", default=[4, 20, 100])
    ap.add_argument("--warm", type=int, default=5000, help="back-to-back calls per case")
    ap.add_argument("--cold", type=int, default=500, help="calls after an 8 ms sleep per case")
    ap.add_argument("--baseline", help="git revision of swarm/mocap/health.py to compare with "
                                       "(default: the last one before the numba kernel)")
    ap.add_argument("--no-baseline", action="store_true")
    args = ap.parse_args()

    impls: list[tuple[str, type]] = [("numba", health.MocapHealth)]
    if not args.no_baseline:
        rev = args.baseline or numpy_era_rev()
        if rev is None:
            print("(no git history found: this tree only)")
        else:
            impls.insert(0, (f"numpy ({rev[:12]})" if args.baseline else "numpy", module_at(rev).MocapHealth))

    print(f"MocapHealth.check() per call, us (warm: {args.warm} back to back; "
          f"cold: {args.cold} after a {COLD_SLEEP * 1e3:g} ms sleep)")
    print(f"{'bodies':>6} {'version':>12} {'warm med':>9} {'warm p99':>9} {'cold med':>9} {'cold p99':>9}")
    for n in args.bodies:
        for label, cls in impls:
            warm = time_calls(cls, n, args.warm, 0.0) * 1e6
            cold = time_calls(cls, n, args.cold, COLD_SLEEP) * 1e6
            print(f"{n:6d} {label:>12} {np.median(warm):9.1f} {np.percentile(warm, 99):9.1f} "
                  f"{np.median(cold):9.1f} {np.percentile(cold, 99):9.1f}", flush=True)


if __name__ == "__main__":
    main()
