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


# ---------------------------------------------------------------- the kernel against a reference
import math  # noqa: E402

from swarm.mocap import health as health_mod  # noqa: E402


class RefHealth:
    """Independent plain-Python, per-body restatement of the rules in swarm/mocap/health.py's
    docstring (no numpy in the decisions): what the compiled kernel must reproduce exactly."""

    def __init__(self, n: int, max_speed: float, quat_tol: float, rate_window: float,
                 relock_frames: int | None, capacity: int) -> None:
        self.max_speed, self.quat_tol, self.rate_window = max_speed, quat_tol, rate_window
        self.relock, self.capacity = relock_frames, capacity
        self.last = [None] * n  # (position tuple, t) of the last accepted pose
        self.cand = [None] * n  # (position tuple, t) of the last relock candidate
        self.cand_n = [0] * n
        self.times = [[] for _ in range(n)]  # every accepted t, in order
        self.counts = {k: [0] * n for k in ("accepted", "lost", "rejected_speed", "rejected_nan", "rejected_quat")}
        self.relocked = 0  # too-fast poses accepted as the relock_frames-th agreeing candidate

    @staticmethod
    def speed(t: float, p: tuple, ref) -> float:
        if ref is None:
            return 0.0  # no reference yet: anything goes
        ref_p, ref_t = ref
        d = [p[k] - ref_p[k] for k in range(3)]
        dist = math.sqrt((d[0] * d[0] + d[1] * d[1]) + d[2] * d[2])
        if t - ref_t > 0:
            return dist / (t - ref_t)
        return math.inf if dist > 0 else 0.0  # same or earlier time: any move is infinitely fast

    def body(self, i: int, t: float, p: tuple, q: tuple, valid: bool) -> bool:
        c = self.counts
        if not valid:
            c["lost"][i] += 1
            return False
        if not all(math.isfinite(x) for x in p + q):
            c["rejected_nan"][i] += 1
            return False
        norm = math.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])
        if abs(norm - 1.0) > self.quat_tol:
            c["rejected_quat"][i] += 1
            return False
        if self.speed(t, p, self.last[i]) > self.max_speed:
            if self.relock is None:
                c["rejected_speed"][i] += 1
                return False
            agrees = self.cand_n[i] > 0 and self.speed(t, p, self.cand[i]) <= self.max_speed
            self.cand_n[i] = self.cand_n[i] + 1 if agrees else 1
            self.cand[i] = (p, t)
            if self.cand_n[i] < self.relock:
                c["rejected_speed"][i] += 1
                return False
            self.relocked += 1
        self.last[i] = (p, t)
        self.cand_n[i] = 0
        self.times[i].append(t)
        c["accepted"][i] += 1
        return True

    def frame(self, t: float, p: np.ndarray, q: np.ndarray, v: np.ndarray) -> list[bool]:
        return [self.body(i, float(t), tuple(map(float, p[i])), tuple(map(float, q[i])), bool(v[i]))
                for i in range(len(v))]

    def ages(self, now: float) -> list[float]:
        return [math.inf if last is None else now - last[1] for last in self.last]

    def rates(self, now: float) -> list[float]:
        # the monitor keeps the last `capacity` accepted times only
        return [sum(1 for s in ts[-self.capacity:] if now - self.rate_window < s <= now) / self.rate_window
                for ts in self.times]


def random_stream(n: int, frames: int, seed: int, max_speed: float):
    """(t, positions, quaternions, valid) frames for n bodies: smooth motion (some bodies at rest,
    some flying faster than max_speed now and then), occlusion runs, NaN/inf in rows marked valid,
    quaternion norms off by about the tolerance, one-frame ghosts, lasting jumps (to re-lock on),
    repeated, backwards and gapped timestamps; lost rows hold garbage or NaN."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-3, 3, (n, 3))
    vel = rng.normal(0, 1, (n, 3))
    still = rng.random(n) < 0.2
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    occluded = np.zeros(n, dtype=int)
    t = 0.0
    for _ in range(frames):
        r = rng.random()
        if r < 0.03:
            pass  # repeated timestamp
        elif r < 0.05:
            t -= rng.integers(1, 5) * DT  # backwards
        elif r < 0.06:
            t += rng.uniform(0.05, 0.5)  # gap
        else:
            t += DT
        kick = rng.random(n) < 0.003  # now and then a burst to ~5-8 m/s, decaying within a second
        vel += rng.normal(0, 0.5, (n, 3)) * DT + np.where(kick[:, None], rng.normal(0, 4, (n, 3)), 0.0)
        vel *= 0.995
        pos += np.where(still[:, None], 0.0, vel * DT)
        pos[rng.random(n) < 0.003] += rng.normal(0, 1.0, 3)  # lasting jump (marker re-identified)
        p, q = pos.copy(), quat.copy()
        ghost = rng.random(n) < 0.02
        p[ghost] += rng.normal(0, 0.5, (int(ghost.sum()), 3))
        k = rng.random(n)
        q[k < 0.02] *= rng.choice([1 + 1.5e-3, 1 - 1.5e-3, 1 + 5e-4, 1 - 5e-4, 1.1, 0.0])
        bad = rng.random(n) < 0.02
        for i in np.flatnonzero(bad):
            (p if rng.random() < 0.5 else q)[i, rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
        occluded = np.where(occluded > 0, occluded - 1, np.where(rng.random(n) < 0.01, rng.integers(1, 40, n), 0))
        v = (occluded == 0) & (rng.random(n) > 0.03)
        garbage = ~v & (rng.random(n) < 0.5)
        p[~v & ~garbage], q[~v & ~garbage] = np.nan, np.nan
        p[garbage] += rng.normal(0, 10, (int(garbage.sum()), 3))
        yield t, p, q, v


def presented(rng: np.random.Generator, p: np.ndarray, q: np.ndarray, v: np.ndarray):
    """The same values as check() may receive them: as made, read-only, or strided views of a stack."""
    how = rng.integers(3)
    if how == 1:
        p, q, v = p.copy(), q.copy(), v.copy()
        for a in (p, q, v):
            a.setflags(write=False)
    elif how == 2:
        stack = np.concatenate([p, q, v[:, None]], axis=1)
        p, q, v = stack[:, :3], stack[:, 3:7], stack[:, 7] != 0
    return p, q, v


@pytest.mark.parametrize("relock_frames, capacity, seed", [(None, 1024, 1), (3, 64, 2), (30, 200, 3), (1, 16, 4)])
def test_kernel_matches_a_plain_python_reference_frame_by_frame(relock_frames, capacity, seed):
    n, frames, max_speed = 30, 4000, 5.0
    h = MocapHealth([f"b{i}" for i in range(n)], max_speed=max_speed, quat_tol=1e-3, rate_window=0.5,
                    relock_frames=relock_frames, rate_capacity=capacity)
    ref = RefHealth(n, max_speed, 1e-3, 0.5, relock_frames, capacity)
    rng = np.random.default_rng(100 + seed)
    for k, (t, p, q, v) in enumerate(random_stream(n, frames, seed, max_speed)):
        want = ref.frame(t, p, q, v)
        got = h.check(t, *presented(rng, p, q, v))
        assert got is h.last_mask
        assert got.tolist() == want, f"frame {k}"
        for name, counts in ref.counts.items():
            assert getattr(h, name).tolist() == counts, f"{name} at frame {k}"
        now = t + rng.choice([0.0, 1e-9, 0.3, -0.1])
        assert h.ages(now).tolist() == ref.ages(now), f"ages at frame {k}"
        if k % 7 == 0:
            assert h.rates(now).tolist() == ref.rates(now), f"rates at frame {k}"
    s = h.status(t)
    assert [s[f"b{i}"].accepted for i in range(n)] == ref.counts["accepted"]
    # the stream did exercise every rule (relock_frames=1 accepts every too-fast pose at once)
    seen = {name: sum(counts) for name, counts in ref.counts.items()} | {"relocked": ref.relocked}
    assert min(seen["lost"], seen["rejected_nan"], seen["rejected_quat"]) > 100, seen
    assert (seen["rejected_speed"] > 100) == (relock_frames != 1), seen
    assert (seen["relocked"] > 20) == (relock_frames is not None), seen


def test_kernel_compiled_once_in_the_constructor():
    MocapHealth(["a"])
    compiled = len(health_mod._check_frame.signatures)
    assert compiled >= 1
    h = MocapHealth([f"b{i}" for i in range(5)], relock_frames=None)
    p = np.zeros((7, 7)).take(np.arange(5), axis=0)[:, :3].copy()  # as PoseFrame.arrays makes them
    h.check(np.float64(0.5), p, np.tile(ID, (5, 1)), np.ones(5, dtype=bool))
    h.check(1, p.tolist(), np.tile(ID, (5, 1)).astype(np.float32), np.ones(5, dtype=int))  # converted
    ro = p.copy()
    ro.setflags(write=False)
    h.check(2.0, ro, np.tile(ID, (5, 1))[:, :], np.ones(5, dtype=bool)[::1])
    assert len(health_mod._check_frame.signatures) == compiled  # nothing compiled on a frame


def test_check_returns_the_monitors_own_mask_and_rejects_wrong_shapes():
    h = MocapHealth(["a", "b"])
    p, q = np.zeros((2, 3)), np.tile(ID, (2, 1))
    first = h.check(0.0, p, q, np.array([True, False]))
    assert first.tolist() == [True, False]
    kept = first.copy()
    second = h.check(DT, p, q, np.array([False, True]))
    assert second is first and second.tolist() == [False, True] and kept.tolist() == [True, False]
    with pytest.raises(ValueError):
        h.check(2 * DT, np.zeros((3, 3)), q, np.ones(2, dtype=bool))
    with pytest.raises(ValueError):
        h.check(2 * DT, p, q, np.ones(3, dtype=bool))
    with pytest.raises(ValueError):
        MocapHealth(["a"], rate_capacity=0)


def test_parameters_set_after_construction_take_effect():
    h = MocapHealth(["a"], max_speed=5.0, relock_frames=None)
    p, q, v = np.zeros((1, 3)), ID[None, :].copy(), np.ones(1, dtype=bool)
    h.check(0.0, p, q, v)
    assert not h.check(DT, p + 1.0, q, v)[0]  # 120 m/s
    h.max_speed = 200.0
    assert h.check(2 * DT, p + 1.0, q, v)[0]
    h.quat_tol = 1e-6
    assert not h.check(3 * DT, p + 1.0, q * 1.0001, v)[0]
    h.max_speed, h.relock_frames = 5.0, 2
    assert (h.max_speed, h.relock_frames) == (5.0, 2)
    assert [bool(h.check((4 + k) * DT, p, q, v)[0]) for k in range(2)] == [False, True]  # re-locked
    h.relock_frames = None
    assert h.relock_frames is None
    with pytest.raises(ValueError):
        h.max_speed = 0.0
    with pytest.raises(ValueError):
        h.relock_frames = 0


def test_speed_and_quaternion_norm_to_the_bit_of_numpys():
    """With the limit set to exactly the step's speed (or the norm's error) as numpy computes it,
    the pose passes; one ulp lower, it is rejected: the kernel's sums are numpy's, bit for bit."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        p1, p2 = rng.normal(0, 2, (1, 3)), rng.normal(0, 2, (1, 3))
        dt = rng.uniform(1e-3, 0.1)
        speed = float(np.linalg.norm(p2 - p1, axis=1)[0] / dt)  # as the numpy version did
        for limit, accepted in ((speed, True), (np.nextafter(speed, 0.0), False)):
            h = MocapHealth(["a"], max_speed=limit, relock_frames=None)
            h.check(0.0, p1, ID[None, :].copy(), np.ones(1, dtype=bool))
            assert h.check(dt, p2, ID[None, :].copy(), np.ones(1, dtype=bool))[0] == accepted
        q = rng.normal(0, 1, (1, 4))
        q *= rng.uniform(0.99, 1.01) / np.linalg.norm(q)
        err = float(np.abs(np.linalg.norm(q, axis=1) - 1.0)[0])
        for tol, accepted in ((err, True), (np.nextafter(err, 0.0), False)):
            h = MocapHealth(["a"], quat_tol=tol)
            assert h.check(0.0, p1, q, np.ones(1, dtype=bool))[0] == accepted
