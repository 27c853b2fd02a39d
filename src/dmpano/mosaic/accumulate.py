"""Accumulated transforms of the mosaic (eq. 19-20) and exposure gains."""

from __future__ import annotations

import numpy as np

from dmpano.geometry import Similarity, centring


def fill_failed(to_prev: np.ndarray, ok: np.ndarray, width: int, height: int) -> np.ndarray:
    """Replace the motion of pairs that could not be registered by the mean of their nearest
    registered neighbours (two on each side), so the chain of eq. 19 does not break.

    Parameters
    ----------
    to_prev : ndarray, shape (N, 3, 3)
        Pixel motions frame t -> t-1 (entry 0 ignored).
    ok : ndarray, shape (N,), bool
        Which entries were registered (entry 0 ignored).
    """
    out = to_prev.copy()
    good = np.flatnonzero(ok[1:]) + 1
    if len(good) == 0:
        return out
    for t in np.flatnonzero(~ok[1:]) + 1:
        near = good[np.argsort(np.abs(good - t))[:4]]
        theta = np.mean(
            [Similarity.from_pixel_matrix(to_prev[k], width, height).as_tuple() for k in near],
            axis=0,
        )
        out[t] = Similarity(*theta).pixel_matrix(width, height)
    return out


def accumulate(to_prev: np.ndarray) -> np.ndarray:
    """``P_t``, frame t pixel -> frame 0 (mosaic) pixel, eq. 19.

    The paper writes ``P_t = M_t P_{t-1}``; with matrices acting on column vectors the
    order that maps frame t to frame 0 is ``P_t = P_{t-1} M_t``.

    Returns
    -------
    ndarray, shape (N, 3, 3), float64
    """
    p = np.empty_like(to_prev)
    p[0] = np.eye(3)
    for t in range(1, len(to_prev)):
        p[t] = p[t - 1] @ to_prev[t]
    return p


def accumulate_gains(gains: np.ndarray) -> np.ndarray:
    """Exposure of every frame relative to frame 0's: multiplying frame t by the result
    brings it to frame 0's exposure (``gains[t]`` is reference / current of pair t)."""
    g = np.asarray(gains, dtype=np.float64).copy()
    g[0] = 1.0
    return np.cumprod(g)


def solve_gains(pair_gains: np.ndarray, ratios: dict[tuple[int, int], float]) -> np.ndarray:
    """Exposure of every frame relative to frame 0's from every overlap's ratio at once.

    ``log g_i - log g_j = log ratios[(i, j)]`` (``ratios[(i, j)]`` is mean(frame j) /
    mean(frame i) over their overlap, so ``g_i = g_j * ratio``, eq. 19 read as a graph)
    for the pairs, the long links and the closing match, solved by linear least squares
    with ``g_0 = 1``; a pair with no ratio keeps its own from ``pair_gains`` (the
    chain's, eq. 19). A chain accumulates every pair's error; a closed graph spreads it.

    Parameters
    ----------
    pair_gains : ndarray, shape (N,)
        ``pair_gains[t]``: reference / current of pair (t, t - 1), as in
        :func:`accumulate_gains` (``pair_gains[0]`` is ignored).
    ratios : dict (i, j) -> float
        Measured ratios, ``i != j`` both in ``[0, N)``; non-positive or non-finite ones
        are ignored.

    Returns
    -------
    ndarray, shape (N,), float64
        The factor that brings each frame to frame 0's exposure (``[0] == 1``).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.linalg import lsqr

    n = len(pair_gains)
    if n < 2:
        return np.ones(n)
    eqs = {k: v for k, v in ratios.items() if np.isfinite(v) and v > 0 and k[0] != k[1]}
    for t in range(1, n):
        if (t, t - 1) not in eqs and (t - 1, t) not in eqs:
            eqs[(t, t - 1)] = float(pair_gains[t]) if pair_gains[t] > 0 else 1.0
    keys = list(eqs)
    rows = np.repeat(np.arange(len(keys)), 2)
    cols = np.array([c for i, j in keys for c in (i, j)])
    vals = np.tile([1.0, -1.0], len(keys))
    rhs = np.log([eqs[k] for k in keys])
    keep = cols != 0  # frame 0 is the reference: its unknown is not solved for
    a = coo_matrix((vals[keep], (rows[keep], cols[keep] - 1)), shape=(len(keys), n - 1))
    x = lsqr(a.tocsr(), rhs, atol=1e-12, btol=1e-12)[0]
    return np.exp(np.concatenate([[0.0], x]))


def to_cylindrical(
    m_pix: np.ndarray, focal: float, width: int, height: int, rigid: bool = True
) -> np.ndarray:
    """A pair motion re-expressed between the frames' cylindrical projections.

    For a pinhole camera panning by ``g``, the current frame's central column lands at
    ``f tan g`` in the previous frame, magnified by ``1 / cos g``: the pair's similarity
    rightly carries the scale ``cos g``, but chained over a turn those scales compound to
    ``exp(sum g**2 / 2)`` (12 % over 180 frames of 2°) and stretch the mosaic. On the
    cylinder the frames' central columns are ``f g`` apart and equally scaled, so the
    centre's displacement becomes an arc length and the perspective scale is divided out.

    Parameters
    ----------
    m_pix : ndarray, shape (3, 3) or (N, 3, 3)
        Similarities in pixel coordinates (current -> previous).
    focal : float
        Focal length in pixels.
    rigid : bool
        Keep only the rotation of the linear part: on the cylinder a frame's central column
        has the scale of every other's unless the camera zooms, and the pairs' small scale
        errors would otherwise random-walk through the chain (1 % over a turn) and stretch
        the panorama unevenly. Zoomed stretches are the multi-resolution stage's.
    """
    c = centring(width, height)
    cinv = np.linalg.inv(c)
    ms = np.asarray(m_pix, dtype=np.float64)
    single = ms.ndim == 2
    ms = ms[None] if single else ms
    out = np.empty_like(ms)
    for k, m in enumerate(ms):
        mc = c @ m @ cinv
        tx, ty = mc[0, 2], mc[1, 2]
        g = np.arctan2(tx, focal)
        # the centre's horizontal position on the cylinder: an arc, not a tangent
        mc2 = mc.copy()
        lin = mc[:2, :2]
        mc2[:2, :2] = lin / np.sqrt(abs(np.linalg.det(lin))) if rigid else lin * np.cos(g)
        mc2[0, 2] = focal * g
        mc2[1, 2] = ty * np.cos(g)
        out[k] = cinv @ mc2 @ c
    return out[0] if single else out


#: the estimates of a focal length must agree this well (interquartile range / median)
FOCAL_SPREAD_MAX = 0.15


def _focal_from_scales(values: list[float], width: int, minimum: int) -> float | None:
    """The median of per-pair focal lengths, or None when there are too few, they disagree
    (their interquartile range is over :data:`FOCAL_SPREAD_MAX` of the median: a flat or
    zooming scene, lens distortion, a walking operator) or the field of view is absurd."""
    if len(values) < minimum:
        return None
    v = np.asarray(values)
    f = float(np.median(v))
    q1, q3 = np.percentile(v, [25, 75])
    if (q3 - q1) > FOCAL_SPREAD_MAX * f:
        return None
    hfov = 2 * np.degrees(np.arctan(width / (2 * f)))
    return f if 15.0 <= hfov <= 150.0 else None


def _pan_scale_focal(m: np.ndarray, c: np.ndarray, min_tu: float) -> float | None:
    """``f`` from one similarity's pan-induced scale ``s = f / sqrt(f**2 + Tu**2)``."""
    th = Similarity.from_matrix(c @ m @ np.linalg.inv(c))
    tu = abs(th.tu)
    if tu < min_tu or not 0.8 < th.s < 1.0:
        return None
    return tu * th.s / np.sqrt(1.0 - th.s**2)


def estimate_focal(to_prev: np.ndarray, ok: np.ndarray, width: int, height: int) -> float | None:
    """Focal length from the pan-induced scale of the pairs, ``s = f / sqrt(f**2 + Tu**2)``
    (see :func:`to_cylindrical`): the median over pairs that pan at least 4 px, or None when
    it is implausible or the pairs disagree (see :func:`_focal_from_scales`). Between
    neighbours the scale is 1 to a few 1e-4, near the engine's noise: prefer
    :func:`estimate_focal_links`."""
    c = centring(width, height)
    vals = []
    for m, good in zip(to_prev[1:], ok[1:], strict=True):
        if good:
            f = _pan_scale_focal(m, c, 4.0)
            if f is not None:
                vals.append(f)
    return _focal_from_scales(vals, width, 10)


def estimate_focal_links(links: list[tuple], width: int, height: int) -> float | None:
    """Focal length from the pan-induced scale of the long links (frames a fifth of a frame
    width of pan apart, or more), where it is some 2 % instead of a few 1e-4: 1-2 % low on
    the synthetic sweeps (the band's similarity reads the scale a little low), and None on
    footage where the estimates disagree (on the real clips here: flat pans, walking).

    Parameters
    ----------
    links : list of (i, j, m, ...)
        ``m`` the pixel similarity frame i -> frame j.
    """
    c = centring(width, height)
    vals = [f for f in (_pan_scale_focal(lk[2], c, 0.1 * width) for lk in links) if f]
    return _focal_from_scales(vals, width, 10)
