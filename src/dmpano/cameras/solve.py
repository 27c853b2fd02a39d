"""One camera model, solved once: every frame's rotation and the one focal length, by robust
non-linear least squares over every correspondence the motion stage measured.

The paper chains the pair motions (eq. 19) and closes the turn on the head-tail match
(eq. 21-29) with one linear correction. Here each measurement (a consecutive pair, a long
link, the closing match, any further loop) becomes point correspondences between two
frames, and the cameras ``W_t`` (camera-t rays -> world rays, ``W_0`` the identity) and
the focal length ``f`` are the ones that make every correspondence's exact pinhole
reprojection agree best, with a robust loss that lets a bad link go.

* A pair or link measured as a similarity on the central band (eq. 7, §2.2, §3.1)
  contributes the band's information cells (:func:`dmpano.motion.refine.band_information`):
  each cell's centroid carried by the fitted similarity, whitened by its structure tensor,
  so the fit follows the band where its texture was (sky does not pull).
* The closing match, read as a rotation (:func:`dmpano.mosaic.closure.refine_on_rotation`),
  contributes a grid of its homography's correspondences over the overlap.

Solved with :func:`scipy.optimize.least_squares` (trust-region reflective, sparse
Jacobian by grouped finite differences, ``soft_l1`` loss). The unknowns are small
rotations about a starting chain, ``W_t = exp(d_t) W_t^0``, and ``log f``.

Pixel convention: (x, y) with the origin at the centre of the top-left pixel, x right,
y down; camera rays ``(x - cx, y - cy, f)`` with ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from dmpano.mosaic.rotations import exp_so3


@dataclass(frozen=True)
class Correspondences:
    """Point correspondences between frame pairs, all edges stacked.

    Attributes
    ----------
    i, j : ndarray, shape (K,), int
        The frames of each correspondence: point ``p_i`` of frame ``i`` is seen at ``p_j``
        in frame ``j``.
    p_i, p_j : ndarray, shape (K, 2), float64
        Pixels (origin at the centre of the top-left pixel).
    sqrt_w : ndarray, shape (K, 2, 2), float64
        Square root of each correspondence's 2 x 2 weight (``L`` with ``L^T L = w``): the
        residual is ``L (reprojection - p_j)``.
    edge : ndarray, shape (K,), int
        Index of the measurement each correspondence came from.
    """

    i: np.ndarray
    j: np.ndarray
    p_i: np.ndarray
    p_j: np.ndarray
    sqrt_w: np.ndarray
    edge: np.ndarray

    @staticmethod
    def concat(parts: list[Correspondences]) -> Correspondences:
        parts = [p for p in parts if len(p.i)]
        if not parts:
            z = np.zeros(0, np.int64)
            return Correspondences(z, z, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)), z)
        offset, edges = 0, []
        for p in parts:
            edges.append(p.edge + offset)
            offset += int(p.edge.max()) + 1 if len(p.edge) else 0
        return Correspondences(
            np.concatenate([p.i for p in parts]),
            np.concatenate([p.j for p in parts]),
            np.concatenate([p.p_i for p in parts]),
            np.concatenate([p.p_j for p in parts]),
            np.concatenate([p.sqrt_w for p in parts]),
            np.concatenate(edges),
        )


def _apply(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Homographies (E, 3, 3) applied to points (E, P, 2)."""
    ph = np.concatenate([p, np.ones((*p.shape[:-1], 1))], axis=-1) @ np.swapaxes(m, -1, -2)
    return ph[..., :2] / ph[..., 2:3]


def from_similarities(
    i: np.ndarray,
    j: np.ndarray,
    m_pix: np.ndarray,
    width: int,
    height: int,
    info: tuple[np.ndarray, np.ndarray] | None = None,
    weight: np.ndarray | None = None,
) -> Correspondences:
    """Correspondences of band-fitted similarities (frame ``i`` pixel -> frame ``j`` pixel).

    Parameters
    ----------
    i, j : ndarray, shape (E,), int
    m_pix : ndarray, shape (E, 3, 3)
    info : (points (E, P, 2), weights (E, P, 2, 2)), optional
        Each fit's information cells, centred level-0 coordinates of frame ``i`` (see
        :func:`dmpano.mosaic.rotations.stack_band_info`); without it, an even grid over
        the band with equal weights.
    weight : ndarray, shape (E,), optional
        A factor on each edge's weights (a pair that could not be registered and only
        holds the chain together gets a small one).

    Notes
    -----
    Each edge's weights are scaled to a mean trace of 2 per point (one pixel of error
    costs about as much on every edge): an edge's texture decides where it pulls, not how
    hard. A small multiple of the identity keeps every tensor positive definite.
    """
    from dmpano.mosaic.rotations import stack_band_info

    m = np.asarray(m_pix, dtype=np.float64)
    e = len(m)
    if info is None:
        info = stack_band_info([None] * e, width, height)
    pts, wts = info
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    p_i = pts + c
    p_j = _apply(m, p_i)
    tr = np.trace(wts, axis1=-2, axis2=-1)  # (E, P)
    mean_tr = tr.mean(axis=1, keepdims=True)
    w = wts + (1e-2 * mean_tr + 1e-12)[..., None, None] * np.eye(2)
    w = w * (2.0 / np.trace(w, axis1=-2, axis2=-1).mean(axis=1))[:, None, None, None]
    if weight is not None:
        w = w * np.asarray(weight, dtype=np.float64)[:, None, None, None]
    sqrt_w = np.swapaxes(np.linalg.cholesky(w), -1, -2)  # L^T L = w with L = chol^T
    n_pts = pts.shape[1]
    return Correspondences(
        np.repeat(np.asarray(i, np.int64), n_pts),
        np.repeat(np.asarray(j, np.int64), n_pts),
        p_i.reshape(-1, 2),
        p_j.reshape(-1, 2),
        sqrt_w.reshape(-1, 2, 2),
        np.repeat(np.arange(e), n_pts),
    )


def from_homography(
    i: int, j: int, h_ij: np.ndarray, width: int, height: int, grid: int = 6, weight: float = 1.0
) -> Correspondences:
    """Correspondences of a homography frame ``i`` pixel -> frame ``j`` pixel: a ``grid x
    grid`` lattice over frame ``i``, the points whose images fall inside frame ``j``."""
    xs = np.linspace(0.1, 0.9, grid) * (width - 1)
    ys = np.linspace(0.1, 0.9, grid) * (height - 1)
    p = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    q = _apply(np.asarray(h_ij, dtype=np.float64)[None], p[None])[0]
    inside = (q[:, 0] >= 0) & (q[:, 0] <= width - 1) & (q[:, 1] >= 0) & (q[:, 1] <= height - 1)
    p, q = p[inside], q[inside]
    k = len(p)
    sw = np.broadcast_to(math.sqrt(weight) * np.eye(2), (k, 2, 2)).copy()
    return Correspondences(
        np.full(k, i, np.int64), np.full(k, j, np.int64), p, q, sw, np.zeros(k, np.int64)
    )


@dataclass(frozen=True)
class CameraSolve:
    """The solved cameras.

    Attributes
    ----------
    w : ndarray, shape (N, 3, 3)
        Camera-t rays -> world rays (world = camera 0).
    focal : float
        Focal length (px).
    focal_sigma : float
        Its standard error (px) from the solve's curvature, scaled by the residuals.
    rms_px : float
        Root mean square of the whitened residuals at the solution.
    edge_rms : ndarray, shape (E,)
        The same per measurement (a large one flags a measurement the loss let go).
    evaluations : int
        Residual evaluations the solver made.
    """

    w: np.ndarray
    focal: float
    focal_sigma: float
    rms_px: float
    edge_rms: np.ndarray
    evaluations: int


def solve_cameras(
    w0: np.ndarray,
    focal0: float,
    corr: Correspondences,
    width: int,
    height: int,
    *,
    focal_free: bool = True,
    focal_prior: tuple[float, float] | None = None,
    loss_scale_px: float = 1.0,
    max_evaluations: int = 30,
) -> CameraSolve:
    """Rotations and focal length that best explain every correspondence.

    Parameters
    ----------
    w0 : ndarray, shape (N, 3, 3)
        Starting cameras (camera-t rays -> world), ``w0[0]`` the identity (held fixed).
    focal0 : float
        Starting focal length (px).
    corr : Correspondences
    focal_free : bool
        Solve for the focal length (a closed turn measures it); else hold ``focal0``.
    focal_prior : (float, float), optional
        ``(focal, relative sigma)``: a soft prior on the focal length (an open pan's
        evidence is weak: the prior keeps it where the pan-induced scale put it).
    loss_scale_px : float
        Whitened residual (about pixels) beyond which the ``soft_l1`` loss grows linearly.

    Returns
    -------
    CameraSolve
    """
    w0 = np.asarray(w0, dtype=np.float64)
    n = len(w0)
    c = np.array([(width - 1) / 2.0, (height - 1) / 2.0])
    k = len(corr.i)
    n_par = 1 + 3 * (n - 1)
    ray_xy = corr.p_i - c

    def cameras(x: np.ndarray) -> tuple[float, np.ndarray]:
        f = focal0 * math.exp(x[0])
        w = w0.copy()
        if n > 1:
            w[1:] = exp_so3(x[1:].reshape(n - 1, 3)) @ w0[1:]
        return f, w

    has_prior = focal_prior is not None
    # the Jacobian's layout: per correspondence, two rows; columns log f, then 3 per frame
    # for frame i and for frame j (frame 0 is held: its columns are dropped)
    rows = np.repeat(np.arange(2 * k).reshape(k, 2, 1), 7, axis=2)  # (K, 2, 7)
    cols = np.empty((k, 7), np.int64)
    cols[:, 0] = 0
    cols[:, 1:4] = 1 + 3 * (np.maximum(corr.i, 1) - 1)[:, None] + np.arange(3)
    cols[:, 4:7] = 1 + 3 * (np.maximum(corr.j, 1) - 1)[:, None] + np.arange(3)
    live = np.ones((k, 7), bool)
    live[:, 1:4] = (corr.i > 0)[:, None]
    live[:, 4:7] = (corr.j > 0)[:, None]
    cols = np.broadcast_to(cols[:, None, :], (k, 2, 7))
    live = np.broadcast_to(live[:, None, :], (k, 2, 7))

    def evaluate(x: np.ndarray):
        f, w = cameras(x)
        d = x[1:].reshape(n - 1, 3) if n > 1 else np.zeros((0, 3))
        rays = np.concatenate([ray_xy / f, np.ones((k, 1))], axis=1)
        world = np.einsum("kab,kb->ka", w[corr.i], rays)
        cam = np.einsum("kba,kb->ka", w[corr.j], world)  # W_j^T world
        z = np.maximum(cam[:, 2], 1e-3)  # a point turned behind the camera stays finite
        q = f * cam[:, :2] / z[:, None] + c
        r = np.einsum("kab,kb->ka", corr.sqrt_w, q - corr.p_j)
        return f, w, d, rays, world, cam, z, r

    def residuals(x: np.ndarray) -> np.ndarray:
        f, *_, r = evaluate(x)
        out = r.ravel()
        if has_prior:
            out = np.append(out, math.log(f / focal_prior[0]) / focal_prior[1])
        return out

    def jacobian(x: np.ndarray):
        f, w, d, _, world, cam, z, _ = evaluate(x)
        # d q / d cam (pinhole), then the whitening
        dq = np.zeros((k, 2, 3))
        dq[:, 0, 0] = dq[:, 1, 1] = f / z
        dq[:, :, 2] = -f * cam[:, :2] / (z**2)[:, None]
        ldq = corr.sqrt_w @ dq  # (K, 2, 3)
        wj_t = np.swapaxes(w[corr.j], 1, 2)
        # log f: the rays' (x - c) / f shrink, and the projection's f grows
        d_ray = np.concatenate([-ray_xy / f, np.zeros((k, 1))], axis=1)
        d_cam_f = np.einsum("kab,kb->ka", wj_t @ w[corr.i], d_ray)
        d_f = np.einsum("kab,kb->ka", ldq, d_cam_f) + np.einsum(
            "kab,kb->ka", corr.sqrt_w, f * cam[:, :2] / z[:, None]
        )
        # frame i: world = exp(d_i) W0_i ray, d world / d d_i = -[world]x J_l(d_i)
        di = d[np.maximum(corr.i, 1) - 1] if n > 1 else np.zeros((k, 3))
        dj = d[np.maximum(corr.j, 1) - 1] if n > 1 else np.zeros((k, 3))
        j_i = wj_t @ (-_skew(world) @ _left_jacobian(di))
        # frame j: cam = W0_j^T exp(-d_j) world, d cam / d d_j = W0_j^T [exp(-d_j) world]x J_l(-d_j)
        v = np.einsum("kba,kb->ka", exp_so3(dj), world)  # exp(-d_j) world
        j_j = np.swapaxes(w0[corr.j], 1, 2) @ (_skew(v) @ _left_jacobian(-dj))
        vals = np.empty((k, 2, 7))
        vals[:, :, 0] = d_f
        vals[:, :, 1:4] = ldq @ j_i
        vals[:, :, 4:7] = ldq @ j_j
        jac = sp.coo_matrix((vals[live], (rows[live], cols[live])), shape=(2 * k, n_par)).tocsr()
        if has_prior:
            jac = sp.vstack(
                [jac, sp.csr_matrix(([1.0 / focal_prior[1]], ([0], [0])), shape=(1, n_par))]
            ).tocsr()
        return jac

    x, jtj, evaluations = _gauss_newton(
        residuals,
        jacobian,
        np.zeros(n_par),
        k,
        loss_scale_px,
        free=np.arange(n_par) if focal_free else np.arange(1, n_par),
        max_iterations=max_evaluations,
    )
    f, w = cameras(x)
    r = residuals(x)[: 2 * k].reshape(k, 2)
    sq = (r**2).sum(axis=1)
    n_edges = int(corr.edge.max()) + 1 if k else 0
    per_edge = np.bincount(corr.edge, sq, n_edges) / np.maximum(
        np.bincount(corr.edge, None, n_edges), 1
    )
    rms = float(np.sqrt(sq.mean())) if k else 0.0
    sigma = 0.0
    if focal_free:
        e0 = np.zeros(jtj.shape[0])
        e0[0] = 1.0
        var = float(spsolve(jtj.tocsc(), e0)[0])
        sigma = float(f * math.sqrt(max(var, 0.0)) * max(rms, 1e-3))
    return CameraSolve(
        w=w,
        focal=float(f),
        focal_sigma=sigma,
        rms_px=rms,
        edge_rms=np.sqrt(per_edge),
        evaluations=evaluations,
    )


def _gauss_newton(residuals, jacobian, x0, k, scale, free, max_iterations):
    """Robust Gauss-Newton (iteratively reweighted: ``soft_l1``'s weight ``1 / sqrt(1 +
    |r|^2 / scale^2)`` per correspondence), each step by a sparse direct solve of the
    normal equations, halved until the robust cost falls.

    ``least_squares``' trust region with LSMR took some 60 evaluations and 30 s on a
    246-frame turn (the focal length couples every row, which LSMR converges on slowly);
    this converges in 5-10 steps of a few tens of milliseconds. Returns the solution, the
    last weighted ``J^T J`` over ``free`` (for the covariance) and the evaluations made.
    """

    def cost(r: np.ndarray) -> float:
        sq = (r[: 2 * k].reshape(k, 2) ** 2).sum(axis=1) / scale**2
        return float(2.0 * (np.sqrt(1.0 + sq) - 1.0).sum() * scale**2 + (r[2 * k :] ** 2).sum())

    x = x0.copy()
    r = residuals(x)
    c0 = cost(r)
    evaluations = 1
    jtj = None
    for _ in range(max_iterations):
        sq = (r[: 2 * k].reshape(k, 2) ** 2).sum(axis=1) / scale**2
        wts = np.ones(len(r))
        wts[: 2 * k] = np.repeat(1.0 / np.sqrt(1.0 + sq), 2)
        jac = jacobian(x)[:, free]
        jw = jac.multiply(wts[:, None]).tocsr()
        jtj = (jac.T @ jw).tocsc()
        g = jw.T @ r
        damp = 1e-9 * float(jtj.diagonal().max()) + 1e-12
        step = -spsolve(jtj + damp * sp.identity(jtj.shape[0], format="csc"), g)
        for _ in range(8):
            x_new = x.copy()
            x_new[free] += step
            r_new = residuals(x_new)
            evaluations += 1
            c_new = cost(r_new)
            if c_new <= c0:
                break
            step = 0.5 * step
        else:
            break  # no step lowers the cost: at the minimum to rounding
        done = c0 - c_new <= 1e-12 * max(c0, 1e-12) or np.abs(step).max() < 1e-10
        x, r, c0 = x_new, r_new, c_new
        if done:
            break
    if jtj is None:
        jtj = sp.identity(len(free), format="csc")
    return x, jtj, evaluations


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices, (..., 3) -> (..., 3, 3)."""
    k = np.zeros((*v.shape[:-1], 3, 3))
    k[..., 0, 1], k[..., 0, 2] = -v[..., 2], v[..., 1]
    k[..., 1, 0], k[..., 1, 2] = v[..., 2], -v[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -v[..., 1], v[..., 0]
    return k


def _left_jacobian(d: np.ndarray) -> np.ndarray:
    """SO(3)'s left Jacobian ``J_l(d)`` (..., 3) -> (..., 3, 3): d exp(d) v / d d =
    -[exp(d) v]x J_l(d)."""
    th = np.linalg.norm(d, axis=-1)[..., None, None]
    kx = _skew(d)
    small = th < 1e-6
    safe = np.where(small, 1.0, th)
    a = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    b = np.where(small, 1.0 / 6.0, (safe - np.sin(safe)) / safe**3)
    return np.eye(3) + a * kx + b * (kx @ kx)


def _focal_sigma(res, focal: float, rms: float) -> float:
    """Standard error of the focal length: the log-focal entry of ``(J^T J)^-1``, scaled
    by the residuals' variance (Gauss-Newton's covariance at the solution)."""
    jac = res.jac
    jtj = (jac.T @ jac).toarray() if sp.issparse(jac) else jac.T @ jac
    try:
        cov = np.linalg.pinv(jtj, rcond=1e-12)
    except np.linalg.LinAlgError:
        return float("inf")
    return float(focal * math.sqrt(max(cov[0, 0], 0.0)) * max(rms, 1e-3))
