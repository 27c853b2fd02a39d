"""The active contour of §4, steps (2)-(3): evenly spaced control points, an energy with
continuity, curvature and image terms, minimised by dynamic programming (Amini, Weymouth
& Jain 1990, the paper's ref. [17]).

Each pass lets every control point move to one of ``m = 2 r + 1`` positions along its
normal (a line search, as in Lai & Chin, ref. [18]) and finds the best combination over
the whole closed contour exactly: the curvature term couples three consecutive points, so
the recursion runs over pairs of states, ``m**2`` of them, with the first two points' pair
held fixed for each of its ``m**2`` values at once (the closing constraint). The
recursion loops over points, each step a minimum over all ``m**5`` (start, previous,
current, next) combinations, compiled with Numba (the energy terms are NumPy). The
current contour is always a candidate, so the energy never increases; passes stop when
no point moves. By default a pass holds two consecutive points where they are instead of
enumerating their pair (a 25th of the recursion; the pair held moves to the contour's
other side in the next pass) and the passes run whole in one compiled call
(:mod:`dmpano.dynamic.snake_kernels`): the same DAVIS F-measure on the five clips and the
same boundary F on the sprite sweep as the exact passes, at a fifth of their time.

Energy of the closed contour ``v_0 .. v_{n-1}`` (``d`` the mean spacing when placed)::

    E = sum_i  alpha   (|v_i - v_{i-1}| - d)**2 / d**2                  continuity
             + beta_i  |v_{i-1} - 2 v_i + v_{i+1}|**2 / d**2            curvature
             + E_img(v_i)                                               image

``beta_i`` is lowered where the initial outline turns sharply, so corners (a walker's
armpits, a star's tips) are not rounded off: the parameters follow from the spacing and
the curvature, as step (2) asks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def resample_closed(points: np.ndarray, spacing: float) -> np.ndarray:
    """Evenly spaced points along a closed polygon.

    Parameters
    ----------
    points : ndarray, shape (N, 2), float
        Polygon vertices (x, y), not repeating the first at the end.
    spacing : float
        Wanted arc length between consecutive output points (px).

    Returns
    -------
    ndarray, shape (M, 2), float64, ``M = max(3, round(perimeter / spacing))``.
    """
    p = np.asarray(points, dtype=np.float64)
    closed = np.vstack([p, p[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1]
    n = max(3, round(total / max(spacing, 1e-6)))
    s = np.linspace(0.0, total, n, endpoint=False)
    x = np.interp(s, arc, closed[:, 0])
    y = np.interp(s, arc, closed[:, 1])
    return np.column_stack([x, y])


def turning_angles(points: np.ndarray) -> np.ndarray:
    """Absolute turning angle (radians, in [0, pi]) of a closed polygon at each vertex."""
    p = np.asarray(points, dtype=np.float64)
    a = p - np.roll(p, 1, axis=0)
    b = np.roll(p, -1, axis=0) - p
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = (a * b).sum(axis=1)
    return np.abs(np.arctan2(cross, dot))


def normals(points: np.ndarray) -> np.ndarray:
    """Unit normals (N, 2) of a closed polygon (tangent from the two neighbours, turned 90°)."""
    t = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    nrm = np.column_stack([t[:, 1], -t[:, 0]])
    length = np.hypot(*nrm.T)[:, None]
    return nrm / np.maximum(length, 1e-9)


@dataclass(frozen=True)
class SnakeParams:
    """The energy's parameters, fixed when the contour is placed.

    Attributes
    ----------
    spacing : float
        ``d``, the mean control-point spacing (px).
    alpha : float
        Continuity weight.
    beta : ndarray, shape (N,)
        Curvature weight per control point.
    radius : int
        ``r``: candidate offsets ``-r .. r`` px along the normal per pass.
    """

    spacing: float
    alpha: float
    beta: np.ndarray
    radius: int = 2

    @staticmethod
    def automatic(
        points: np.ndarray,
        spacing: float,
        alpha: float = 0.5,
        beta: float = 0.5,
        corner_angle_deg: float = 35.0,
        radius: int = 2,
    ) -> SnakeParams:
        """Parameters from the spacing and the outline's curvature (step 2 of §4).

        ``beta_i = beta / (1 + (theta_i / theta_c)**2)`` with ``theta_i`` the turning angle
        at point i (smoothed over its neighbours) and ``theta_c = corner_angle_deg``.
        """
        th = turning_angles(points)
        th = (np.roll(th, 1) + 2.0 * th + np.roll(th, -1)) / 4.0
        tc = np.radians(corner_angle_deg)
        return SnakeParams(
            spacing=float(spacing),
            alpha=float(alpha),
            beta=beta / (1.0 + (th / tc) ** 2),
            radius=int(radius),
        )


def sample(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear samples (float64) of a float32 (H, W) image at points ``xy`` (..., 2),
    the points clamped to the image (its edges replicate). Exact arithmetic, as the
    compiled passes of :mod:`dmpano.dynamic.snake_kernels` compute it (OpenCV's remap
    rounds the weights to 1/32 px), so their energies and :func:`contour_energy` agree."""
    h, w = image.shape
    x = np.clip(xy[..., 0], 0.0, w - 1.0)
    y = np.clip(xy[..., 1], 0.0, h - 1.0)
    x0 = np.floor(x).astype(np.intp)
    y0 = np.floor(y).astype(np.intp)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    img = image.astype(np.float64, copy=False)
    top = img[y0, x0] * (1.0 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1.0 - fx) + img[y1, x1] * fx
    return top * (1.0 - fy) + bottom * fy


def _terms(cand: np.ndarray, emap: np.ndarray, params: SnakeParams):
    """Unary (n, m), pair (n, m, m) and triple (n, m, m, m) energies of candidate sets.

    ``cand`` (n, m, 2): candidate positions of each point. ``pair[i, p, q]``: continuity
    between point i-1 at candidate p and point i at q. ``trip[i, p, q, r]``: curvature at
    point i with i-1 at p, i at q and i+1 at r.
    """
    d = params.spacing
    unary = sample(emap, cand)
    # x and y apart: the same sums as over a trailing axis of two, without NumPy's
    # reductions over it (a third of the time; the snake's largest cost on real clips)
    cx, cy = cand[..., 0], cand[..., 1]
    px, py = np.roll(cx, 1, axis=0), np.roll(cy, 1, axis=0)
    nx, ny = np.roll(cx, -1, axis=0), np.roll(cy, -1, axis=0)
    gap = np.hypot(cx[:, None, :] - px[:, :, None], cy[:, None, :] - py[:, :, None])
    pair = params.alpha * (gap - d) ** 2 / d**2
    sx = px[:, :, None, None] - 2.0 * cx[:, None, :, None] + nx[:, None, None, :]
    sy = py[:, :, None, None] - 2.0 * cy[:, None, :, None] + ny[:, None, None, :]
    trip = params.beta[:, None, None, None] * (sx * sx + sy * sy) / d**2
    return unary, pair, trip


def contour_energy(points: np.ndarray, emap: np.ndarray, params: SnakeParams) -> float:
    """Total energy of a closed contour (N, 2) on the image-energy map ``emap`` (H, W)."""
    unary, pair, trip = _terms(np.asarray(points, np.float64)[:, None, :], emap, params)
    return float(unary.sum() + pair.sum() + trip.sum())


def dp_step(cand: np.ndarray, emap: np.ndarray, params: SnakeParams) -> tuple[np.ndarray, float]:
    """The exact minimum of the energy over a closed contour's candidate sets.

    Parameters
    ----------
    cand : ndarray, shape (n, m, 2)
        Candidate positions of each of the n >= 3 control points.

    Returns
    -------
    (ndarray (n,) int, float)
        The chosen candidate of every point and the minimum energy.
    """
    unary, pair, trip = _terms(cand, emap, params)
    step = pair + unary[:, None, :]  # (n, q, r): entering point i at r from q
    x, energy = _compiled()(np.ascontiguousarray(unary), pair, trip, step)
    return x, float(energy)


def dp_step_held(
    cand: np.ndarray, emap: np.ndarray, params: SnakeParams, start: int, held: int
) -> tuple[np.ndarray, float]:
    """The exact minimum of the energy over a closed contour's candidate sets with two
    consecutive points held at one candidate: points ``start`` and ``start + 1`` (mod n)
    stay at candidate ``held``. A closed contour's recursion then runs over ``m**2``
    states instead of ``m**4`` (the start pair need not be enumerated), and the energy
    terms are computed inside the compiled loop rather than as (n, m, m, m) arrays.

    Parameters
    ----------
    cand : ndarray, shape (n, m, 2)
        Candidate positions of each of the n >= 3 control points (x, y).
    start, held : int
        The first held point and the candidate both held points keep.

    Returns
    -------
    (ndarray (n,) int, float)
        The chosen candidate of every point (in the contour's own order) and the energy.
    """
    n = len(cand)
    order = (np.arange(n) + start) % n
    c = np.ascontiguousarray(cand[order])
    unary = np.ascontiguousarray(sample(emap, c))
    beta = np.ascontiguousarray(params.beta[order], dtype=np.float64)
    from dmpano.dynamic import snake_kernels  # Numba, compiled on first use

    x, energy = snake_kernels.dp_held(
        unary, c[..., 0].copy(), c[..., 1].copy(), beta, params.alpha, params.spacing, held
    )
    out = np.empty(n, np.int64)
    out[order] = x
    return out, float(energy)


_KERNEL = None


def _compiled():
    """:func:`_dp_closed` compiled (Numba imported on first use: the other commands start
    without it; the machine code is cached beside the module after the first build)."""
    global _KERNEL
    if _KERNEL is None:
        import numba

        _KERNEL = numba.njit(cache=True, nogil=True)(_dp_closed)
    return _KERNEL


def _dp_closed(unary, pair, trip, step):
    """The recursion of :func:`dp_step` (Amini et al.): a loop over the points, each step a
    minimum over the previous point's candidate for every (start pair, point i-1, point i)
    state; NumPy could do each step but not the chain of them without one call per point,
    and the steps are small (``m**5`` sums), so the calls, not the sums, were the cost.

    ``S[s, p, q]``: the least energy of points 0..i with the start pair (x_0, x_1) = s and
    (x_{i-1}, x_i) = (p, q). Ties go to the lowest index, as ``argmin`` would.
    """
    n, m = unary.shape
    mm = m * m
    S = np.full((mm, m, m), np.inf)
    for s in range(mm):
        a, b = s // m, s % m
        S[s, a, b] = unary[0, a] + unary[1, b] + pair[1, a, b]
    nxt = np.empty_like(S)
    back = np.empty((n, mm, m, m), np.int64)
    for i in range(2, n):
        for s in range(mm):
            for q in range(m):
                for r in range(m):
                    best, arg = np.inf, 0
                    for p in range(m):
                        v = S[s, p, q] + trip[i - 1, p, q, r]
                        if v < best:
                            best, arg = v, p
                    nxt[s, q, r] = best + step[i, q, r]
                    back[i, s, q, r] = arg
        S, nxt = nxt, S
    # closing: the curvature at x_{n-1} and x_0, the continuity from x_{n-1} to x_0
    best, bs, bp, bq = np.inf, 0, 0, 0
    for s in range(mm):
        a, b = s // m, s % m
        for p in range(m):
            for q in range(m):
                v = S[s, p, q] + (trip[n - 1, p, q, a] + pair[0, q, a] + trip[0, q, a, b])
                if v < best:
                    best, bs, bp, bq = v, s, p, q
    x = np.empty(n, np.int64)
    x[n - 1], x[n - 2] = bq, bp
    for i in range(n - 1, 1, -1):
        x[i - 2] = back[i, bs, x[i - 1], x[i]]
    return x, best


@dataclass
class SnakeResult:
    """Outcome of :func:`minimise`.

    Attributes
    ----------
    points : ndarray, shape (N, 2), float64
        The final contour (x, y).
    energies : list of float
        Energy before the first pass and after every pass (never increasing).
    iterations : int
        Passes run.
    converged : bool
        The last pass moved no point.
    """

    points: np.ndarray
    energies: list
    iterations: int
    converged: bool


def minimise(
    points: np.ndarray,
    emap: np.ndarray,
    params: SnakeParams,
    max_iter: int = 40,
    exact: bool = False,
) -> SnakeResult:
    """Move a closed contour to a minimum of the energy by repeated DP passes (step 3).

    Parameters
    ----------
    points : ndarray, shape (N, 2), N >= 3
        Initial control points (x, y) in ``emap``'s pixels, evenly spaced.
    emap : ndarray, shape (H, W), float32
        Image energy (low on the boundary sought).
    params : SnakeParams
    max_iter : int
        Most passes.
    exact : bool
        Each pass the exact minimum over every point's candidates (:func:`dp_step`);
        else two consecutive points are held where they are, the pair held alternating
        between opposite sides of the contour from pass to pass (:func:`dp_step_held`,
        a 25th of the recursion), and the contour has converged when two passes in a
        row move no point.
    """
    p = np.asarray(points, dtype=np.float64).copy()
    r = params.radius
    if not exact:
        from dmpano.dynamic import snake_kernels  # Numba, compiled on first use

        # every pass in one compiled call: the passes are small, so NumPy's per-call
        # overhead (candidates, samples, reordering) cost more than the recursion
        p, energies, it, converged = snake_kernels.minimise_held(
            p,
            np.ascontiguousarray(emap, np.float32),
            np.ascontiguousarray(params.beta, np.float64),
            float(params.alpha),
            float(params.spacing),
            int(r),
            int(max_iter),
        )
        return SnakeResult(
            points=p,
            energies=[float(e) for e in energies],
            iterations=int(it),
            converged=bool(converged),
        )
    offs = np.arange(-r, r + 1, dtype=np.float64)
    energies = [contour_energy(p, emap, params)]
    converged = False
    it = 0
    h, w = emap.shape
    lo, hi = np.array([0.0, 0.0]), np.array([w - 1.0, h - 1.0])
    while it < max_iter:
        cand = p[:, None, :] + offs[None, :, None] * normals(p)[:, None, :]
        cand = np.clip(cand, lo, hi)
        cand[:, r] = p  # the current position exactly: the energy cannot rise
        x, e = dp_step(cand, emap, params)
        it += 1
        if np.all(x == r) or e >= energies[-1]:
            converged = True
            break
        p = cand[np.arange(len(p)), x]
        energies.append(e)
    return SnakeResult(points=p, energies=energies, iterations=it, converged=converged)
