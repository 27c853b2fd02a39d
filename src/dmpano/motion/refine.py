"""Direct intensity refinement of the similarity over the centre band (dmpano's improvement).

Inverse-compositional Gauss-Newton (Baker & Matthews' formulation of Lucas-Kanade) on
the four similarity parameters plus an intensity offset. The template is the central
column band of the *current* frame, the strip the mosaic pastes (Fig. 2), weighted by
the centre-column Gaussian of eq. 12; the reference frame is warped onto it. The block
matcher brings the motion within a fraction of a pixel; this step removes what is left
of the quantisation and of the model error where the strips are taken.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import cv2
import numpy as np

from dmpano.geometry import affine_inverse
from dmpano.motion.robust import fast_median


@dataclass
class BandModel:
    """What the refinement precomputes once per frame (as the current frame) and level.

    Attributes
    ----------
    x0, x1 : int
        Column range ``[x0, x1)`` of the band in the level's pixels.
    tmpl : ndarray, shape (N,), float32
        Template intensities of the band, row-major.
    jac : ndarray, shape (5, N), float32
        Steepest-descent images ``grad T * dW/dp`` and 1 for the intensity offset, one
        row per parameter (contiguous rows: the weighted products stay in cache).
    weight : ndarray, shape (H_l, x1 - x0), float32
        Centre-column Gaussian ``h(u)`` (eq. 12) per band pixel.
    scale : float
        Level pixels per level-0 pixel (``2**-level``).
    cx, cy : float
        The level-0 image centre in this level's pixels.
    """

    x0: int
    x1: int
    tmpl: np.ndarray
    jac: np.ndarray
    weight: np.ndarray
    scale: float
    cx: float
    cy: float


#: the refinement stops when a step moves no point of the band by more than this (level
#: pixels); smaller steps are lost in the noise (bench)
STEP_PX = 0.005


@cache
def _band_grid(h: int, x0: int, x1: int, cx: float, cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Centred coordinates (u, v) of the band's pixels, (h, x1 - x0) float32 each (cached)."""
    uu = (np.arange(x0, x1, dtype=np.float32) - np.float32(cx))[None, :].repeat(h, 0)
    vv = (np.arange(h, dtype=np.float32) - np.float32(cy))[:, None].repeat(x1 - x0, 1)
    uu.flags.writeable = vv.flags.writeable = False
    return uu, vv


def band_model(grey: np.ndarray, level: int, band_frac: float, sigma_frac: float) -> BandModel:
    """Precompute the central band of a frame at one pyramid level.

    Parameters
    ----------
    grey : ndarray, shape (H_l, W_l), uint8
        The frame at ``level``.
    """
    h, w = grey.shape
    scale = 2.0**-level
    # centred coordinates of level 0 expressed at this level (x_l = x_0 / 2**l)
    cx = (w * 2**level - 1) / 2.0 * scale
    cy = (h * 2**level - 1) / 2.0 * scale
    half = max(4, round(band_frac * w / 2.0))
    x0, x1 = max(0, int(cx - half)), min(w, int(cx + half) + 1)
    lo, hi = max(0, x0 - 1), min(w, x1 + 1)  # gradients need a one-pixel margin
    g = grey[:, lo:hi].astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)[:, x0 - lo : x1 - lo]
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)[:, x0 - lo : x1 - lo]
    g = g[:, x0 - lo : x1 - lo]
    uu, vv = _band_grid(h, x0, x1, cx, cy)
    # d/dp of the increment D(u, v) = ((1+p0) u - p1 v + p2, p1 u + (1+p0) v + p3) at p = 0
    jac = np.stack([gx * uu + gy * vv, gy * uu - gx * vv, gx, gy, np.ones_like(gx)])
    weight = np.exp(-0.5 * (uu / (sigma_frac * w)) ** 2).astype(np.float32)
    return BandModel(
        x0=x0,
        x1=x1,
        tmpl=np.ascontiguousarray(g).reshape(-1),
        jac=jac.reshape(5, -1),
        weight=weight,
        scale=scale,
        cx=cx,
        cy=cy,
    )


def x_energy(model: BandModel) -> float:
    """The band's mean squared x gradient under its weight (grey levels per level pixel,
    squared): how much the band can say about a pan."""
    w = model.weight.reshape(-1)
    gx = model.jac[2]
    return float(np.dot(w, gx * gx) / max(float(w.sum()), 1e-12))


#: rows and columns of the cells that summarise where a band's information lies
INFO_CELLS = (8, 2)


def band_information(model: BandModel, wgt: np.ndarray) -> dict:
    """Where the refinement's information lay on the band: per cell of an
    :data:`INFO_CELLS` grid, the centroid of the weighted gradient energy and the 2 x 2
    structure tensor ``sum w g g^T`` (level-0 units).

    A similarity cannot follow a rotation's keystone across the band, so the similarity
    the band gives is the rotation's homography projected onto similarities *with these
    weights* (textured ground pulls it one way, sky not at all); the mosaic's rotation
    model undoes that projection (:func:`dmpano.mosaic.rotations.pair_rotations`).

    Parameters
    ----------
    model : BandModel
    wgt : ndarray, shape (N,), float32
        The final per-pixel weights of the fit.

    Returns
    -------
    dict
        ``points`` (P, 2) float64 centred level-0 coordinates, ``weights`` (P, 2, 2).
    """
    h = model.weight.shape[0]
    uu, vv = _band_grid(h, model.x0, model.x1, model.cx, model.cy)
    gx = model.jac[2]
    gy = model.jac[3]
    ny, nx = INFO_CELLS
    row = np.minimum((np.arange(h) * ny) // h, ny - 1)
    col = (np.arange(model.x0, model.x1) >= model.cx).astype(np.int64)
    cell = (row[:, None] * nx + col[None, :]).reshape(-1)
    w = wgt.astype(np.float64)
    e = w * (gx * gx + gy * gy)
    n = ny * nx
    tot = np.bincount(cell, e, n) + 1e-12
    u = np.bincount(cell, e * uu.reshape(-1), n) / tot
    v = np.bincount(cell, e * vv.reshape(-1), n) / tot
    t = np.empty((n, 2, 2))
    t[:, 0, 0] = np.bincount(cell, w * gx * gx, n)
    t[:, 0, 1] = t[:, 1, 0] = np.bincount(cell, w * gx * gy, n)
    t[:, 1, 1] = np.bincount(cell, w * gy * gy, n)
    s = model.scale
    # level pixels -> level-0 pixels: coordinates / s; a level-0 displacement d moves the
    # level image by s d, so the tensor scales by s^2
    return {"points": np.stack([u, v], axis=1) / s, "weights": t * s * s}


def _below(x: float) -> np.float32:
    """The largest float32 not above ``x``."""
    f = np.float32(x)
    return f if f <= x else np.nextafter(f, np.float32(0.0))


def refine_direct(
    model: BandModel,
    ref: np.ndarray,
    m_pix: np.ndarray,
    mask: np.ndarray | None,
    iters: int,
    rho_min: float = 5.0,
    prior: np.ndarray | None = None,
    info_out: dict | None = None,
) -> tuple[np.ndarray, float]:
    """Refine a level-0 pixel motion (current -> reference) on one level.

    Parameters
    ----------
    model : BandModel
        The current frame's band at this level.
    ref : ndarray, shape (H_l, W_l), float32
        The reference frame at the model's level.
    m_pix : ndarray, shape (3, 3)
        Motion current -> reference in level-0 pixel coordinates.
    mask : ndarray, shape (H_l, W_l), float32, or None
        Per-pixel weight on the *reference* (0 where blocks did not follow the motion).
    iters : int
        Most Gauss-Newton steps.
    rho_min : float
        Floor of the robust scale of the intensity residuals (grey levels), so that sensor
        noise and interpolation do not down-weight ordinary texture.
    prior : ndarray, shape (4, 4), optional
        Information of the starting motion in the increment's parameters (level 0): the
        block fit's. The band then only moves the motion along directions it determines
        better than the blocks did (a band of sky and water leaves rotation and scale to
        the blocks); without it the band alone decides.
    info_out : dict, optional
        Filled with where the band's information lay (see :func:`band_information`):
        ``points`` (P, 2) and ``weights`` (P, 2, 2), level-0 centred coordinates.

    Returns
    -------
    (ndarray (3, 3), float)
        The refined level-0 motion and the final mean absolute residual (grey levels).
    """
    s = model.scale
    sc = np.diag([s, s, 1.0])
    m = sc @ m_pix @ affine_inverse(sc)  # level pixels
    h, bw = model.weight.shape
    # band pixel (i, j) is current pixel (x0 + j, i)
    unshift = np.array([[1.0, 0.0, model.x0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    cent = np.array([[1.0, 0.0, -model.cx], [0.0, 1.0, -model.cy], [0.0, 0.0, 1.0]])
    cent_inv = affine_inverse(cent)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP  # dst(x) = src(A x)
    base = model.weight
    if mask is not None:
        base = base * cv2.warpAffine(
            mask, (m @ unshift)[:2], (bw, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
        )
    base = base.reshape(-1)
    mad = float("nan")
    bias = 0.0  # intensity offset between the frames, estimated with the motion
    reach = 0.5 * h  # a turn or scale step moves the band's ends by this much times it
    pri = np.zeros((5, 5))
    if prior is not None:
        tr = np.array([1.0, 1.0, 1.0 / s, 1.0 / s])  # level-0 -> level units per parameter
        pri[:4, :4] = prior * np.outer(tr, tr)
    acc = np.zeros(5)  # increments applied so far: the departure from the starting motion
    last_wgt = None
    for _ in range(iters):
        warped = cv2.warpAffine(
            ref,
            (m @ unshift)[:2],
            (bw, h),
            flags=flags,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1e4,
        )
        wv = warped.reshape(-1)
        err = wv - model.tmpl - np.float32(bias)
        valid = wv > -1.0
        nvalid = np.count_nonzero(valid)
        if nvalid < 16:
            break
        absr = np.abs(err[valid])
        mad = float(absr.mean())
        # per-pixel re-weighting in the form of eq. 10-11 (rho has a floor): pixels of an
        # object that moves differently (a walker on the centre band) stop pulling
        rho = rho_min
        # the scale has a floor: when more than half the residuals lie under it, so does
        # their median, and a count is far cheaper than the partition that finds it
        if 2 * np.count_nonzero(absr < _below(rho_min / 1.4826)) <= absr.size:
            rho = max(1.4826 * fast_median(absr), rho_min)
        wgt = err * np.float32(1.0 / rho)  # base / (1 + (err / rho)^2), in place
        np.multiply(wgt, wgt, out=wgt)
        wgt += np.float32(1.0)
        np.divide(base, wgt, out=wgt)
        wgt[~valid] = 0.0
        jw = model.jac * wgt  # (5, N)
        # intensity information in the prior's units: residual variance of the fit
        var = max(float(jw[4] @ (err * err)) / max(float(jw[4].sum()), 1e-9), 1e-6)
        last_wgt = wgt
        hess = (jw @ model.jac.T).astype(np.float64) / var + pri
        grad = (jw @ err).astype(np.float64) / var - pri @ acc
        try:
            dp = np.linalg.solve(hess, grad)
        except np.linalg.LinAlgError:
            break
        acc += dp
        bias += dp[4]
        # T(D(x)) ~ I(M x): the increment acts on the current (template) side, M <- M D^-1
        d = np.array([[1 + dp[0], -dp[1], dp[2]], [dp[1], 1 + dp[0], dp[3]], [0.0, 0.0, 1.0]])
        m = m @ cent_inv @ affine_inverse(d) @ cent
        if max(abs(dp[2]), abs(dp[3]), reach * abs(dp[0]), reach * abs(dp[1])) < STEP_PX:
            break
    if info_out is not None and last_wgt is not None:
        info_out.update(band_information(model, last_wgt))
    return affine_inverse(sc) @ m @ sc, mad
