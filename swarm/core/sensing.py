"""The virtual bearing sensor: what each follower's own sensor would see, in its own frame.

Input: world positions (Z-up, metres) and each follower's fixed local frame Q_i (the paper's
Q_i: local -> world). Output: for every directed edge (follower i, neighbour j), unit vectors in
i's frame only:

- 2D (virtual rods of height h_c, eq. 5): ^i g_ij to j and ^i g_ij' to the top of j's rod.
  Positions are first projected onto the world's horizontal plane (the formation plane).
- 3D (virtual balls of radius r_c, eq. 8): ^i g_ij to j, and ^i g_ij', ^i g_ij'' to the two rim
  points of j's ball where the lines from i are tangent, in a plane containing i and j.

This is the only place where positions are turned into measurements; the law
(:mod:`swarm.core.law`) receives :class:`Bearings` and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from swarm.errors import GeometryFault
from swarm.core.rotations import quat_to_matrix

#: Two agents closer than this (metres) are coincident: no bearing exists.
COINCIDENT_EPS = 1e-9


@dataclass
class Bearings:
    """Local unit bearings per directed edge, each (K, 3), in the observing follower's frame.

    ``aux1`` is the bearing to j's rod top (2D) or to rim point j' (3D); ``aux2`` is the bearing
    to rim point j'' (3D only; unused in 2D).
    """

    g: np.ndarray
    aux1: np.ndarray
    aux2: np.ndarray


@numba.njit(cache=True)
def _sense(p, obs, nbr, rt, rho, three_d, g, a1, a2):  # pragma: no cover - compiled
    """Fill g, a1, a2 (K, 3). Returns -1, or 2*k (coincident) / 2*k+1 (inside j's ball) on fault."""
    k_total = obs.shape[0]
    w0 = np.empty(3)
    w1 = np.empty(3)
    w2 = np.empty(3)
    for k in range(k_total):
        i = obs[k]
        j = nbr[k]
        ex = p[j, 0] - p[i, 0]
        ey = p[j, 1] - p[i, 1]
        ez = p[j, 2] - p[i, 2] if three_d else 0.0
        length = np.sqrt(ex * ex + ey * ey + ez * ez)
        if length < 1e-9:
            return 2 * k
        w0[0] = ex / length
        w0[1] = ey / length
        w0[2] = ez / length
        if not three_d:
            # bearing to the top of j's rod: e + [0, 0, h_c]
            top = np.sqrt(length * length + rho * rho)
            w1[0] = ex / top
            w1[1] = ey / top
            w1[2] = rho / top
            w2[0] = 0.0
            w2[1] = 0.0
            w2[2] = 0.0
        else:
            if length <= rho:
                return 2 * k + 1
            s = rho / length
            c = np.sqrt(1.0 - s * s)
            # unit normal to the bearing: the world axis least aligned with it, orthogonalised
            ax = np.abs(w0[0])
            ay = np.abs(w0[1])
            az = np.abs(w0[2])
            if ax <= ay and ax <= az:
                a = 0
            elif ay <= az:
                a = 1
            else:
                a = 2
            nx = -w0[a] * w0[0]
            ny = -w0[a] * w0[1]
            nz = -w0[a] * w0[2]
            if a == 0:
                nx += 1.0
            elif a == 1:
                ny += 1.0
            else:
                nz += 1.0
            nn = np.sqrt(nx * nx + ny * ny + nz * nz)
            nx /= nn
            ny /= nn
            nz /= nn
            w1[0] = c * w0[0] + s * nx
            w1[1] = c * w0[1] + s * ny
            w1[2] = c * w0[2] + s * nz
            w2[0] = c * w0[0] - s * nx
            w2[1] = c * w0[1] - s * ny
            w2[2] = c * w0[2] - s * nz
        for r in range(3):
            g[k, r] = rt[k, r, 0] * w0[0] + rt[k, r, 1] * w0[1] + rt[k, r, 2] * w0[2]
            a1[k, r] = rt[k, r, 0] * w1[0] + rt[k, r, 1] * w1[1] + rt[k, r, 2] * w1[2]
            a2[k, r] = rt[k, r, 0] * w2[0] + rt[k, r, 1] * w2[1] + rt[k, r, 2] * w2[2]
    return -1


class VirtualSensor:
    """Builds every follower's local bearings from world positions.

    ``obs``/``nbr`` list the directed edges (follower i sees neighbour j); ``local_frames`` are
    quaternions [w, x, y, z] (local -> world) per agent, fixed for the sensor's life (Q_i is
    time-invariant in the paper). Buffers are allocated once; :meth:`measure` returns views of
    them, valid until the next call.
    """

    def __init__(self, ids, obs, nbr, dimension: int, rho: float, local_frames: np.ndarray):
        self.ids = tuple(ids)
        self.obs = np.ascontiguousarray(obs, dtype=np.int64)
        self.nbr = np.ascontiguousarray(nbr, dtype=np.int64)
        self.dimension = int(dimension)
        self.rho = float(rho)
        k = len(self.obs)
        self.set_frames(local_frames)
        self._bearings = Bearings(np.zeros((k, 3)), np.zeros((k, 3)), np.zeros((k, 3)))

    def set_frames(self, local_frames: np.ndarray) -> None:
        """Fix each agent's local frame (quaternions local -> world, shape (n, 4))."""
        r = quat_to_matrix(np.asarray(local_frames, dtype=float))
        if self.dimension == 2:
            tilt = np.abs(r[:, 2, :2]).max(initial=0.0) + np.abs(r[:, :2, 2]).max(initial=0.0)
            if tilt > 1e-9:
                raise ValueError("2D local frames must rotate about the vertical only")
        self._rt = np.ascontiguousarray(np.transpose(r[self.obs], (0, 2, 1)))

    def measure(self, positions: np.ndarray) -> Bearings:
        b = self._bearings
        p = np.ascontiguousarray(positions, dtype=float)
        code = _sense(p, self.obs, self.nbr, self._rt, self.rho, self.dimension == 3, b.g, b.aux1, b.aux2)
        if code >= 0:
            k = code // 2
            i, j = self.ids[self.obs[k]], self.ids[self.nbr[k]]
            if code % 2 == 0:
                raise GeometryFault(f"agents {i} and {j} coincide: no bearing between them")
            dist = float(np.linalg.norm(p[self.nbr[k]] - p[self.obs[k]]))
            raise GeometryFault(
                f"agent {j} is {dist:.4g} m from {i}, inside its virtual ball (r_c = {self.rho:.4g} m): "
                "eq. (10) is undefined"
            )
        return b
