"""Long-range links and the chain solved as a whole (dmpano's improvement over eq. 19).

Eq. 19 chains the pair motions, so each pair's small error in roll is carried into the
direction of every later step: over a turn the strips wander up and down by a few pixels
(a random walk that the head-tail closure, being linear, cannot remove). Registering each
frame also against an earlier one about a third of a frame width back gives links that span
many pairs with the error of one; solving all links by least squares (rotations first, then
the frames' centres) keeps the chain straight between its ends.

All motions here are on the cylinder (see :func:`dmpano.mosaic.accumulate.to_cylindrical`):
rigid, ``P_i = P_j M_ij`` for a link from frame i to frame j.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import lsqr

from dmpano.geometry import centring


def _rigid(m: np.ndarray, c: np.ndarray, cinv: np.ndarray) -> tuple[float, np.ndarray]:
    mc = c @ m @ cinv
    return float(np.arctan2(mc[0, 1], mc[0, 0])), mc[:2, 2].copy()


def solve_chain(
    pairs: np.ndarray,
    links: list[tuple[int, int, np.ndarray]],
    width: int,
    height: int,
    link_weight: float = 1.0,
) -> np.ndarray:
    """Frame -> mosaic transforms from the pair motions and extra links.

    Parameters
    ----------
    pairs : ndarray, shape (N, 3, 3)
        Rigid cylinder motions frame t -> t-1 in pixels (entry 0 ignored).
    links : list of (i, j, ndarray (3, 3))
        Extra rigid motions frame i -> frame j (j < i).
    link_weight : float
        Weight of a long link relative to a pair.

    Returns
    -------
    ndarray, shape (N, 3, 3)
        ``P_t`` with ``P_0`` the identity; equal to the plain chain when ``links`` is empty.
    """
    n = len(pairs)
    c = centring(width, height)
    cinv = np.linalg.inv(c)
    edges = [(t, t - 1, pairs[t], 1.0) for t in range(1, n)]
    edges += [(i, j, m, link_weight) for i, j, m in links]
    rows, cols, vals, rhs, wts = [], [], [], [], []
    meas = []
    for k, (i, j, m, wgt) in enumerate(edges):
        a, tau = _rigid(m, c, cinv)
        meas.append((i, j, a, tau, wgt))
        # psi_i - psi_j = a (psi_0 = 0 is not an unknown)
        for node, sign in ((i, 1.0), (j, -1.0)):
            if node > 0:
                rows.append(k)
                cols.append(node - 1)
                vals.append(sign * wgt)
        rhs.append(a * wgt)
        wts.append(wgt)
    a_mat = sp.csr_matrix((vals, (rows, cols)), shape=(len(edges), n - 1))
    psi = np.zeros(n)
    if n > 1:
        psi[1:] = lsqr(a_mat, np.array(rhs), atol=1e-12, btol=1e-12)[0]
    # centres: X_i - X_j = R(psi_j) tau_ij, the same sparsity as the rotations
    bx, by = [], []
    for _i, j, _a, tau, wgt in meas:
        cj, sj = np.cos(psi[j]), np.sin(psi[j])
        bx.append(wgt * (cj * tau[0] + sj * tau[1]))
        by.append(wgt * (-sj * tau[0] + cj * tau[1]))
    x = np.zeros(n)
    y = np.zeros(n)
    if n > 1:
        x[1:] = lsqr(a_mat, np.array(bx), atol=1e-12, btol=1e-12)[0]
        y[1:] = lsqr(a_mat, np.array(by), atol=1e-12, btol=1e-12)[0]
    out = np.empty((n, 3, 3))
    for t in range(n):
        ct, st = np.cos(psi[t]), np.sin(psi[t])
        mc = np.array([[ct, st, x[t]], [-st, ct, y[t]], [0.0, 0.0, 1.0]])
        out[t] = cinv @ mc @ c
    return out
