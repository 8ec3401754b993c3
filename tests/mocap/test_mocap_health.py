"""MocapHealth on synthetic frames with known motion."""

from __future__ import annotations


import numpy as np
import pytest

from swarm.mocap.health import MocapHealth
from swarm.mocap.source import BodyPose, PoseFrame
from swarm.mocap.synthetic import SyntheticSource

DT = 1.0 / 120.0
ID = np.array([1.0, 0.0, 0.0, 0.0])


def line_source(n: int, speed: float, jump_at: int | None = None, jump: float = 1.0, lost=()) -> SyntheticSource:
    """Body 'a' moving along x at `speed` m/s, optionally jumping by `jump` m at frame `jump_at`
    (for that one frame); body 'b' hovering at (0, 1, 1)."""
    t = np.arange(n) * DT
    pa = np.stack([speed * t, np.zeros(n), np.ones(n)], axis=1)
    if jump_at is not None:
        pa[jump_at, 0] += jump
    pb = np.tile([0.0, 1.0, 1.0], (n, 1))
    valid_a = np.ones(n, dtype=bool)
    valid_a[list(lost)] = False
    return SyntheticSource.from_arrays(t, {"a": pa, "b": pb}, valid={"a": valid_a})


def run(health: MocapHealth, source) -> list[PoseFrame]:
    return [health.update(f) for f in source]


def test_one_metre_jump_in_one_frame_is_rejected_normal_motion_accepted():
    h = MocapHealth(["a", "b"], max_speed=5.0)
    out = run(h, line_source(60, speed=2.0, jump_at=30))
    assert not out[30].bodies["a"].valid and np.isnan(out[30].bodies["a"].position).all()
    assert all(f.bodies["a"].valid for k, f in enumerate(out) if k != 30)
    assert all(f.bodies["b"].valid for f in out)
    s = h.status(out[-1].t)
    assert s["a"].rejected_speed == 1 and s["a"].accepted == 59 and s["a"].rejected == 1
    assert s["b"].rejected == 0 and s["b"].accepted == 60
    # the accepted pose after the ghost is compared with the last good one, not the ghost
    assert np.allclose(out[31].bodies["a"].position, [2.0 * 31 * DT, 0.0, 1.0])


def test_speed_just_under_and_over_the_limit():
    # 4.9 m/s accepted every frame, 5.2 m/s sustained rejected (relock disabled)
    h = MocapHealth(["a", "b"], max_speed=5.0, relock_frames=None)
    run(h, line_source(20, speed=4.9))
    assert h.status(19 * DT)["a"].rejected_speed == 0
    h = MocapHealth(["a", "b"], max_speed=5.0, relock_frames=None)
    run(h, line_source(20, speed=5.2))
    assert h.status(19 * DT)["a"].rejected_speed == 19  # all but the first pose


def test_nan_and_non_unit_quaternion_rejected():
    h = MocapHealth(["a"], max_speed=5.0, quat_tol=1e-3)
    good = BodyPose("a", np.array([0.0, 0.0, 1.0]), ID.copy())
    nan_pos = BodyPose("a", np.array([np.nan, 0.0, 1.0]), ID.copy())  # claims valid
    long_q = BodyPose("a", np.array([0.0, 0.0, 1.0]), np.array([1.01, 0.0, 0.0, 0.0]))
    nearly = BodyPose("a", np.array([0.0, 0.0, 1.0]), np.array([1.0005, 0.0, 0.0, 0.0]))
    nan_q = BodyPose("a", np.array([0.0, 0.0, 1.0]), np.array([np.nan, 0, 0, 0]))
    frames = [PoseFrame(k * DT, {"a": p}) for k, p in enumerate([good, nan_pos, long_q, nearly, nan_q, good])]
    out = run(h, frames)
    assert [f.bodies["a"].valid for f in out] == [True, False, False, True, False, True]
    s = h.status(5 * DT)
    assert (s["a"].rejected_nan, s["a"].rejected_quat, s["a"].rejected_speed) == (2, 1, 0)


def test_age_grows_while_lost_and_resets_on_return():
    h = MocapHealth(["a", "b"], max_speed=5.0)
    src = line_source(120, speed=1.0, lost=range(40, 100))
    ages = []
    for f in src:
        h.update(f)
        ages.append(h.status(f.t)["a"].age)
    ages = np.array(ages)
    assert np.allclose(ages[:40], 0.0)
    assert np.allclose(ages[40:100], (np.arange(40, 100) - 39) * DT)  # grows by one frame each frame
    assert np.allclose(ages[100:], 0.0)
    assert h.status(119 * DT)["a"].lost == 60
    # never seen: infinite age, zero rate
    h2 = MocapHealth(["ghost"], max_speed=5.0)
    assert h2.status(3.0)["ghost"].age == np.inf and h2.status(3.0)["ghost"].rate == 0.0


def test_measured_rate():
    h = MocapHealth(["a", "b"], max_speed=5.0, rate_window=1.0)
    src = line_source(240, speed=1.0, lost=range(120, 240, 2))  # second half: every other frame
    for f in src:
        h.update(f)
    now = 239 * DT + 1e-9
    s = h.status(now)
    assert s["b"].rate == pytest.approx(120.0, abs=1.0)
    assert s["a"].rate == pytest.approx(60.0, abs=1.0)
    assert h.status(now + 2.0)["b"].rate == 0.0  # nothing in the last second


def test_relock_on_a_consistent_new_track():
    # the body really moved 1 m (e.g. re-identified): after relock_frames consistent poses it is accepted
    n = 40
    t = np.arange(n) * DT
    p = np.tile([0.0, 0.0, 1.0], (n, 1))
    p[10:, 0] += 1.0
    h = MocapHealth(["a"], max_speed=5.0, relock_frames=5)
    out = run(h, SyntheticSource.from_arrays(t, {"a": p}))
    valid = [f.bodies["a"].valid for f in out]
    assert valid[:10] == [True] * 10
    assert valid[10:14] == [False] * 4 and valid[14:] == [True] * (n - 14)
    assert h.status(t[-1])["a"].rejected_speed == 4


def test_vectorised_check_many_bodies_rejects_only_the_ghost():
    n = 100
    h = MocapHealth([f"cf{i}" for i in range(n)], max_speed=5.0)
    rng = np.random.default_rng(0)
    p = rng.uniform(-3, 3, (n, 3))
    q = np.tile(ID, (n, 1))
    v = np.ones(n, dtype=bool)
    h.check(0.0, p, q, v)
    p2 = p + 0.01
    p2[7] += 1.0  # one ghost
    acc = h.check(DT, p2, q, v)
    assert acc.sum() == n - 1 and not acc[7]
    # the ghost's pose is judged against the last accepted pose, not the rejected one
    p3 = p2.copy()
    p3[7] = p[7] + 0.02
    acc = h.check(2 * DT, p3, q, v)
    assert acc.all()


def test_unknown_bodies_pass_through_and_absent_body_counts_lost():
    h = MocapHealth(["a"], max_speed=5.0)
    other = BodyPose("z", np.array([50.0, 0.0, 0.0]), ID.copy())
    out = h.update(PoseFrame(0.0, {"z": other}))
    assert out.bodies["z"] is other
    assert h.status(0.0)["a"].lost == 1


from conftest import SHARED  # noqa: E402

REAL = str(SHARED / "data" / "motive" / "pathviewr_motive_1.23_3bodies.csv")


@pytest.mark.skipif(not __import__("os").path.exists(REAL), reason="real Motive export not present")
def test_real_take_genuine_motion_passes_a_limit_above_it():
    """device05 in the 1.23 take really flies at up to ~5.6 m/s (smooth, frame after frame):
    a 8 m/s gate rejects nothing in this take, a 5 m/s gate rejects exactly the steps above 5."""
    from swarm.mocap.motive_csv import MotiveCsvSource

    src = MotiveCsvSource(REAL)
    take = src.take
    v = take.valid["device05"]
    p, t = take.positions["device05"][v], take.times[v]
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
    assert 5.5 < steps.max() < 5.7
    h = MocapHealth(list(take.body_names), max_speed=8.0)
    for f in src:
        h.update(f)
    s = h.status(take.times[-1])
    assert all(b.rejected == 0 for b in s.values())
    assert (s["device02"].lost, s["device03"].lost, s["device05"].lost) == (1, 2, 186)
    assert s["device02"].accepted == 933 and s["device05"].age == 0.0
    # frames 105051..105100 are the last second of the take (frame numbers jump before): 50 Hz
    assert s["device02"].rate == pytest.approx(50.0)
    h5 = MocapHealth(["device05"], max_speed=5.0, relock_frames=None)
    for f in src:
        h5.update(f)
    assert h5.status(take.times[-1])["device05"].rejected_speed > 0
