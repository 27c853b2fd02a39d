"""Match evaluation and robust estimation of the similarity (§2.2 steps 3-4, eq. 8-11)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.geometry import Similarity


def _gradients(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central-difference gradients ``(gx, gy)`` (H, W) float32 of a grey (H, W) image."""
    g = grey.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    return gx, gy


def block_gradient(grey: np.ndarray, block: int, ny: int, nx: int) -> np.ndarray:
    """Mean gradient magnitude of every block of a grey image (the texture of eq. 8).

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
    block, ny, nx : int
        Grid of non-overlapping blocks starting at the top-left pixel.

    Returns
    -------
    ndarray, shape (ny * nx,), float64, grey levels per pixel (central differences).
    """
    gx, gy = _gradients(grey)
    mag = cv2.magnitude(gx, gy)[: ny * block, : nx * block]
    means = cv2.resize(mag, (nx, ny), interpolation=cv2.INTER_AREA)
    return means.astype(np.float64).ravel()


#: a block whose structure tensor's eigenvalue ratio is at least this counts as textured
#: both ways (a corner, a texture); below it, the weak direction's weight falls in
#: proportion (a straight edge: only the displacement across it is measured)
ISOTROPIC_RATIO = 0.25


def block_aperture(grey: np.ndarray, block: int, ny: int, nx: int) -> np.ndarray:
    """How each block's match constrains the motion, from its structure tensor (dmpano's
    addition to eq. 8-10: the aperture problem).

    A block on one straight edge (a horizon, a pole, a grid line on a smooth field)
    matches anywhere along the edge, so its displacement is measured across the edge
    only; an isotropic residual would call such a block an outlier and the fit would
    reject it. The matrix ``A = Q diag(1, q) Q^T`` has the tensor's eigenvectors ``Q``
    (strong direction first) and ``q = min(1, ratio / ISOTROPIC_RATIO)`` with ``ratio``
    the eigenvalue ratio: the identity for a textured block, the projection on the
    edge's normal for a straight edge.

    Parameters are :func:`block_gradient`'s.

    Returns
    -------
    ndarray, shape (ny * nx, 2, 2), float64, symmetric, eigenvalues in [0, 1]; the
    identity for a flat block (its weight is eq. 8's, near zero anyway).
    """
    gx, gy = _gradients(grey)
    h, w = ny * block, nx * block
    sums = [
        cv2.resize((a * b)[:h, :w], (nx, ny), interpolation=cv2.INTER_AREA)
        .astype(np.float64)
        .ravel()
        for a, b in ((gx, gx), (gx, gy), (gy, gy))
    ]
    jxx, jxy, jyy = sums
    half_tr = 0.5 * (jxx + jyy)
    disc = np.sqrt(np.maximum(0.25 * (jxx - jyy) ** 2 + jxy**2, 0.0))
    lmax, lmin = half_tr + disc, np.maximum(half_tr - disc, 0.0)
    flat = lmax <= 1e-9
    q = np.minimum(1.0, lmin / np.where(flat, 1.0, lmax) / ISOTROPIC_RATIO)
    # strong eigenvector (cos t, sin t) with tan(2t) = 2 jxy / (jxx - jyy)
    t = 0.5 * np.arctan2(2.0 * jxy, jxx - jyy)
    c, s = np.cos(t), np.sin(t)
    a = np.empty((len(jxx), 2, 2))
    a[:, 0, 0] = c * c + q * s * s
    a[:, 1, 1] = s * s + q * c * c
    a[:, 0, 1] = a[:, 1, 0] = (1.0 - q) * c * s
    a[flat] = np.eye(2)
    return a


def confidence(sad: np.ndarray, grad: np.ndarray, block: int, kappa: float) -> np.ndarray:
    """Initial weight of every match, eq. 8.

    ``d_i = 1 - SAD_i / (255 N_w)``, ``g_i = grad_i / max(grad)`` and
    ``w_i = (1 - exp(-kappa d_i g_i)) / (1 - exp(-kappa))``.

    Parameters
    ----------
    sad : ndarray, shape (B,)
        SAD of each block's best match (0-255 grey levels summed over the block).
    grad : ndarray, shape (B,)
        Mean gradient magnitude of each reference block.
    """
    d = 1.0 - sad / (255.0 * block * block)
    gmax = grad.max() if grad.size else 0.0
    g = grad / gmax if gmax > 0 else np.zeros_like(grad)
    return (1.0 - np.exp(-kappa * d * g)) / (1.0 - np.exp(-kappa))


@dataclass(frozen=True)
class RobustFit:
    """Outcome of the robust similarity fit.

    Attributes
    ----------
    theta : Similarity
        Maps current points to reference points (centred coordinates).
    weights : ndarray, shape (B,)
        Final weights ``w^(k)`` (eq. 10).
    residuals : ndarray, shape (B,)
        Final residual distances ``|r_i|`` in pixels.
    rho : float
        Final robust scale, eq. 11.
    iterations : int
    info : ndarray, shape (4, 4)
        Information (inverse covariance) of the linear parameters ``(a, b, c, d)`` of
        :func:`normal_equations`: the final normal matrix over ``rho**2``.
    """

    theta: Similarity
    weights: np.ndarray
    residuals: np.ndarray
    rho: float
    iterations: int
    info: np.ndarray


def normal_equations(
    ref: np.ndarray, cur: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted normal equations of ``ref = [[a, b], [-b, a]] cur + (c, d)``.

    This is eq. 7 written linearly (a = cos/s, b = sin/s, c = Tu/s, d = Tv/s) so that the
    residual of eq. 9 is exactly the distance ``|u'_i - theta(u_i)|``.

    Returns
    -------
    (ndarray (4, 4), ndarray (4,))
        Normal matrix and right-hand side in the parameters ``(a, b, c, d)``.
    """
    u, v = cur[:, 0], cur[:, 1]
    bx, by = ref[:, 0], ref[:, 1]
    # every weighted sum of the normal equations in one product
    cols = np.stack(
        [np.ones_like(u), u, v, u * u + v * v, u * bx + v * by, v * bx - u * by, bx, by]
    )
    sw, su, sv, suu, r0, r1, r2, r3 = cols @ w
    n = np.array([[suu, 0.0, su, sv], [0.0, suu, sv, -su], [su, sv, sw, 0.0], [sv, -su, 0.0, sw]])
    return n, np.array([r0, r1, r2, r3])


def aperture_rows(cur: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``G_x``, ``G_y`` (B, 4) of ``d theta(u_i) / d(a, b, c, d)``: ``x' = a u + b v
    + c``, ``y' = -b u + a v + d`` (fixed over the iterations: the points do not move)."""
    u, v = cur[:, 0], cur[:, 1]
    one, zero = np.ones_like(u), np.zeros_like(u)
    return np.column_stack([u, v, one, zero]), np.column_stack([v, -u, zero, one])


def normal_equations_aperture(
    ref: np.ndarray,
    rows: tuple[np.ndarray, np.ndarray],
    w: np.ndarray,
    aperture: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`normal_equations` with each residual ``r_i`` weighed by ``r_i^T A_i r_i``
    (``aperture`` (B, 2, 2), :func:`block_aperture`) instead of ``|r_i|^2``; ``rows`` from
    :func:`aperture_rows`."""
    gx, gy = rows
    wxx, wxy, wyy = (w * aperture[:, 0, 0], w * aperture[:, 0, 1], w * aperture[:, 1, 1])
    cross = gx.T @ (gy * wxy[:, None])
    n = gx.T @ (gx * wxx[:, None]) + cross + cross.T + gy.T @ (gy * wyy[:, None])
    bx, by = ref[:, 0], ref[:, 1]
    rhs = gx.T @ (wxx * bx + wxy * by) + gy.T @ (wxy * bx + wyy * by)
    return n, rhs


def _wls(
    ref: np.ndarray,
    cur: np.ndarray,
    w: np.ndarray,
    aperture: np.ndarray | None = None,
    rows: tuple[np.ndarray, np.ndarray] | None = None,
    check: bool = False,
) -> np.ndarray | None:
    """Weighted linear least squares of eq. 7 (see :func:`normal_equations`); with
    ``check``, None when the normal matrix is (nearly) singular."""
    if w.sum() <= 0:
        return None
    if aperture is None:
        n, rhs = normal_equations(ref, cur, w)
    else:
        n, rhs = normal_equations_aperture(ref, rows or aperture_rows(cur), w, aperture)
    if check:
        # edges of one direction only: the similarity is not determined, whatever the
        # solver would return
        ev = np.linalg.eigvalsh(n)
        if not ev[0] > 1e-9 * max(ev[-1], 1e-300):
            return None
    try:
        return np.linalg.solve(n, rhs)
    except np.linalg.LinAlgError:
        return None


def fast_median(x: np.ndarray) -> float:
    """Median of a 1-D array by partition (np.median's overhead dominates on ~100 values)."""
    n = x.size
    k = n // 2
    if n % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return 0.5 * float(part[k - 1] + part[k])


def _theta(p: np.ndarray) -> Similarity:
    a, b, c, d = p
    return Similarity.from_matrix(np.array([[a, b, c], [-b, a, d], [0.0, 0.0, 1.0]]))


def robust_similarity(
    ref: np.ndarray,
    cur: np.ndarray,
    w0: np.ndarray,
    epsilon: float,
    max_iter: int,
    hard_reject: bool = False,
    aperture: np.ndarray | None = None,
) -> RobustFit | None:
    """Iteratively re-weighted least squares of §2.2 step 4 (eq. 9-11).

    Parameters
    ----------
    ref : ndarray, shape (B, 2)
        Block centres ``u'_i`` in the reference frame (centred coordinates).
    cur : ndarray, shape (B, 2)
        Their matches ``u_i`` in the current frame.
    w0 : ndarray, shape (B,)
        Initial weights (eq. 8, or eq. 15 in the refinement cycles).
    epsilon, max_iter :
        Stopping test of step (4): ``|dtheta| / |theta| < epsilon`` or ``rho < epsilon`` or
        ``k > max_iter``.
    hard_reject :
        Also zero the weight of matches with ``|r| > 3 rho`` (dmpano's improvement: blocks
        that do not follow the dominant motion stop pulling on it at all).
    aperture : ndarray, shape (B, 2, 2), optional
        Each match's :func:`block_aperture`: its residual distance is then
        ``sqrt(r_i^T A_i r_i)`` (only the part across an edge counts), in the weights,
        ``rho`` and the fit alike. None: the paper's ``|r_i|``.

    Returns
    -------
    RobustFit, or None when the system is degenerate (no weight, collinear points).
    """
    w = w0.astype(np.float64).copy()
    prev = np.zeros(4)  # theta^(-1) = (0, 0, 0, 0), step (1)
    live = w0 > 0
    if not live.any():
        return None
    p = None
    rho = np.inf
    r = np.zeros(len(w0))
    k = 0
    rows = None if aperture is None else aperture_rows(cur)
    for k in range(max_iter + 1):
        p = _wls(ref, cur, w, aperture, rows, check=aperture is not None and k == 0)
        if p is None:
            return None
        a, b, c, d = p
        px = a * cur[:, 0] + b * cur[:, 1] + c - ref[:, 0]
        py = -b * cur[:, 0] + a * cur[:, 1] + d - ref[:, 1]
        if aperture is None:
            r = np.sqrt(px * px + py * py)  # |r_i| of eq. 9
        else:
            r2 = aperture[:, 0, 0] * px * px + 2 * aperture[:, 0, 1] * px * py
            r = np.sqrt(np.maximum(r2 + aperture[:, 1, 1] * py * py, 0.0))
        rho = 1.4826 * fast_median(r[live])  # eq. 11
        # theta = (Tu, Tv, alpha, s) for the relative-change test of step (4)
        s = 1.0 / np.hypot(a, b)
        vec = np.array([c * s, d * s, np.arctan2(b, a), s])
        change = np.linalg.norm(vec - prev) / max(np.linalg.norm(vec), 1e-12)
        prev = vec
        if change < epsilon or rho < epsilon or k >= max_iter:
            break
        w = w0 / (1.0 + (r / rho) ** 2)  # eq. 10
        if hard_reject:
            w[r > 3.0 * rho] = 0.0
    if hard_reject and rho > 0:
        w = np.where(r > 3.0 * rho, 0.0, w)
    if aperture is None:
        n, _ = normal_equations(ref, cur, w)
    else:
        n, _ = normal_equations_aperture(ref, rows, w, aperture)
    info = n / max(rho, 0.05) ** 2
    return RobustFit(theta=_theta(p), weights=w, residuals=r, rho=rho, iterations=k + 1, info=info)
