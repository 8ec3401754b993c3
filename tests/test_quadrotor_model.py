"""The quadrotor model (swarm/quadrotor.py): the law flying the SITL's Crazyflies in-process.

Every flight here is deterministic (still air unless a test adds wind; the SITL is seeded), so the
thresholds are margins over measured values, each justified where it is used. Shared setting:
Figure 3's tetrahedron (configs/paper/fig3_tetrahedron_3d.yaml) at the Crazyflie-compatible gains of
configs/paper/fig3_tetrahedron_3d_quadrotor.yaml (kp 0.05, ke 0.05, alpha 0.5) unless a test says
otherwise, yaw-only random frames (seed 1), 40 s.
"""

import math

import numpy as np
import pytest
import yaml

from swarm.cli import main
from swarm.config.scenario import Ctx, load_scenario, parse_control, parse_simulation
from swarm.errors import ConfigError
from swarm.sim.kinematic import simulate, total_disturbance_local
from swarm.sim.quadrotor import FlightFault, leader_displacement, simulate_quadrotor
from swarm.core.rotations import quat_to_matrix, yaw_of_quat

BIAS = {3: [0.3, -0.1, 0.1], 4: [-0.2, 0.2, -0.1]}  # a different direction per follower: signs per axis
CF_GAINS = {"kp": 0.05, "ke": 0.05, "alpha": 0.5}


def fig3(paper_dir, control=None, **sim):
    """Figure 3's scenario with simulation keys replaced (model quadrotor by default)."""
    s = load_scenario(paper_dir / "fig3_tetrahedron_3d.yaml")
    raw = dict(s.raw["simulation"], model="quadrotor", local_frames="random_yaw", disturbance={})
    raw.update(sim)
    s.simulation = parse_simulation(Ctx("test"), raw, s.formation)
    s.control = parse_control(Ctx("test"), dict(CF_GAINS if control is None else control))
    return s


def both(s):
    """The quadrotor flight and the kinematic run of the same scenario, with the same local frames."""
    q = simulate_quadrotor(s, progress=False)
    k = simulate(s, local_frames=q.local_frames, progress=False)
    return q, k


def norm(res):
    return np.linalg.norm(res.errors, axis=1)


def first_below(res, fraction):
    n = norm(res)
    return float(res.t[np.argmax(n < fraction * n[0])])


def test_fig3_without_disturbance_converges_and_tracks_the_kinematic_model(paper_dir):
    s = fig3(paper_dir)
    q, k = both(s)
    nq, nk = norm(q), norm(k)
    assert nq[0] == pytest.approx(nk[0]) == pytest.approx(2.787, abs=1e-3)  # both start where the paper does
    # Converged: over the last 5 s every edge's f error stays below 0.06, i.e. every |l_ij - l*_ij| below
    # 6 mm (r_c = 0.1 m), 2 % of the initial error norm. Not to zero: sig(s)^alpha's infinite slope at
    # s = 0 and the ~0.3 s velocity loop leave a limit cycle (measured max 0.035 here; docs/sweeps.md).
    assert nq[q.t >= 35].max() < 0.06
    # The same transient as the kinematic model: the error first falls below 20 % of its initial value
    # within 1.5 s of the kinematic time (measured 7.06 s against 6.28 s; the loop lags each command by
    # ~0.2-0.3 s and the transient has two swings).
    assert abs(first_below(q, 0.2) - first_below(k, 0.2)) < 1.5
    # ... and the followers fly the kinematic paths: a velocity loop with a ~0.3 s rise lags an ideal
    # integrator by about rise time x speed, so over the transient (first 10 s) the followers stay within
    # 0.3 s x the peak command speed of their kinematic positions (measured 3.9 cm against 5.7 cm).
    # (Later the formation's neutral rotation about the leaders' axis, which no edge measures, lets
    # positions part without any error.)
    fol = s.formation.followers
    pk = np.stack([np.stack([np.interp(q.t, k.t, k.positions[:, i, a]) for a in range(3)], -1) for i in fol], 1)
    early = q.t <= 10
    dev = np.linalg.norm(q.positions[early][:, fol] - pk[early], axis=2).max()
    assert dev < 0.3 * np.linalg.norm(k.u, axis=2).max()
    assert q.steps == 40000 and q.t[-1] == pytest.approx(40.0)
    # the kinematic model with these gains is far closer to zero: the difference is the vehicle
    assert nk[-1] < 0.005


def test_the_papers_fig3_gains_make_the_crazyflies_oscillate(paper_dir):
    """kp 0.5, ke 0.1: linearised formation modes up to 13.9 1/s, beyond the Crazyflie velocity loop
    (omega_n ~ 5 rad/s). The kinematic model converges within a second; the quadrotors do not."""
    s = fig3(paper_dir, control={"kp": 0.5, "ke": 0.1, "alpha": 0.5}, duration=20.0)
    q, k = both(s)
    assert norm(k)[k.t >= 15].max() < 0.01
    assert norm(q)[q.t >= 15].min() > 0.2  # edge errors of centimetres, all the time
    assert norm(q)[q.t >= 15].max() > 0.5


def test_a_velocity_bias_is_the_papers_disturbance_and_the_estimate_finds_it(paper_dir):
    """bias = -w: the vehicle flies v_cmd + w (eq. 17), so Theorem 3's limit Q_i^T (w_i - v*) holds."""
    s = fig3(paper_dir, disturbance=BIAS, quadrotor={"floor": -2.0})
    q, k = both(s)
    limit = total_disturbance_local(s, q.local_frames, float(q.t[-1]))
    w = s.simulation.disturbance[s.formation.followers]
    assert np.allclose(np.linalg.norm(limit, axis=1), np.linalg.norm(w, axis=1))  # yaw frames keep norms
    err = np.linalg.norm(q.w_hat[-1] - limit, axis=1)
    # Within 15 % of the limit for each follower (the wrong sign would be 200 % away). Not closer at 40 s
    # because of the FTISS tail, not the vehicle: the kinematic model is 10 % away too (measured 11-12 %
    # quadrotor, 10-11 % kinematic), and the two estimates agree to 2 cm/s (measured 0.7-0.8 cm/s).
    assert np.all(err < 0.15 * np.linalg.norm(limit, axis=1))
    assert np.linalg.norm(q.w_hat[-1] - k.w_hat[-1], axis=1).max() < 0.02
    # at the end the command cancels the disturbance: world command Q u ~ -w, followers nearly at rest
    r = quat_to_matrix(q.local_frames[s.formation.followers])
    v_cmd = np.einsum("kij,kj->ki", r, q.u[-1])
    assert np.linalg.norm(v_cmd + w, axis=1).max() < 0.06  # measured 3.5 cm/s
    assert norm(q)[q.t >= 35].max() < 0.06


def test_without_the_estimate_the_biased_flight_ends_far_off(paper_dir):
    s_ke = fig3(paper_dir, disturbance=BIAS, quadrotor={"floor": -2.0})
    s0 = fig3(paper_dir, control=dict(CF_GAINS, ke=0.0), disturbance=BIAS, quadrotor={"floor": -2.0})
    q_ke = simulate_quadrotor(s_ke, progress=False)
    q0, k0 = both(s0)
    # measured 24.3 against 0.041: far beyond any threshold one might argue about
    assert norm(q0)[-1] > 20 * norm(q_ke)[q_ke.t >= 35].max()
    # and it is the paper's ke = 0 equilibrium kp sig(s)^alpha = Q^T w, the same in both models
    assert norm(q0)[-1] == pytest.approx(norm(k0)[-1], rel=0.1)
    assert np.all(q0.w_hat == 0)


def test_constant_wind_is_a_disturbance_the_estimate_learns_when_the_onboard_integral_is_off(paper_dir):
    """Velocity integral off: a follower at rest in wind w must command the tilt that balances the drag,
    mg tan(theta) = D |w|, i.e. v_cmd = -theta_deg / Kp_vel (w/|w|) (docs/sitl.md's closed form). At the
    formation the command is -w_hat (s = 0), so w_hat -> Q_i^T theta_deg / Kp_vel (w/|w|)."""
    from sitl.config import Airframe, PidGains

    af, g = Airframe.load("crazyflie21"), PidGains.load("crazyflie21_pid")
    wind = np.array([2.0, 0.0, 0.0])
    theta_deg = math.degrees(math.atan(af.hover_drag()[0] * 2.0 / (af.mass * af.gravity)))
    v_eq = theta_deg / g.vel_kp[0] * wind / 2.0  # 0.104 m/s
    s = fig3(paper_dir, quadrotor={"floor": -2.0, "velocity_integral": {"xy": False}, "wind": {"mean": wind.tolist()}})
    q = simulate_quadrotor(s, progress=False)
    r = quat_to_matrix(q.local_frames[s.formation.followers])
    limit = np.einsum("kji,j->ki", r, v_eq)
    assert np.linalg.norm(limit, axis=1) == pytest.approx([0.1037] * 2, abs=1e-3)
    # 15 % of the limit (measured 3-4 %): the wind path, drag and tilt are all in the loop
    assert np.linalg.norm(q.w_hat[-1] - limit, axis=1).max() < 0.15 * 0.1037
    # with the firmware's velocity integral on, the vehicle itself rejects most of the constant wind
    s_on = fig3(paper_dir, quadrotor={"floor": -2.0, "wind": {"mean": wind.tolist()}})
    q_on = simulate_quadrotor(s_on, progress=False)
    assert np.linalg.norm(q_on.w_hat[-1], axis=1).max() < 0.5 * 0.1037


def test_2d_experiment_holds_altitude_and_the_leaders_fly_their_plan(paper_dir):
    """The paper's Crazyflie experiment (kp 0.2, h_c 0.15 m, leaders turning at 9 s and 19 s)."""
    s = load_scenario(paper_dir / "experiment_triangle_2d.yaml")
    s.simulation = parse_simulation(Ctx("t"), dict(s.raw["simulation"], model="quadrotor"), s.formation)
    q = simulate_quadrotor(s, progress=False)
    lead = s.formation.leaders
    plan = np.array([s.simulation.initial[lead] + leader_displacement(s, t) for t in q.t])
    # leaders: the daemon's PI on the plan plus feed-forward (swarm.flight.setpoints.track); at each turn the
    # velocity loop needs ~0.3 s, so the lag is about 0.3 s x 0.05 m/s = 1.5 cm (measured 1.6 cm max); 3 cm allowed
    assert np.linalg.norm(q.positions[:, lead] - plan, axis=2).max() < 0.03
    # altitude: the law has no z in 2D; the altitude loop holds every vehicle's start (measured 5 mm)
    assert np.abs(q.positions[:, :, 2] - s.simulation.initial[:, 2]).max() < 0.02
    assert np.all(q.u[:, :, 2] == 0)
    # the follower converges while the leaders move: after 25 s its error stays in a band of 1-8 % of the
    # initial error (alpha < 1 on a lagging velocity loop leaves a limit cycle: issue 15; measured max 7.7 %
    # with the leaders on the P loop and 7.8 % on the daemon's PI), so the whole last 5 s below 10 %
    tail = q.t >= q.t[-1] - 5.0
    assert norm(q)[tail].max() < 0.10 * norm(q)[0]
    assert (q.t[1] - q.t[0]) == pytest.approx(0.01)  # sample_dt 0.01 at 100 Hz


def test_control_at_120_hz_uses_the_jittered_intervals(paper_dir):
    """1 kHz physics has no whole number of steps per 1/120 s: control instants fall on 8 or 9 ms."""
    s = fig3(paper_dir, duration=2.0, sample_dt=0.001, quadrotor={"control_rate": 120})
    q = simulate_quadrotor(s, progress=False)
    gaps = np.round(np.diff(q.t[:-1]) * 1000).astype(int)
    assert set(gaps) == {8, 9}
    assert len(q.t) == 240 + 1 and q.t[-1] == pytest.approx(2.0)
    assert abs(np.mean(np.diff(q.t[:-1])) - 1 / 120) < 1e-4


def test_frames_are_headings_and_runs_are_reproducible(paper_dir):
    s = fig3(paper_dir, local_frames="random", duration=3.0,
             quadrotor={"wind": {"sigma": [0.3, 0.3, 0.1]}, "position_noise": 0.002, "seed": 4})
    frames = s.simulation.local_frames
    r = quat_to_matrix(frames)
    assert np.allclose(r[:, 2], [0, 0, 1]) and np.allclose(r[:, :, 2], [0, 0, 1])  # yaw only in 3D too
    assert np.allclose(frames, fig3(paper_dir, local_frames="random_yaw").simulation.local_frames)
    a, b = simulate_quadrotor(s, progress=False), simulate_quadrotor(s, progress=False)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.w_hat, b.w_hat)
    s5 = fig3(paper_dir, local_frames="random", duration=3.0,
              quadrotor={"wind": {"sigma": [0.3, 0.3, 0.1]}, "position_noise": 0.002, "seed": 5})
    assert not np.array_equal(simulate_quadrotor(s5, progress=False).positions, a.positions)
    # the vehicles fly with their frames' yaw
    from swarm.sim.quadrotor import make_bank

    bank = make_bank(s, frames)
    assert np.allclose(bank.yaw, yaw_of_quat(frames))
    # the kinematic model keeps uniform 3D frames for `random`; random_yaw is yaw only for both
    k = load_scenario(paper_dir / "fig3_tetrahedron_3d.yaml").simulation
    assert not np.allclose(quat_to_matrix(k.local_frames)[:, 2], [0, 0, 1])


def test_a_crash_is_a_flight_fault_and_one_line_from_the_cli(paper_dir, tmp_path, capsys):
    # the paper's |w| = 3.5 m/s at kp 0.1: follower 4 swings down through the floor 1 m below z = 0
    s = fig3(paper_dir, control={"kp": 0.1, "ke": 0.1, "alpha": 0.5}, disturbance={3: [2, 2, 2], 4: [2, 2, 2]},
             duration=6.0)
    with pytest.raises(FlightFault, match=r"^agent 4 hit the floor at t = 2\.\d+ s$"):
        simulate_quadrotor(s, progress=False)
    doc = yaml.safe_load((paper_dir / "fig3_tetrahedron_3d.yaml").read_text())
    doc["control"] = {"kp": 0.1, "ke": 0.1, "alpha": 0.5}
    doc["simulation"].update(model="quadrotor", duration=6.0)
    p = tmp_path / "crash.yaml"
    p.write_text(yaml.safe_dump(doc))
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "(quadrotor model): crash: agent 4 hit the floor" in err[0]


def test_simulate_command_flies_the_quadrotor_model(paper_dir, tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", str(paper_dir / "fig3_tetrahedron_3d_quadrotor.yaml"), "--out", str(out),
                 "--duration", "2"]) == 0
    assert "2000 physics steps" in capsys.readouterr().out
    summary = yaml.safe_load((out / "summary.json").read_text())
    assert summary["model"] == "quadrotor" and summary["steps"] == 2000
    lines = (out / "timeseries.csv").read_text().splitlines()
    assert len(lines) == 1 + 201  # header, every 10 ms and the end
    # --model runs a kinematic file on the quadrotors, and back
    assert main(["simulate", str(paper_dir / "fig3_tetrahedron_3d_quadrotor.yaml"), "--out", str(out),
                 "--duration", "2", "--model", "kinematic"]) == 0
    assert "steps in" in capsys.readouterr().out
    assert yaml.safe_load((out / "summary.json").read_text())["model"] == "kinematic"


SIM = {
    "model": "quadrotor", "duration": 2.0, "dt": 0.001,
    "initial": {1: [-0.5, 0, 0], 2: [0.5, 0, 0], 3: [-0.1, -0.1, 0.8], 4: [-0.2, 0.9, 0.5]},
}


@pytest.mark.parametrize("change, message", [
    ({"dt": 0.0015}, r"simulation\.dt: the quadrotor model's physics step must be 1/\(k 500 Hz\)"),
    ({"dt": 0.01}, r"simulation\.dt: the quadrotor model's physics step"),
    ({"quadrotor": {"control_rate": 0}}, r"simulation\.quadrotor\.control_rate: must be > 0"),
    ({"quadrotor": {"control_rate": 2000}}, r"simulation\.quadrotor\.control_rate: 2000 Hz is faster than the physics"),
    ({"quadrotor": {"floor": 0.0}}, r"simulation\.initial\.1: starts at z = 0 m, not above the floor"),
    ({"quadrotor": {"floor": "low"}}, r"simulation\.quadrotor\.floor: expected a number"),
    ({"quadrotor": {"settle_time": -1}}, r"simulation\.quadrotor\.settle_time: must be >= 0"),
    ({"quadrotor": {"airframe": "crazyflie99"}},
     r"simulation\.quadrotor\.airframe: no airframe/controller file 'crazyflie99'"),
    ({"quadrotor": {"gains": 3}}, r"simulation\.quadrotor\.gains: expected a name in sitl/airframes/ or a YAML path"),
    ({"quadrotor": {"velocity_integral": "yes"}}, r"simulation\.quadrotor\.velocity_integral: expected true, false or"),
    ({"quadrotor": {"velocity_integral": {"x": True}}},
     r"simulation\.quadrotor\.velocity_integral: unknown key\(s\) x"),
    ({"quadrotor": {"velocity_integral": {"z": 1}}},
     r"simulation\.quadrotor\.velocity_integral\.z: expected true or false"),
    ({"quadrotor": {"leader_kp": -2}}, r"simulation\.quadrotor\.leader_kp: must be > 0"),
    ({"quadrotor": {"altitude_kp": 0}}, r"simulation\.quadrotor\.altitude_kp: must be > 0"),
    ({"quadrotor": {"position_noise": -0.1}}, r"simulation\.quadrotor\.position_noise: must be >= 0"),
    ({"quadrotor": {"seed": -1}}, r"simulation\.quadrotor\.seed: expected a non-negative integer"),
    ({"quadrotor": {"rate": 100}}, r"simulation\.quadrotor: unknown key\(s\) rate \(allowed: airframe, altitude_kp"),
    ({"quadrotor": {"wind": {"mean": [1, 0]}}}, r"simulation\.quadrotor\.wind\.mean: expected a list of 3 numbers"),
    ({"quadrotor": {"wind": {"sigma": [0.1, -0.1, 0]}}},
     r"simulation\.quadrotor\.wind\.sigma: standard deviations must be >= 0"),
    ({"quadrotor": {"wind": {"length_scales": [1, 0, 1]}}},
     r"simulation\.quadrotor\.wind\.length_scales: Dryden length scales must be > 0"),
    ({"quadrotor": {"wind": {"airspeed_floor": 0}}}, r"simulation\.quadrotor\.wind\.airspeed_floor: must be > 0"),
    ({"quadrotor": {"wind": {"per_vehicle": "no"}}},
     r"simulation\.quadrotor\.wind\.per_vehicle: expected true or false"),
    ({"quadrotor": {"wind": {"gusts": [{"t0": 1, "duration": 0, "amplitude": [1, 0, 0]}]}}},
     r"simulation\.quadrotor\.wind\.gusts\[0\]\.duration: must be > 0"),
    ({"quadrotor": {"wind": {"gusts": [{"t0": 1, "duration": 1, "amplitude": [1, 0, 0], "agents": [7]}]}}},
     r"simulation\.quadrotor\.wind\.gusts\[0\]\.agents\[0\]: unknown agent 7"),
    ({"quadrotor": {"wind": {"gusts": [{"t0": 1, "duration": 1, "amplitude": [1, 0, 0], "shape": "step"}]}}},
     r"simulation\.quadrotor\.wind\.gusts\[0\]\.shape: must be pulse or ramp"),
    ({"quadrotor": {"wind": {"gust": []}}}, r"simulation\.quadrotor\.wind: unknown key\(s\) gust"),
    ({"local_frames": {3: [0.9238795, 0.3826834, 0, 0], 4: [1, 0, 0, 0]}},
     r"simulation\.local_frames\.3: the quadrotor model's local frames are the vehicles' headings"),
    ({"model": "sitl"}, r"simulation\.model: unknown model 'sitl' \(known: kinematic, quadrotor\)"),
])
def test_quadrotor_config_errors_are_one_line_exit_2(paper_dir, tmp_path, capsys, change, message):
    doc = yaml.safe_load((paper_dir / "fig3_tetrahedron_3d.yaml").read_text())
    doc["simulation"] = dict(SIM, **change)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"bad\.yaml: " + message):
        load_scenario(p)
    assert main(["simulate", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swarm simulate: error: ") and "bad.yaml: simulation" in err[0]


def test_quadrotor_keys_are_checked_but_unused_by_the_kinematic_model(paper_dir, tmp_path):
    doc = yaml.safe_load((paper_dir / "fig3_tetrahedron_3d_quadrotor.yaml").read_text())
    doc["simulation"]["model"] = "kinematic"
    p = tmp_path / "k.yaml"
    p.write_text(yaml.safe_dump(doc))
    s = load_scenario(p)
    assert s.simulation.quadrotor.wind is not None and s.simulation.quadrotor.floor == -2.0
    doc["simulation"]["quadrotor"]["wind"]["sigma"] = [-1, 0, 0]
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises(ConfigError, match=r"wind\.sigma: standard deviations must be >= 0"):
        load_scenario(p)
