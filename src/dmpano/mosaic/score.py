"""Scoring a panorama against the true cylinder of a synthetic sweep (tests, bench, demo).

One global alignment, then local offsets of column tiles across the whole width (phase
correlation of each tile with the truth): their spread shows drift or a step at the
closure; the PSNR over the pixels both images cover shows the rest.

The global alignment is a rotation of the whole sphere: a scale from the widths, the
offset that best aligns the two images (phase correlation) and, because images alone
cannot tell a tilted turning axis from a wobble that rises and falls once per turn, the
tilt of the axis -- on a cylinder, to first order, a vertical offset ``b cos(yaw) +
c sin(yaw)``, fitted to the tiles' offsets and removed from them (``tilt_px`` reports it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PanoramaScore:
    """Panorama vs the true cylinder.

    Attributes
    ----------
    scale : float
        Width ratio true / ours applied before the comparison.
    offset : (float, float)
        Global offset (columns, rows) found after scaling.
    local_dx, local_dy : ndarray (K,)
        Residual offset of each column tile after the global alignment (px); NaN along
        an axis the truth's tile has no texture across (:data:`MIN_AXIS_ENERGY`).
    psnr_db : float
        Over the pixels valid in both images.
    wrap_dx, wrap_dy : float
        Offset between the panorama's last and first tiles across the seam, measured on
        the panorama alone (a seamless wrap has ~0).
    tilt_px : float
        Amplitude of the once-per-turn vertical offset removed as the axis tilt.
    """

    scale: float
    offset: tuple[float, float]
    local_dx: np.ndarray
    local_dy: np.ndarray
    psnr_db: float
    wrap_dx: float
    wrap_dy: float
    tilt_px: float = 0.0

    @property
    def spread(self) -> float:
        """Largest spread (max - min) of the local offsets, x or y, px (inf when no tile
        could be compared: the panorama is nothing like the truth)."""
        x, y = _finite(self.local_dx), _finite(self.local_dy)
        if len(x) == 0 or len(y) == 0:
            return float("inf")
        return float(max(np.ptp(x), np.ptp(y)))

    def summary(self) -> str:
        x, y = _finite(self.local_dx), _finite(self.local_dy)
        if len(x) == 0 or len(y) == 0:
            return f"width scale {self.scale:.4f}, no tile matches the truth"
        return (
            f"width scale {self.scale:.4f}, local offset spread {self.spread:.2f} px "
            f"(x {np.ptp(x):.2f} over {len(x)} tiles, y {np.ptp(y):.2f} over {len(y)}), "
            f"PSNR {self.psnr_db:.1f} dB, wrap ({self.wrap_dx:.2f}, {self.wrap_dy:.2f}) px, "
            f"axis tilt {self.tilt_px:.2f} px"
        )


#: mean squared grey gradient (grey levels² / px²) along an axis below which a tile's
#: offset along it is not measured (the natural panoramas' tiles: 11.7 at least; the
#: test-sphere grid's: 0.02-0.07 without a vertical line, 1.1-2.3 with a label or a
#: line's end, read 10-96 px off)
MIN_AXIS_ENERGY = 5.0


def _axis_energy(a: np.ndarray) -> tuple[float, float]:
    """Mean squared x and y gradients of ``a`` (H, W) float32, weighted by the Hanning
    window the phase correlation of :func:`_shift` applies (a line at the tile's edge
    does not hold its offset)."""
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    gy, gx = np.gradient(a)
    total = float(win.sum())
    return float((gx * gx * win).sum()) / total, float((gy * gy * win).sum()) / total


def _finite(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v[np.isfinite(v)]


def _grey(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return g.astype(np.float32)


def _fast_even(n: int) -> int:
    """The largest even m <= n that the DFT takes as it is (no padding)."""
    m = n - (n % 2)
    while m > 2 and cv2.getOptimalDFTSize(m) != m:
        m -= 2
    return max(m, 1)


def _shift(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(dx, dy) such that b(x) ~ a(x - d), by phase correlation.

    Both are cropped to sizes the DFT does not pad: OpenCV 5.1's ``phaseCorrelate`` is off
    by half a pixel along an axis it pads to an odd length (identical images give 0.5).
    """
    h, w = _fast_even(a.shape[0]), _fast_even(a.shape[1])
    y0, x0 = (a.shape[0] - h) // 2, (a.shape[1] - w) // 2
    a = np.ascontiguousarray(a[y0 : y0 + h, x0 : x0 + w])
    b = np.ascontiguousarray(b[y0 : y0 + h, x0 : x0 + w])
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, win)
    # its sub-pixel peak is biased (0.3 px reads as about 0.47): finish with least squares
    # on the gradients (Lucas-Kanade), shifting b back by the estimate each round
    gy, gx = np.gradient(a)
    k = 4 + int(max(abs(dx), abs(dy)))  # border lost to the shift
    inner = (slice(k, -k), slice(k, -k))
    if a.shape[0] <= 2 * k + 4 or a.shape[1] <= 2 * k + 4:
        return dx, dy
    g = np.stack([gx[inner].ravel(), gy[inner].ravel()], axis=1).astype(np.float64)
    gtg = g.T @ g
    if np.linalg.cond(gtg) > 1e8:
        return dx, dy
    px, py = dx, dy
    for _ in range(5):
        m = np.float32([[1, 0, -dx], [0, 1, -dy]])
        back = cv2.warpAffine(b, m, b.shape[::-1], flags=cv2.INTER_CUBIC)
        e = (back[inner] - a[inner]).ravel().astype(np.float64)
        r = -np.linalg.solve(gtg, g.T @ e)
        dx, dy = dx + float(r[0]), dy + float(r[1])
        if max(abs(dx - px), abs(dy - py)) > 2.0:
            # the least squares only remove the peak's sub-pixel bias; running further,
            # they left the correlation's basin (images a few tens of pixels apart)
            return px, py
        if np.abs(r).max() < 1e-3:
            break
    return dx, dy


def _covered(a: np.ndarray, b: np.ndarray, black: int = 0) -> np.ndarray:
    """Pixels covered in both images, eroded so interpolation at the edges does not count."""
    both = (a.max(axis=2) > black) & (b.max(axis=2) > black)
    return cv2.erode(both.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)


def score_panorama(
    ours: np.ndarray,
    truth: np.ndarray,
    tile: int = 128,
    valid_frac: float = 0.8,
    align_tilt: bool = True,
    black_level: int = 0,
    horizon: float | None = None,
) -> PanoramaScore:
    """Compare a 360° panorama with the true cylinder.

    Parameters
    ----------
    ours, truth : ndarray (H, W, 3) uint8
        Black (all-zero) pixels count as not covered.
    tile : int
        Width of the column tiles of the local offsets (in the truth's pixels).
    valid_frac : float
        Tiles where fewer pixels than this are covered are skipped.
    align_tilt : bool
        Remove the once-per-turn vertical offset of an axis tilt (see the module docstring).
    black_level : int
        Pixels of ``ours`` whose channels are all at or below this count as not covered
        (a JPEG's uncovered black is not exactly 0).
    horizon : float, optional
        The truth's horizon row (the centre of the tilt rotation); default its middle row.
    """
    tw = truth.shape[1]
    scale = tw / ours.shape[1]
    ours_s = cv2.resize(ours, (tw, round(ours.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    ga, gb = _grey(truth), _grey(ours_s)
    h = max(ga.shape[0], gb.shape[0])  # common height: pad the shorter one
    pa = np.zeros((h, tw), np.float32)
    pb = np.zeros((h, tw), np.float32)
    pa[: ga.shape[0]] = ga
    pb[: gb.shape[0]] = gb
    dx, dy = _shift(pa, pb)
    wrapped = np.concatenate([ours_s, ours_s, ours_s], axis=1)
    hz = (truth.shape[0] - 1) / 2.0 if horizon is None else float(horizon)
    # The whole-image correlation can be pulled off by the uncovered borders (seen: 12 px
    # on a 1280x720 sweep), so the tiles refine it: the offsets' constant part (and, with
    # align_tilt, their once-per-turn part, the axis tilt) is the global rotation, taken
    # out and measured again until it stops changing. What remains is the local error.
    coef = np.zeros(2)
    for _ in range(4):
        al = _aligned(wrapped, truth.shape, dx, dy, coef, hz)
        both, ldx, ldy, yaws = _tiles(al, truth, tile, valid_frac, black_level)
        ldy_arr, has_y = np.array(ldy), np.isfinite(ldy)
        if len(_finite(ldx)) < 3 or has_y.sum() < 3:
            break
        step_x = float(np.median(_finite(ldx)))
        ldy_arr = ldy_arr[has_y]
        if align_tilt and has_y.sum() >= 6:
            y = np.array(yaws)[has_y]
            basis = np.column_stack([np.ones_like(y), np.cos(y), np.sin(y)])
            fit = np.linalg.lstsq(basis, ldy_arr, rcond=None)[0]
            step_y, step_t = float(fit[0]), fit[1:]
        else:
            step_y, step_t = float(np.median(ldy_arr)), np.zeros(2)
        dx, dy, coef = dx + step_x, dy + step_y, coef + step_t
        if max(abs(step_x), abs(step_y), float(np.abs(step_t).max())) < 0.02:
            break
    al = _aligned(wrapped, truth.shape, dx, dy, coef, hz)
    both, ldx, ldy, _ = _tiles(al, truth, tile, valid_frac, black_level)
    diff = truth.astype(np.float32)[both] - al.astype(np.float32)[both]
    mse = float((diff**2).mean()) if diff.size else float("inf")
    psnr = 10 * np.log10(255.0**2 / max(mse, 1e-9)) if np.isfinite(mse) else 0.0
    # the wrap: the aligned panorama's last tile continued by its first, against the truth's
    lr = np.concatenate([al[:, -tile:], al[:, :tile]], axis=1)
    tr = np.concatenate([truth[:, -tile:], truth[:, :tile]], axis=1)
    rws = np.flatnonzero(_covered(lr, tr).all(axis=1))
    wdx = wdy = float("nan")
    if len(rws) > 32:
        rr = slice(rws[0], rws[-1] + 1)
        wdx, wdy = _shift(_grey(tr)[rr], _grey(lr)[rr])
    return PanoramaScore(
        scale=scale,
        offset=(dx, dy),
        local_dx=np.array(ldx),
        local_dy=np.array(ldy),
        psnr_db=float(psnr),
        wrap_dx=float(wdx),
        wrap_dy=float(wdy),
        tilt_px=float(np.hypot(*coef)),
    )


def _aligned(wrapped, shape, dx, dy, coef, horizon):
    """Ours (three turns side by side) shifted back by (dx, dy) onto one turn of the truth,
    then turned back by the axis tilt ``coef`` (see :func:`_untilt`)."""
    th, tw = shape[:2]
    m3 = np.float32([[1, 0, -dx - tw], [0, 1, -dy]])
    al = cv2.warpAffine(wrapped, m3, (tw, th), flags=cv2.INTER_LINEAR)
    return al if not np.any(coef) else _untilt(al, coef, horizon)


def _tiles(al, truth, tile, valid_frac, black_level):
    """Coverage of both, and the offsets (and yaws) of the column tiles of ``al``."""
    tw = truth.shape[1]
    both = _covered(truth, al, black_level)
    ta, tb = _grey(truth), _grey(al)
    ldx, ldy, yaws = [], [], []
    for x0 in range(0, tw - tile + 1, tile):
        sl = slice(x0, x0 + tile)
        # a drifting tilt leaves a tile covered over a frame's height, not the cylinder's
        # (288 of 424 rows on the hard sweeps): half the coverage asked for is enough
        if both[:, sl].mean() < valid_frac * 0.5:
            continue
        rows = np.flatnonzero(both[:, sl].all(axis=1))
        if len(rows) < 32:
            continue
        r = slice(rows[0], rows[-1] + 1)
        ddx, ddy = _shift(ta[r, sl], tb[r, sl])
        # an axis along which the truth's tile has no texture cannot be measured (a tile
        # of test-sphere.jpg holding only a horizontal line on smooth gradients: its x
        # offset was any value, a "spread" of 200 px)
        ex, ey = _axis_energy(ta[r, sl])
        ldx.append(ddx if ex >= MIN_AXIS_ENERGY else np.nan)
        ldy.append(ddy if ey >= MIN_AXIS_ENERGY else np.nan)
        yaws.append(2 * np.pi * (x0 + tile / 2) / tw)
    return both, ldx, ldy, yaws


def _untilt(al: np.ndarray, coef: np.ndarray, horizon: float) -> np.ndarray:
    """Resample a 360° cylinder (its column x at yaw 2 pi x / W, radius W / 2 pi) through
    the small rotation of the sphere that offsets its rows by ``coef[0] cos(yaw) + coef[1]
    sin(yaw)`` pixels at the horizon row."""
    th, tw = al.shape[:2]
    f = tw / (2 * np.pi)
    wx, wz = -coef[0] / f, coef[1] / f  # (w x d)_y = wz sin(yaw) - wx cos(yaw)
    k = np.array([[0.0, -wz, 0.0], [wz, 0.0, -wx], [0.0, wx, 0.0]])
    th_ = float(np.hypot(wx, wz))
    r = (
        np.eye(3) + k
        if th_ < 1e-12
        else (np.eye(3) + np.sin(th_) / th_ * k + (1 - np.cos(th_)) / th_**2 * (k @ k))
    )
    yaw = 2 * np.pi * np.arange(tw) / tw
    v = (np.arange(th) - horizon) / f
    d = np.stack(np.broadcast_arrays(np.sin(yaw)[None], v[:, None], np.cos(yaw)[None]), -1)
    e = d @ r.T
    mx = (np.mod(np.arctan2(e[..., 0], e[..., 2]), 2 * np.pi) * f).astype(np.float32)
    my = (horizon + f * e[..., 1] / np.hypot(e[..., 0], e[..., 2])).astype(np.float32)
    return cv2.remap(al, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
