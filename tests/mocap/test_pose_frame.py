"""PoseFrame's two representations (a dict of BodyPose, stacked arrays) agree."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.mocap.source import BodyPose, PoseFrame


def random_stack(rng: np.random.Generator, k: int, p_lost: float = 0.3):
    names = tuple(f"body{i:03d}" for i in range(k))
    pos = rng.normal(size=(k, 3))
    quat = rng.normal(size=(k, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    valid = rng.random(k) >= p_lost
    return names, pos, quat, valid


def eager_bodies(names, pos, quat, valid) -> dict[str, BodyPose]:
    nan3, nan4 = np.full(3, np.nan), np.full(4, np.nan)
    return {n: BodyPose(n, pos[i].copy(), quat[i].copy(), True) if valid[i]
            else BodyPose(n, nan3.copy(), nan4.copy(), False) for i, n in enumerate(names)}


def same_bodies(a: dict[str, BodyPose], b: dict[str, BodyPose]) -> None:
    assert list(a) == list(b)
    for name in a:
        assert a[name].name == b[name].name == name
        assert a[name].valid == b[name].valid
        np.testing.assert_array_equal(a[name].position, b[name].position)  # NaN == NaN here
        np.testing.assert_array_equal(a[name].quaternion, b[name].quaternion)


@pytest.mark.parametrize("k", [1, 4, 20, 100])
def test_arrays_in_any_order_match_bodies_and_the_dict_frame(k):
    rng = np.random.default_rng(k)
    names, pos, quat, valid = random_stack(rng, k)
    stacked = PoseFrame.from_arrays(1.5, names, pos, quat, valid, frame_number=7, received=2.0)
    plain = PoseFrame(1.5, eager_bodies(names, pos, quat, valid), frame_number=7, received=2.0)
    for trial in range(3):
        order = [names[i] for i in rng.permutation(k)]
        req = tuple(order) if trial % 2 else order  # tuples and lists alike
        for frame in (stacked, plain):
            p, q, v = frame.arrays(req)
            assert p.shape == (k, 3) and q.shape == (k, 4) and v.shape == (k,) and v.dtype == bool
            for i, name in enumerate(order):
                b = frame.bodies[name]
                assert v[i] == b.valid == valid[names.index(name)]
                np.testing.assert_array_equal(p[i], b.position)
                np.testing.assert_array_equal(q[i], b.quaternion)
                if not v[i]:
                    assert np.isnan(p[i]).all() and np.isnan(q[i]).all()
                else:
                    np.testing.assert_array_equal(p[i], pos[names.index(name)])
    assert stacked.t == 1.5 and stacked.frame_number == 7 and stacked.received == 2.0


def test_names_the_frame_does_not_carry_come_back_invalid():
    rng = np.random.default_rng(0)
    names, pos, quat, _ = random_stack(rng, 5)
    frame = PoseFrame.from_arrays(0.0, names, pos, quat, np.ones(5, dtype=bool))
    req = ("nobody", names[3], "ghost", names[0])
    p, q, v = frame.arrays(req)
    np.testing.assert_array_equal(v, [False, True, False, True])
    assert np.isnan(p[[0, 2]]).all() and np.isnan(q[[0, 2]]).all()
    np.testing.assert_array_equal(p[[1, 3]], pos[[3, 0]])
    np.testing.assert_array_equal(q[[1, 3]], quat[[3, 0]])
    # the dict representation says the same
    p2, q2, v2 = PoseFrame(0.0, dict(frame.bodies)).arrays(req)
    np.testing.assert_array_equal(v, v2)
    np.testing.assert_array_equal(p, p2)
    np.testing.assert_array_equal(q, q2)
    # an empty frame of either kind
    for empty in (PoseFrame(0.0), PoseFrame.from_arrays(0.0, (), np.zeros((0, 3)), np.zeros((0, 4)),
                                                        np.zeros(0, dtype=bool))):
        p, q, v = empty.arrays(["a", "b"])
        assert not v.any() and np.isnan(p).all() and np.isnan(q).all()
        assert empty.bodies == {}


def test_lazy_bodies_are_built_once_and_equal_eager_ones():
    rng = np.random.default_rng(1)
    names, pos, quat, valid = random_stack(rng, 20, p_lost=0.5)
    pos[~valid] = 123.0  # whatever an invalid row held, it comes out NaN
    frame = PoseFrame.from_arrays(0.25, names, pos, quat, valid)
    assert "bodies" not in frame.__dict__  # nothing built yet
    p, _, v = frame.arrays(names)
    assert "bodies" not in frame.__dict__  # arrays() does not need it
    assert np.isnan(p[~v]).all()
    bodies = frame.bodies
    assert frame.bodies is bodies  # built once
    same_bodies(bodies, eager_bodies(names, pos, quat, valid))
    assert all(type(b.valid) is bool for b in bodies.values())


def test_arrays_results_are_the_callers_and_the_frame_is_immutable():
    names, pos, quat, valid = random_stack(np.random.default_rng(2), 4, p_lost=0.0)
    frame = PoseFrame.from_arrays(0.0, names, pos, quat, valid)
    p, q, v = frame.arrays(names)
    p[:] = 0.0
    q[:] = 0.0
    v[:] = False
    p2, q2, v2 = frame.arrays(names)
    np.testing.assert_array_equal(p2, pos)
    assert v2.all()
    with pytest.raises(ValueError):
        frame.bodies[names[0]].position[0] = 1.0  # read-only views of the frame's arrays
    with pytest.raises(dataclasses.FrozenInstanceError):
        frame.t = 1.0
    with pytest.raises(AttributeError):
        frame.no_such_thing  # noqa: B018


def test_index_cache_follows_content_not_identity():
    names, pos, quat, valid = random_stack(np.random.default_rng(3), 6, p_lost=0.0)
    frame = PoseFrame.from_arrays(0.0, names, pos, quat, valid)
    for _ in range(3):  # fresh but equal tuples, and the same tuple again
        order = tuple(reversed(names))
        np.testing.assert_array_equal(frame.arrays(order)[0], pos[::-1])
    other = PoseFrame.from_arrays(0.0, tuple(reversed(names)), pos, quat, valid)
    np.testing.assert_array_equal(other.arrays(names)[0], pos[::-1])


def test_existing_constructions_keep_working():
    assert PoseFrame(0.0).bodies == {} and not PoseFrame(0.0).stacked
    b = BodyPose("a", np.zeros(3), np.array([1.0, 0, 0, 0]))
    f = PoseFrame(t=1.0, bodies={"a": b}, received=3.0)
    assert f.bodies["a"] is b and f.received == 3.0 and f.frame_number is None
    assert PoseFrame(2.0, {"a": b}, frame_number=5).frame_number == 5
    g = dataclasses.replace(f, t=2.0)
    assert g.bodies is f.bodies and g.t == 2.0
    s = PoseFrame.from_arrays(0.0, ["a"], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]), [True])
    assert s.stacked and dataclasses.replace(s, t=1.0).bodies["a"].valid


def test_shape_mistakes_are_value_errors():
    with pytest.raises(ValueError, match="2 names"):
        PoseFrame.from_arrays(0.0, ["a", "b"], np.zeros((3, 3)), np.zeros((2, 4)), np.ones(2, bool))


def test_lists_of_names_do_not_fill_the_identity_cache():
    from swarm.mocap import source

    names, pos, quat, valid = random_stack(np.random.default_rng(4), 5, p_lost=0.0)
    frame = PoseFrame.from_arrays(0.0, names, pos, quat, valid)
    source._BY_ID.clear()
    for _ in range(10):
        np.testing.assert_array_equal(frame.arrays(list(reversed(names)))[0], pos[::-1])
    assert not source._BY_ID
    order = tuple(reversed(names))
    for _ in range(10):
        frame.arrays(order)
    assert len(source._BY_ID) == 1
