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
        Residual offset of each column tile after the global alignment (px).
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
        """Largest spread (max - min) of the local offsets, x or y, px."""
        return float(max(np.ptp(self.local_dx), np.ptp(self.local_dy)))

    def summary(self) -> str:
        return (
            f"width scale {self.scale:.4f}, local offset spread {self.spread:.2f} px "
            f"(x {np.ptp(self.local_dx):.2f}, y {np.ptp(self.local_dy):.2f}), "
            f"PSNR {self.psnr_db:.1f} dB, wrap ({self.wrap_dx:.2f}, {self.wrap_dy:.2f}) px, "
            f"axis tilt {self.tilt_px:.2f} px"
        )


def _grey(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return g.astype(np.float32)


def _shift(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(dx, dy) such that b(x) ~ a(x - d), by phase correlation."""
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, win)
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
    """
    tw, th = truth.shape[1], truth.shape[0]
    scale = tw / ours.shape[1]
    ours_s = cv2.resize(ours, (tw, round(ours.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    ga, gb = _grey(truth), _grey(ours_s)
    h = max(ga.shape[0], gb.shape[0])  # common height: pad the shorter one
    pa = np.zeros((h, tw), np.float32)
    pb = np.zeros((h, tw), np.float32)
    pa[: ga.shape[0]] = ga
    pb[: gb.shape[0]] = gb
    dx, dy = _shift(pa, pb)
    # bring ours onto the truth: undo (dx, dy), wrapping horizontally
    wrapped = np.concatenate([ours_s, ours_s, ours_s], axis=1)
    m3 = np.float32([[1, 0, -dx - tw], [0, 1, -dy]])
    al = cv2.warpAffine(wrapped, m3, (tw, th), flags=cv2.INTER_LINEAR)
    both = _covered(truth, al, black_level)
    ta, tb = _grey(truth), _grey(al)
    ldx, ldy, yaws = [], [], []
    for x0 in range(0, tw - tile + 1, tile):
        sl = slice(x0, x0 + tile)
        if both[:, sl].mean() < valid_frac * 0.9:
            continue
        rows = np.flatnonzero(both[:, sl].all(axis=1))
        if len(rows) < 32:
            continue
        r = slice(rows[0], rows[-1] + 1)
        ddx, ddy = _shift(ta[r, sl], tb[r, sl])
        ldx.append(ddx)
        ldy.append(ddy)
        yaws.append(2 * np.pi * (x0 + tile / 2) / tw)
    ldy_arr = np.array(ldy)
    tilt = 0.0
    if align_tilt and len(yaws) >= 6:
        y = np.array(yaws)
        basis = np.column_stack([np.cos(y), np.sin(y)])
        coef = np.linalg.lstsq(basis, ldy_arr - ldy_arr.mean(), rcond=None)[0]
        ldy_arr = ldy_arr - basis @ coef
        tilt = float(np.hypot(*coef))
        # the same tilt taken out of the image: shift every column by its fitted offset
        yaw_col = 2 * np.pi * (np.arange(tw) + 0.5) / tw
        off = (coef[0] * np.cos(yaw_col) + coef[1] * np.sin(yaw_col)).astype(np.float32)
        mx, my = np.meshgrid(np.arange(tw, dtype=np.float32), np.arange(th, dtype=np.float32))
        al = cv2.remap(al, mx, my + off[None, :], cv2.INTER_LINEAR)
        both = _covered(truth, al, black_level)
    diff = truth.astype(np.float32)[both] - al.astype(np.float32)[both]
    mse = float((diff**2).mean()) if diff.size else float("inf")
    psnr = 10 * np.log10(255.0**2 / max(mse, 1e-9))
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
        local_dy=ldy_arr,
        psnr_db=float(psnr),
        wrap_dx=float(wdx),
        wrap_dy=float(wdy),
        tilt_px=tilt,
    )
