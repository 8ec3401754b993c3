"""The quadrotor model: the ground-station law flying the SITL's Crazyflies, in-process, no sockets.

Each agent is a :class:`sitl.vehicles.VehicleBank` vehicle (6-DoF physics, Crazyflie PID cascade,
wind, an onboard estimator) stepped at the physics rate 1/dt. The ground station runs at
``simulation.quadrotor.control_rate`` through the same data path as the kinematic model and the
flight daemon, :class:`swarm.core.controller.FormationController`, on the vehicles' true positions (plus
optional measurement noise):

- followers: the law's command ^i u_i (local frame) is rotated into the world with Q_i and sent as a
  velocity setpoint, yaw held at Q_i's yaw (the local frame is the vehicle's heading frame, so Q_i
  must be a rotation about z). In 2D the law has no vertical component; a P loop holds each
  follower's starting altitude instead.
- leaders: the flight daemon's own PI tracker (swarm.flight.setpoints.track, the leader branch of its
  formation kernel): velocity setpoint v*(t) + g e + g^2/2 I with e = p_plan(t) - p, g =
  ``quadrotor.leader_kp`` (the daemon's ``flight.leader_gain``), the planned trajectory
  p_plan(t) = p(0) + int_0^t v* closed on the measured position (a leader flown open loop in wind
  would drift); the integral I grows only within INTEG_RADIUS of the plan, clamped to
  +-0.5 m s (the daemon's anti-windup). No speed limits: a scenario has no `limits` section.
- the paper's constant disturbance w_i is the onboard velocity-estimate bias -w_i (the vehicle flies
  v_cmd - bias = v_cmd + w_i, eq. 17's form); wind, if configured, comes on top.

Start: the vehicles are put at ``simulation.initial`` (shifted so that the floor is at
``quadrotor.floor`` in scenario coordinates), armed in position hold with their yaw, and held for
``settle_time`` s so the onboard integrators carry the hover thrust; then they are put back exactly
on their initial positions (attitude, velocity and controller state kept), the biases are switched
on, and t = 0. Gusts' t0 are in scenario time.

Faults: a vehicle that touches the floor, tilts past 60 deg or leaves the finite numbers raises
:class:`FlightFault`; degenerate sensing raises :class:`swarm.errors.GeometryFault` as elsewhere.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time

import numpy as np

from swarm.config.scenario import Scenario
from swarm.config.simulation import sitl_params
from swarm.core.controller import FormationController
from swarm.core.formation import f_of_positions
from swarm.sim.kinematic import SimResult
from swarm.core.rotations import quat_to_matrix, yaw_of_quat
from swarm.flight.setpoints import INTEG_RADIUS, track

#: A vehicle tilted further than this (deg) has lost control (the PID cascade limits it to 20 deg).
MAX_TILT_DEG = 60.0


class FlightFault(RuntimeError):
    """A simulated vehicle crashed (hit the floor, flipped, or its state went non-finite)."""


def leader_displacement(scenario: Scenario, t: float) -> np.ndarray:
    """int_0^t v*(tau) dtau (3,): the leaders' planned displacement at time t (piecewise linear)."""
    d = np.zeros(3)
    segs = scenario.leaders_motion
    for k, seg in enumerate(segs):
        t_end = segs[k + 1].t_from if k + 1 < len(segs) else math.inf
        span = min(t, t_end) - seg.t_from
        if span > 0:
            d += span * np.asarray(seg.velocity, dtype=float)
    return d


def make_bank(scenario: Scenario, local_frames: np.ndarray):
    """The VehicleBank of a scenario's quadrotor model, at the initial positions (bank frame), disarmed."""
    from sitl.vehicles import VehicleBank

    sim = scenario.simulation
    qc = sim.quadrotor
    gains = sitl_params("gains", qc.gains).replace(
        velocity_integral_xy=qc.velocity_integral_xy, velocity_integral_z=qc.velocity_integral_z
    )
    wind = qc.wind
    if wind is not None and wind.gusts:  # gust onsets are in scenario time; the bank's clock starts at -settle
        wind = dataclasses.replace(
            wind, gusts=tuple(dataclasses.replace(g, t0=g.t0 + qc.settle_time) for g in wind.gusts)
        )
    offset = np.array([0.0, 0.0, qc.floor])
    return VehicleBank(
        scenario.formation.n,
        airframe=sitl_params("airframe", qc.airframe),
        gains=gains,
        wind=wind if wind is not None else None,
        physics_rate_hz=1.0 / sim.dt,
        initial_positions=sim.initial - offset,
        initial_yaw=yaw_of_quat(local_frames),
        seed=qc.seed,
    )


def simulate_quadrotor(
    scenario: Scenario,
    duration: float | None = None,
    local_frames: np.ndarray | None = None,
    progress: bool | None = None,
) -> SimResult:
    """Fly ``scenario`` on simulated Crazyflies; sample every ``sample_dt`` (whole control periods) and at the end.

    ``steps`` in the result counts physics steps after the settling phase.
    """
    sim = scenario.simulation
    if sim is None:
        raise ValueError("scenario has no simulation section")
    f = scenario.formation
    qc = sim.quadrotor
    duration = sim.duration if duration is None else float(duration)
    frames = sim.local_frames if local_frames is None else np.asarray(local_frames, dtype=float)
    r_all = quat_to_matrix(frames)
    if np.abs(r_all[:, 2, :2]).max() + np.abs(r_all[:, :2, 2]).max() > 1e-9:
        raise ValueError("the quadrotor model needs yaw-only local frames (rotations about z)")
    fol, lead = f.followers, f.leaders
    r_f = np.ascontiguousarray(r_all[fol])  # (n_f, 3, 3) local -> world
    yaw = yaw_of_quat(frames)  # each vehicle holds its frame's yaw (leaders: identity, 0)
    ctrl = FormationController(f, scenario.control, frames)
    d = f.dimension
    offset = np.array([0.0, 0.0, qc.floor])  # scenario = bank + offset

    bank = make_bank(scenario, frames)
    bank.arm(hold_current=True)
    bank.run_for(qc.settle_time)
    p0_bank = sim.initial - offset
    bank.pos[:] = p0_bank  # back on the start exactly; attitude, velocity and the trimmed controllers kept
    bank.set_velocity_bias(fol, -sim.disturbance[fol])  # the vehicle flies v_cmd - bias = v_cmd + w
    k0 = bank.k
    dt_phys = bank.dt
    rng = np.random.default_rng([qc.seed, 1]) if qc.position_noise > 0 else None

    rate = qc.control_rate
    n_ctrl = max(1, int(math.ceil(duration * rate - 1e-9)))  # control instants c / rate, c < n_ctrl
    total_steps = int(round(duration / dt_phys))
    every = max(1, int(round(sim.sample_dt * rate)))
    n_samples = (n_ctrl - 1) // every + 2
    ts = np.empty(n_samples)
    ps = np.empty((n_samples, f.n, 3))
    errs = np.empty((n_samples, f.m))
    whs = np.empty((n_samples, len(fol), 3))
    us = np.empty_like(whs)
    f_star = f.f_star
    z_ref_f = sim.initial[fol, 2]
    p0_lead = sim.initial[lead]
    cos_max_tilt = math.cos(math.radians(MAX_TILT_DEG))
    show = sys.stderr.isatty() if progress is None else progress
    t_wall0 = time.perf_counter()
    last_print = t_wall0
    row = 0

    def record(t: float, p: np.ndarray, u: np.ndarray) -> None:
        nonlocal row
        ts[row] = t
        ps[row] = p
        errs[row] = f_of_positions(p[:, :d], f.edges, f.rho) - f_star
        whs[row] = ctrl.w_hat
        us[row] = u
        row += 1

    def check(t: float) -> None:
        # crash checks, vectorised: floor contact, tilt (body z's world z component), finiteness
        z_axis_up = 1.0 - 2.0 * (bank.quat[:, 1] ** 2 + bank.quat[:, 2] ** 2)
        bad = (bank.pos[:, 2] <= 0.0) | (z_axis_up < cos_max_tilt) | ~np.isfinite(bank.pos).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            a = f.ids[i]
            if not np.isfinite(bank.pos[i]).all():
                raise FlightFault(f"agent {a}: non-finite state at t = {t:.3f} s")
            if bank.pos[i, 2] <= 0.0:
                raise FlightFault(f"agent {a} hit the floor at t = {t:.3f} s")
            tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(z_axis_up[i])))))
            raise FlightFault(f"agent {a} tilted {tilt:.0f} deg (> {MAX_TILT_DEG:.0f}) at t = {t:.3f} s: lost control")

    v_cmd = np.zeros((f.n, 3))
    integ = np.zeros((len(lead), 3))  # the leaders' PI integrals (zero at t = 0, as the daemon's formation phase)
    t_prev = 0.0
    for c in range(n_ctrl):
        t = (bank.k - k0) * dt_phys
        p_true = bank.pos + offset
        p_meas = p_true if rng is None else p_true + rng.normal(scale=qc.position_noise, size=p_true.shape)
        dt_law = t - t_prev
        u = ctrl.step(p_meas, dt_law)  # local frames; dt since the previous measurement
        t_prev = t
        if c % every == 0:
            record(t, p_true, u)
        v_cmd[fol] = np.einsum("kij,kj->ki", r_f, u)  # local -> world
        if d == 2:
            v_cmd[fol, 2] = qc.altitude_kp * (z_ref_f - p_meas[fol, 2])
        p_plan = p0_lead + leader_displacement(scenario, t)
        v_plan = np.asarray(scenario.leader_velocity(t), dtype=float)
        step = min(dt_law, 0.1)  # the daemon's integration step
        for r, k in enumerate(lead):
            v_cmd[k] = track(p_plan[r], p_meas[k], v_plan, integ[r], qc.leader_kp, step, INTEG_RADIUS,
                             math.inf, math.inf)
        bank.set_velocity_target(None, v_cmd, yaw=yaw)  # one call for the whole swarm
        t_next = min((c + 1) / rate, duration)
        bank.step(max(0, min(total_steps, int(round(t_next / dt_phys))) - (bank.k - k0)))
        check((bank.k - k0) * dt_phys)
        if show and time.perf_counter() - last_print > 1.0:
            last_print = time.perf_counter()
            print(f"\r  flying {scenario.name}: {100 * (c + 1) / n_ctrl:5.1f} %", end="", file=sys.stderr)
    t = (bank.k - k0) * dt_phys
    p_true = bank.pos + offset
    p_meas = p_true if rng is None else p_true + rng.normal(scale=qc.position_noise, size=p_true.shape)
    u = ctrl.step(p_meas, t - t_prev)  # command at the final state
    record(t, p_true, u)
    if show:
        print(f"\r  flying {scenario.name}: 100.0 %", file=sys.stderr)
    wall = time.perf_counter() - t_wall0
    return SimResult(
        t=ts[:row], positions=ps[:row], errors=errs[:row], w_hat=whs[:row], u=us[:row], steps=bank.k - k0,
        wall_time_s=wall, local_frames=frames,
    )
