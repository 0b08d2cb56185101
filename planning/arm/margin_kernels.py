"""Numba kernels of the whole-arm chance margin (:mod:`planning.arm.collision`): how each body moves per unit tool
deviation, and each capsule's squared margin bounded over its axis.

:func:`deviation_maps` — per configuration, the IK's response to a tool deviation ``δp`` (the orientation held
when ``holds``): ``δq = g δp`` after ``steps`` damped least-squares steps on the linearised task,
``g = Jᵀ Σ_{k=1..steps} λ^{k−1} M^{−k} E`` with ``M = J Jᵀ + λI`` and ``E`` the position columns of the identity (the
residual after ``k`` steps is ``λ^k M^{−k} E``); a point ``p`` of joint ``i``'s body moves by ``(V_i − [p]_× W_i)
δp`` with ``W_i = Σ_{j≤i} z_j g_jᵀ``, ``V_i = Σ_{j≤i} (o_j × z_j) g_jᵀ``.  :func:`shape_quads` — for
every configuration and shape, ``max over the capsule's two ends and the given spreads S of nᵀ A S Aᵀ n``.
Plain loops over small arrays: numpy's per-call cost on 3 × 3 matrices dominates a single configuration's check
(the OMPL validity test).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["deviation_maps", "shape_quads"]


@njit(cache=True, nogil=True)
def _cholesky_solve(L: np.ndarray, Y: np.ndarray) -> None:
    """``Y ← M⁻¹ Y`` with ``M = L Lᵀ`` (L lower triangular, m × m; Y m × r), in place."""
    m, r = Y.shape
    for c in range(r):
        for i in range(m):
            s = Y[i, c]
            for k in range(i):
                s -= L[i, k] * Y[k, c]
            Y[i, c] = s / L[i, i]
        for i in range(m - 1, -1, -1):
            s = Y[i, c]
            for k in range(i + 1, m):
                s -= L[k, i] * Y[k, c]
            Y[i, c] = s / L[i, i]


@njit(cache=True, nogil=True)
def deviation_maps(
    rot: np.ndarray,
    trans: np.ndarray,
    tool_joint: int,
    tool_p: np.ndarray,
    holds: bool,
    damping: float,
    weight: float,
    steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``V``, ``W`` (T, nj, 3, 3) from joint placements ``rot`` (T, nj, 3, 3), ``trans`` (T, nj, 3) of a serial chain
    of revolute joints about their local z axes (joint 0 the fixed base)."""
    n, nj = trans.shape[0], trans.shape[1]
    nq = nj - 1
    m = 6 if holds else 3
    V = np.zeros((n, nj, 3, 3))
    W = np.zeros((n, nj, 3, 3))
    J = np.zeros((m, nq))
    M = np.empty((m, m))
    L = np.zeros((m, m))
    X = np.empty((m, 3))
    total = np.empty((m, 3))
    gain = np.empty((nq, 3))
    tool = np.empty(3)
    for t in range(n):
        for r in range(3):
            tool[r] = (
                trans[t, tool_joint, r]
                + rot[t, tool_joint, r, 0] * tool_p[0]
                + rot[t, tool_joint, r, 1] * tool_p[1]
                + rot[t, tool_joint, r, 2] * tool_p[2]
            )
        J[:] = 0.0
        for j in range(1, min(tool_joint, nq) + 1):
            z0, z1, z2 = rot[t, j, 0, 2], rot[t, j, 1, 2], rot[t, j, 2, 2]
            d0, d1, d2 = tool[0] - trans[t, j, 0], tool[1] - trans[t, j, 1], tool[2] - trans[t, j, 2]
            J[0, j - 1] = z1 * d2 - z2 * d1
            J[1, j - 1] = z2 * d0 - z0 * d2
            J[2, j - 1] = z0 * d1 - z1 * d0
            if holds:
                J[3, j - 1] = weight * z0
                J[4, j - 1] = weight * z1
                J[5, j - 1] = weight * z2
        for i in range(m):
            for k in range(m):
                s = 0.0
                for j in range(nq):
                    s += J[i, j] * J[k, j]
                M[i, k] = s + (damping if i == k else 0.0)
        L[:] = 0.0
        for i in range(m):  # Cholesky of the SPD M
            for k in range(i + 1):
                s = M[i, k]
                for c in range(k):
                    s -= L[i, c] * L[k, c]
                L[i, k] = np.sqrt(s) if i == k else s / L[k, k]
        X[:] = 0.0
        for i in range(3):
            X[i, i] = 1.0
        total[:] = 0.0
        scale = 1.0
        for _ in range(steps):
            _cholesky_solve(L, X)
            for i in range(m):
                for c in range(3):
                    total[i, c] += scale * X[i, c]
            scale *= damping
        for j in range(nq):  # gain = Jᵀ total, (nq, 3)
            for c in range(3):
                s = 0.0
                for i in range(m):
                    s += J[i, j] * total[i, c]
                gain[j, c] = s
        for j in range(1, nj):
            z0, z1, z2 = rot[t, j, 0, 2], rot[t, j, 1, 2], rot[t, j, 2, 2]
            o0, o1, o2 = trans[t, j, 0], trans[t, j, 1], trans[t, j, 2]
            oz0, oz1, oz2 = o1 * z2 - o2 * z1, o2 * z0 - o0 * z2, o0 * z1 - o1 * z0
            for c in range(3):
                gc = gain[j - 1, c]
                W[t, j, 0, c] = W[t, j - 1, 0, c] + z0 * gc
                W[t, j, 1, c] = W[t, j - 1, 1, c] + z1 * gc
                W[t, j, 2, c] = W[t, j - 1, 2, c] + z2 * gc
                V[t, j, 0, c] = V[t, j - 1, 0, c] + oz0 * gc
                V[t, j, 1, c] = V[t, j - 1, 1, c] + oz1 * gc
                V[t, j, 2, c] = V[t, j - 1, 2, c] + oz2 * gc
    return V, W


@njit(cache=True, nogil=True)
def shape_quads(
    V: np.ndarray,
    W: np.ndarray,
    joint: np.ndarray,
    nrm: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    spreads: np.ndarray,
    spread_index: np.ndarray,
) -> np.ndarray:
    """Squared margins (T, G, O): configuration ``t``, shape ``g`` of joint ``joint[g]`` (0: the base, margin 0) with
    world axis ends ``a[t, g]``, ``b[t, g]`` (T, G, 3) and unit normals ``nrm[t, g]`` (T, G, O, 3); spreads (P, 3, 3),
    configuration ``t`` uses ``spreads[spread_index[t, :]]`` and keeps the largest.  ``u = Aᵀn = Vᵀn + Wᵀ(p × n)``
    at both ends, the larger ``uᵀSu`` kept."""
    T, G, O = nrm.shape[0], nrm.shape[1], nrm.shape[2]
    out = np.zeros((T, G, O))
    for t in range(T):
        for g in range(G):
            j = joint[g]
            if j == 0:
                continue
            Vk = V[t, j]
            Wk = W[t, j]
            for o in range(O):
                n0, n1, n2 = nrm[t, g, o, 0], nrm[t, g, o, 1], nrm[t, g, o, 2]
                v0 = n0 * Vk[0, 0] + n1 * Vk[1, 0] + n2 * Vk[2, 0]
                v1 = n0 * Vk[0, 1] + n1 * Vk[1, 1] + n2 * Vk[2, 1]
                v2 = n0 * Vk[0, 2] + n1 * Vk[1, 2] + n2 * Vk[2, 2]
                best = 0.0
                for e in range(2):
                    p = a[t, g] if e == 0 else b[t, g]
                    c0 = p[1] * n2 - p[2] * n1
                    c1 = p[2] * n0 - p[0] * n2
                    c2 = p[0] * n1 - p[1] * n0
                    u0 = v0 + c0 * Wk[0, 0] + c1 * Wk[1, 0] + c2 * Wk[2, 0]
                    u1 = v1 + c0 * Wk[0, 1] + c1 * Wk[1, 1] + c2 * Wk[2, 1]
                    u2 = v2 + c0 * Wk[0, 2] + c1 * Wk[1, 2] + c2 * Wk[2, 2]
                    for s in range(spread_index.shape[1]):
                        S = spreads[spread_index[t, s]]
                        q = (S[0, 0] * u0 * u0 + S[1, 1] * u1 * u1 + S[2, 2] * u2 * u2
                             + 2.0 * (S[0, 1] * u0 * u1 + S[0, 2] * u0 * u2 + S[1, 2] * u1 * u2))  # fmt: skip
                        if q > best:
                            best = q
                out[t, g, o] = best
    return out
