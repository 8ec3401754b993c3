"""A small, hand-written mutation check of the core: does some unit test fail for each realistic bug?

Each mutant is one text substitution in one core module (the law, the sensor, the formation model,
the setpoint kernel, the SITL's Dryden/gust kernels and wind field). For each, a temporary copy of the
repository gets the substitution, then the unit tests that cover that module run against the copy
(PYTHONPATH points at it, so the copy's ``swarm`` and ``sitl`` are imported, not the editable
install's). A mutant is *killed* when those tests fail, *survived* when they pass. The unmutated copy
runs first and must pass.

    .venv/bin/python tests/tools/mutation_check.py            # all mutants (about 10 min on 2 cores)
    .venv/bin/python tests/tools/mutation_check.py law.order formation.zeros   # some, by name
    .venv/bin/python tests/tools/mutation_check.py --list

Exit status 0 when every mutant is killed or listed in EQUIVALENT (with the argument why), 1 otherwise.
The score and the surviving mutants' arguments live in docs/testing.md; add a mutant here for each
bug a review or a flight finds, with the test that now kills it.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

LAW = "swarm/core/law.py"
SENSING = "swarm/core/sensing.py"
FORMATION = "swarm/core/formation.py"
SETPOINTS = "swarm/flight/setpoints.py"
KERNELS = "sitl/kernels.py"
WIND = "sitl/wind.py"

#: the unit tests that cover each module (run with -x: the first failure kills the mutant)
TESTS = {
    LAW: ["tests/test_sensing_law.py", "tests/test_replay.py", "tests/test_paper_runs.py"],
    SENSING: ["tests/test_sensing_law.py", "tests/test_replay.py", "tests/test_paper_runs.py"],
    FORMATION: ["tests/test_formation.py", "tests/test_config_errors.py", "tests/test_check_deployment.py"],
    SETPOINTS: ["tests/test_setpoints.py"],
    KERNELS: ["tests/sitl/test_sitl_wind.py"],
    WIND: ["tests/sitl/test_sitl_wind.py"],
}


@dataclass(frozen=True)
class Mutant:
    name: str
    path: str
    old: str
    new: str
    count: int = 1  # how many occurrences of ``old`` there must be (all are replaced)
    then: tuple[str, str] | None = None  # a second substitution (old, new), applied after the first


_ORDER_OLD = """        if have_prev and not hold[i]:
            what[i, 0] -= ke * s[i, 0] * dt
            what[i, 1] -= ke * s[i, 1] * dt
            what[i, 2] -= ke * s[i, 2] * dt
        s0 = 0.0"""
_ORDER_S = """        s[i, 2] = s2
"""

MUTANTS = [
    # ---- law (eq. 18)
    # the estimate integrates this frame's s (moved after s is stored), not the previous frame's
    Mutant("law.order", LAW, _ORDER_OLD, "        s0 = 0.0",
           then=(_ORDER_S, _ORDER_S + _ORDER_OLD.rsplit("\n", 1)[0] + "\n")),
    Mutant("law.kp_alpha_swapped", LAW, "self.kp, self.ke, self.alpha = float(kp), float(ke), float(alpha)",
           "self.kp, self.ke, self.alpha = float(alpha), float(ke), float(kp)"),
    Mutant("law.kp_ke_swapped", LAW, "self.kp, self.ke, self.alpha = float(kp), float(ke), float(alpha)",
           "self.kp, self.ke, self.alpha = float(ke), float(kp), float(alpha)"),
    Mutant("law.estimate_sign", LAW, "-= ke * s[i,", "+= ke * s[i,", count=3),
    Mutant("law.first_dt_used", LAW, "if have_prev and not hold[i]:", "if not hold[i]:"),
    Mutant("law.no_conditional_integration", LAW, "hold[i] = sat or freeze[i]", "hold[i] = freeze[i]"),
    Mutant("law.freeze_ignored", LAW, "hold[i] = sat or freeze[i]", "hold[i] = sat"),
    Mutant("law.sig_not_odd", LAW, "sg = -((-x) ** alpha)", "sg = (-x) ** alpha"),
    Mutant("law.eq7", LAW, "f[k] = c / np.sqrt(1.0 - c * c)", "f[k] = c / np.sqrt(1.0 + c * c)"),
    Mutant("law.eq10", LAW, "f[k] = 1.0 / np.sqrt(0.5 * (1.0 - c))", "f[k] = 1.0 / np.sqrt(1.0 - c)"),
    Mutant("law.saturation_scale", LAW, "sc = vmax / nu", "sc = vmax / (nu * nu)"),
    Mutant("law.command_sign", LAW, "u[i, r] = kp * sg - what[i, r]", "u[i, r] = kp * sg + what[i, r]"),
    # ---- sensing
    Mutant("sensing.rod_top", SENSING, "top = np.sqrt(length * length + rho * rho)",
           "top = np.sqrt(length * length + 2.0 * rho * rho)"),
    Mutant("sensing.rim_angle", SENSING, "s = rho / length", "s = 0.5 * rho / length"),
    Mutant("sensing.frame_transposed", SENSING,
           "g[k, r] = rt[k, r, 0] * w0[0] + rt[k, r, 1] * w0[1] + rt[k, r, 2] * w0[2]",
           "g[k, r] = rt[k, 0, r] * w0[0] + rt[k, 1, r] * w0[1] + rt[k, 2, r] * w0[2]"),
    Mutant("sensing.2d_not_projected", SENSING, "ez = p[j, 2] - p[i, 2] if three_d else 0.0", "ez = p[j, 2] - p[i, 2]"),
    Mutant("sensing.ball_check", SENSING, "if length <= rho:", "if length <= 0.5 * rho:"),
    # ---- formation (eq. 12, Lemmas 1 and 3)
    Mutant("formation.zeros_kept", FORMATION, "positive = eig[eig > 1e-9 * scale]", "positive = eig"),
    Mutant("formation.mbar_leaders", FORMATION, "np.diag((~f.leader_mask()).astype(float))",
           "np.diag((f.leader_mask()).astype(float))"),
    Mutant("formation.mbar_all", FORMATION, "m_bar = np.kron(np.diag((~f.leader_mask()).astype(float)), np.eye(d))",
           "m_bar = np.eye(d * f.n)"),
    Mutant("formation.required_rank", FORMATION, "d * n - d * (d + 1) // 2", "d * n - d * (d - 1) // 2"),
    Mutant("formation.incidence_sign", FORMATION, "r[k, d * i : d * i + d] = -g[k] / rho",
           "r[k, d * i : d * i + d] = g[k] / rho"),
    Mutant("formation.f_star", FORMATION, "return self.desired_distances / self.rho",
           "return self.desired_distances * self.rho"),
    Mutant("formation.theta_3d", FORMATION, "return 2.0 * np.arcsin(", "return np.arcsin("),
    Mutant("formation.follower_edges", FORMATION, "~(leader[f.edges[:, 0]] & leader[f.edges[:, 1]])",
           "~(leader[f.edges[:, 0]] | leader[f.edges[:, 1]])"),
    # ---- setpoints (the formation step's vehicle commands)
    Mutant("setpoints.integral_gain", SETPOINTS, "half_g2 = 0.5 * gain * gain", "half_g2 = 0.5 * gain"),
    Mutant("setpoints.integral_gain_full", SETPOINTS, "half_g2 = 0.5 * gain * gain", "half_g2 = gain * gain"),
    Mutant("setpoints.no_anti_windup", SETPOINTS,
           "if (not hold_integral and math.hypot(out[0], out[1]) <= vmax_h and abs(out[2]) <= vmax_v",
           "if (not hold_integral"),
    Mutant("setpoints.integral_clamp", SETPOINTS, "-0.5), 0.5)", "-1.0), 1.0)", count=3),
    Mutant("setpoints.integ_radius", SETPOINTS, "< integ_radius", "< 2.0 * integ_radius"),
    Mutant("setpoints.braking_ignored", SETPOINTS, "integ_radius, vmax_h, vmax_v, braking[k], vw)",
           "integ_radius, vmax_h, vmax_v, False, vw)"),
    Mutant("setpoints.alt_loop_sign", SETPOINTS, "alt_gain * (alt - pos[k, 2])", "alt_gain * (pos[k, 2] - alt)"),
    Mutant("setpoints.M_not_transposed", SETPOINTS,
           "vw[i] = Ms[k, 0, i] * cmd[0] + Ms[k, 1, i] * cmd[1] + Ms[k, 2, i] * cmd[2]",
           "vw[i] = Ms[k, i, 0] * cmd[0] + Ms[k, i, 1] * cmd[1] + Ms[k, i, 2] * cmd[2]"),
    Mutant("setpoints.vertical_clip_one_sided", SETPOINTS, "v[2] = min(max(v[2], -vmax_v), vmax_v)",
           "v[2] = min(v[2], vmax_v)"),
    Mutant("setpoints.planar_leader_alt", SETPOINTS, "target[2] = alt if planar else leader_p[k, 2]",
           "target[2] = leader_p[k, 2]"),
    Mutant("setpoints.clip_in_place", SETPOINTS, "out = np.array(v_world, dtype=np.float64)",
           "out = np.asarray(v_world, dtype=np.float64)"),
    # ---- SITL wind: Dryden kernel, gusts (sitl/kernels.py) and the field (sitl/wind.py)
    Mutant("dryden.w_uses_v_length", KERNELS, "t = length[1 + ax] / airspeed", "t = length[1] / airspeed"),
    Mutant("dryden.v_uses_u_length", KERNELS, "t = length[1 + ax] / airspeed", "t = length[ax] / airspeed"),
    Mutant("dryden.output_mix", KERNELS, "(1.0 - SQRT3) * ts[j, c + 1]", "(SQRT3 - 1.0) * ts[j, c + 1]"),
    Mutant("dryden.u_noise", KERNELS, "math.sqrt(-math.expm1(-2.0 * dt / tu))", "math.sqrt(-math.expm1(-dt / tu))"),
    Mutant("dryden.cascade", KERNELS, "ts[j, c + 1] = e * (d * x1 + x2)", "ts[j, c + 1] = e * (x1 + x2)"),
    Mutant("dryden.q22", KERNELS, "q22 = 0.5 * om - e2 * (d * d + d)", "q22 = 0.5 * om - e2 * (d * d)"),
    Mutant("dryden.airspeed_ground_speed", KERNELS, "d = vel[j, k] - wind_mean[j, k]", "d = vel[j, k]"),
    Mutant("dryden.airspeed_floor", KERNELS, "if va < wp[0]:\n                    va = wp[0]",
           "if va < 0.0:\n                    va = wp[0]"),
    Mutant("gust.pulse_period", KERNELS, "0.5 * (1.0 - math.cos(2.0 * math.pi * tau / dur))",
           "0.5 * (1.0 - math.cos(math.pi * tau / dur))"),
    Mutant("gust.ramp_hold", KERNELS, "if tau >= dur:\n        return 1.0", "if tau >= dur:\n        return 0.0"),
    Mutant("wind.not_stationary_start", WIND, "self.turb_state[:, 1:3] = z[:, 1:3] @ lc.T",
           "self.turb_state[:, 1:3] = z[:, 1:3]"),
    Mutant("wind.always_per_vehicle", WIND, "self.m = n if config.per_vehicle else 1", "self.m = n"),
    Mutant("wind.gust_mask", WIND, "self.g_mask[a, list(x.vehicles)] = True", "self.g_mask[a, :] = True"),
]

#: survivors argued equivalent (name -> why no test can tell); see docs/testing.md
EQUIVALENT: dict[str, str] = {}


def _apply(tree: Path, m: Mutant) -> None:
    f = tree / m.path
    text = f.read_text()
    found = text.count(m.old)
    if found != m.count:
        raise SystemExit(f"mutant {m.name}: {m.path} holds {found} occurrence(s) of its text, expected {m.count}")
    text = text.replace(m.old, m.new)
    if m.then:
        if text.count(m.then[0]) != 1:
            raise SystemExit(f"mutant {m.name}: its second substitution's text is not there exactly once")
        text = text.replace(*m.then)
    f.write_text(text)


def _copy(src: Path, dst: Path) -> None:
    ignore = shutil.ignore_patterns(".git", ".venv", "__pycache__", "*.nbi", "*.nbc", "runs", "*.egg-info",
                                    ".pytest_cache")
    for name in ("swarm", "sitl", "tests", "configs"):
        shutil.copytree(src / name, dst / name, ignore=ignore)
    shutil.copy(src / "pyproject.toml", dst / "pyproject.toml")


def _run_tests(tree: Path, tests: list[str], cache: Path) -> tuple[str, str, float]:
    """Run ``tests`` on ``tree``: ("passed" | "failed" | "error", the first failing test or the last line, s).

    "error" is anything but a test failure (a collection error, an interrupted run): not a kill, since a
    broken copy would "kill" every mutant."""
    env = dict(os.environ, PYTHONPATH=str(tree), NUMBA_CACHE_DIR=str(cache), PYTHONDONTWRITEBYTECODE="1",
               FTISS_ALLOW_SKIPS="all")  # the skip guard (tests/conftest.py) is not what is measured here
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                       cwd=tree, env=env, capture_output=True, text=True)
    dt = time.monotonic() - t0
    lines = r.stdout.strip().splitlines()
    failed = [ln.split(" ")[1] for ln in lines if ln.startswith("FAILED ")]
    errors = [ln for ln in lines if ln.startswith("ERROR ")]
    if r.returncode == 0:
        return "passed", "", dt
    if r.returncode == 1 and failed and not errors:
        return "failed", failed[0], dt
    return "error", (errors[0] if errors else lines[-1] if lines else r.stderr.strip()[-200:]), dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("names", nargs="*", help="mutant names (default: all)")
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args(argv)
    if a.list:
        for m in MUTANTS:
            print(f"{m.name:36s} {m.path}")
        return 0
    chosen = [m for m in MUTANTS if not a.names or m.name in a.names]
    unknown = set(a.names) - {m.name for m in MUTANTS}
    if unknown:
        raise SystemExit(f"unknown mutant(s): {', '.join(sorted(unknown))}")
    with tempfile.TemporaryDirectory(prefix="ftiss-mut-") as tmp:
        tmp = Path(tmp)
        clean = tmp / "clean"  # one snapshot of the working tree: every mutant starts from it
        _copy(ROOT, clean)
        # the unmutated copy must pass, and must be what gets imported
        probe = subprocess.run([sys.executable, "-c", "import swarm, sitl; print(swarm.__file__, sitl.__file__)"],
                               cwd=clean, env=dict(os.environ, PYTHONPATH=str(clean)), capture_output=True, text=True)
        if not probe.stdout.startswith(str(clean)):
            raise SystemExit(f"the copy is not what gets imported: {probe.stdout or probe.stderr}")
        for path in sorted({m.path for m in chosen}):
            status, what, dt = _run_tests(clean, TESTS[path], tmp / "numba-clean")
            if status != "passed":
                raise SystemExit(f"unmutated {path}: its tests do not pass ({what}); fix that first")
        results: dict[str, list[str]] = {"killed": [], "survived": [], "error": []}
        for m in chosen:
            tree = tmp / "m"
            if tree.exists():
                shutil.rmtree(tree)
            _copy(clean, tree)
            _apply(tree, m)
            status, what, dt = _run_tests(tree, TESTS[m.path], tmp / f"numba-{m.name}")
            key = {"passed": "survived", "failed": "killed", "error": "error"}[status]
            label = {"killed": "killed", "error": "ERROR",
                     "survived": "equivalent" if m.name in EQUIVALENT else "SURVIVED"}[key]
            print(f"{label:10s} {m.name:36s} {dt:5.1f} s  {what}", flush=True)
            results[key].append(m.name)
            shutil.rmtree(tmp / f"numba-{m.name}", ignore_errors=True)
    real = [x for x in results["survived"] if x not in EQUIVALENT]
    eq = len(results["survived"]) - len(real)
    not_run = (', ' + str(len(results['error'])) + ' not run (error): ' + ', '.join(results['error'])
               if results['error'] else '')
    print(f"\nmutation score: {len(results['killed'])}/{len(chosen)} killed, {eq} argued equivalent, "
          f"{len(real)} surviving{': ' + ', '.join(real) if real else ''}"
          f"{not_run}")
    return 1 if real or results["error"] else 0


if __name__ == "__main__":
    sys.exit(main())
