"""Axes and units of mocap sources, in one place.

Inside `swarm/` the world frame is Z-up, right-handed, metres; quaternions are [w, x, y, z]
and rotate a body's own axes into the world (see :mod:`swarm.core.rotations`).

A Y-up source (OptiTrack Motive's default) is converted by the proper rotation

    M = [[1, 0,  0],
         [0, 0, -1],
         [0, 1,  0]]        (x, y, z)_yup -> (x, -z, y)_zup,  det M = +1,

which is a rotation of +90 deg about x. Its quaternion is q_c = [cos 45deg, sin 45deg, 0, 0].
Positions map as p_w = M p; orientations by conjugation q_w = q_c q q_c*, i.e.
R_w = M R M^T, so the body's own axes are re-expressed in the Z-up world as well (a body
yawed about Motive's vertical +y comes out yawed by the same angle about +z). For a unit
quaternion [w, x, y, z] the conjugation only rotates the vector part:
q_c [w, x, y, z] q_c* = [w, x, -z, y].

Lengths are scaled to metres by :data:`UNIT_SCALE`. Motive CSV quaternions are ordered
X, Y, Z, W; Euler angles are in degrees and composed by :func:`euler_to_quat`.

Every function here is pure and vectorised over leading axes; NaN (a lost pose) stays NaN.
"""

from __future__ import annotations

import numpy as np

from swarm.core.rotations import quat_conjugate, quat_from_axis_angle, quat_multiply

#: Up axes a source may have. 'z' means already in the world convention.
UP_AXES = ("y", "z")
#: Up axis assumed when a source does not say (Motive's default export axes are Y-up).
DEFAULT_UP_AXIS = "y"

#: Position map of a Y-up right-handed frame into the Z-up world: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: Quaternion [w, x, y, z] of that axis change: +90 deg about x.
Q_Y_UP_TO_Z_UP = quat_from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)

#: Metres per unit.
UNIT_SCALE = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
#: Motive's `Length Units` header values -> unit keys of :data:`UNIT_SCALE`.
_UNIT_NAMES = {
    "m": "m",
    "meter": "m",
    "meters": "m",
    "metre": "m",
    "metres": "m",
    "cm": "cm",
    "centimeter": "cm",
    "centimeters": "cm",
    "centimetre": "cm",
    "centimetres": "cm",
    "mm": "mm",
    "millimeter": "mm",
    "millimeters": "mm",
    "millimetre": "mm",
    "millimetres": "mm",
}

#: Euler orders understood by :func:`euler_to_quat`.
EULER_ORDERS = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")
#: Motive's documented Euler rotation order (OptiTrack docs, Motive 2.3 "Info pane": rotation
#: order XYZ, right-handed; pitch about X, yaw about Y, roll about Z).
DEFAULT_EULER_ORDER = "XYZ"

_AXIS_VECTORS = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}
_AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


def unit_key(name: str) -> str | None:
    """'Meters' / 'millimeters' / 'mm' ... -> 'm' | 'cm' | 'mm'; None if not a known length unit."""
    return _UNIT_NAMES.get(name.strip().lower())


def check_up_axis(up_axis: str) -> str:
    """Normalise an up-axis key ('y'/'Y'/'z'/'Z'); ValueError for anything else."""
    key = str(up_axis).strip().lower()
    if key not in UP_AXES:
        raise ValueError(f"up axis must be one of {', '.join(UP_AXES)}, not {up_axis!r}")
    return key


def check_euler_order(order: str) -> str:
    """Normalise an Euler order ('xyz' -> 'XYZ'); ValueError if it is not a permutation of XYZ."""
    key = str(order).strip().upper()
    if key not in EULER_ORDERS:
        raise ValueError(f"Euler order must be one of {', '.join(EULER_ORDERS)}, not {order!r}")
    return key


def xyzw_to_wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    """Reorder quaternion(s) from Motive's X, Y, Z, W columns to the project's [w, x, y, z]."""
    q = np.asarray(q_xyzw, dtype=float)
    return q[..., [3, 0, 1, 2]]


def euler_to_quat(angles_deg: np.ndarray, order: str = DEFAULT_EULER_ORDER) -> np.ndarray:
    """Quaternion(s) [w, x, y, z] of Euler angles in degrees.

    `angles_deg[..., 0|1|2]` are the angles about the X, Y, Z axes (Motive's Rotation X, Y, Z
    columns), whatever the order. Order "ABC" composes intrinsic rotations about A, then the
    new B, then the newest C: R = R_A(a) @ R_B(b) @ R_C(c), so "XYZ" is R = Rx Ry Rz
    (equivalently extrinsic Z, then Y, then X).
    """
    order = check_euler_order(order)
    ang = np.radians(np.asarray(angles_deg, dtype=float))
    q = None
    for axis in order:
        qa = quat_from_axis_angle(_AXIS_VECTORS[axis], ang[..., _AXIS_INDEX[axis]])
        q = qa if q is None else quat_multiply(q, qa)
    return q


def position_to_world(p: np.ndarray, up_axis: str = DEFAULT_UP_AXIS, units: str = "m") -> np.ndarray:
    """Source positions (..., 3) in `units` with `up_axis` up -> world metres, Z-up."""
    p = np.asarray(p, dtype=float) * UNIT_SCALE[units]
    if check_up_axis(up_axis) == "y":
        p = p @ Y_UP_TO_Z_UP.T
    return p


def position_from_world(p_world: np.ndarray, up_axis: str = DEFAULT_UP_AXIS, units: str = "m") -> np.ndarray:
    """Inverse of :func:`position_to_world`: world metres Z-up -> source axes and units."""
    p = np.asarray(p_world, dtype=float)
    if check_up_axis(up_axis) == "y":
        p = p @ Y_UP_TO_Z_UP  # M^T p, M orthogonal
    return p / UNIT_SCALE[units]


def quat_to_world(q: np.ndarray, up_axis: str = DEFAULT_UP_AXIS) -> np.ndarray:
    """Source orientation(s) [w, x, y, z] -> world: q_w = q_c q q_c* (R_w = M R M^T)."""
    q = np.asarray(q, dtype=float)
    if check_up_axis(up_axis) == "y":
        q = quat_multiply(quat_multiply(Q_Y_UP_TO_Z_UP, q), quat_conjugate(Q_Y_UP_TO_Z_UP))
    return q


def quat_from_world(q_world: np.ndarray, up_axis: str = DEFAULT_UP_AXIS) -> np.ndarray:
    """Inverse of :func:`quat_to_world`: q = q_c* q_w q_c."""
    q = np.asarray(q_world, dtype=float)
    if check_up_axis(up_axis) == "y":
        q = quat_multiply(quat_multiply(quat_conjugate(Q_Y_UP_TO_Z_UP), q), Q_Y_UP_TO_Z_UP)
    return q


def linear_maps(up_axis: str = DEFAULT_UP_AXIS) -> tuple[np.ndarray, np.ndarray]:
    """(P (3, 3), Q (4, 4)) with ``p @ P == position_to_world(p)`` (metres) and ``q @ Q ==
    quat_to_world(q)`` for row stacks: both maps are linear, so the images of the basis are the whole of
    them. Entries within 1e-12 of an integer are made exact (both are signed permutations), so finite
    values map exactly. For the stacked live decoders (swarm.mocap.live, swarm.mocap.natnet_wire)."""
    def clean(m: np.ndarray) -> np.ndarray:
        r = np.round(m)
        return np.where(np.abs(m - r) < 1e-12, r, m)

    return clean(position_to_world(np.eye(3), up_axis, "m")), clean(quat_to_world(np.eye(4), up_axis))

