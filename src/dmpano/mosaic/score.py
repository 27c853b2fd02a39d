"""Scoring a panorama against the true cylinder of a synthetic sweep (tests, bench, demo).

One global alignment (a scale from the widths, then the offset that best aligns the two,
found by phase correlation), then local offsets of column tiles across the whole width
(phase correlation of each tile with the truth): their spread shows drift or a step at
the closure; the PSNR over the pixels both images cover shows the rest.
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
    """

    scale: float
    offset: tuple[float, float]
    local_dx: np.ndarray
    local_dy: np.ndarray
    psnr_db: float
    wrap_dx: float
    wrap_dy: float

    @property
    def spread(self) -> float:
        """Largest spread (max - min) of the local offsets, x or y, px."""
        return float(max(np.ptp(self.local_dx), np.ptp(self.local_dy)))

    def summary(self) -> str:
        return (
            f"width scale {self.scale:.4f}, local offset spread {self.spread:.2f} px "
            f"(x {np.ptp(self.local_dx):.2f}, y {np.ptp(self.local_dy):.2f}), "
            f"PSNR {self.psnr_db:.1f} dB, wrap ({self.wrap_dx:.2f}, {self.wrap_dy:.2f}) px"
        )


def _grey(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return g.astype(np.float32)


def _shift(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(dx, dy) such that b(x) ~ a(x - d), by phase correlation."""
    win = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a, b, win)
    return dx, dy


def score_panorama(
    ours: np.ndarray, truth: np.ndarray, tile: int = 128, valid_frac: float = 0.8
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
    """
    scale = truth.shape[1] / ours.shape[1]
    ours_s = cv2.resize(
        ours, (truth.shape[1], round(ours.shape[0] * scale)), interpolation=cv2.INTER_AREA
    )
    ga, gb = _grey(truth), _grey(ours_s)
    # common height: pad the shorter one
    h = max(ga.shape[0], gb.shape[0])
    pa = np.zeros((h, ga.shape[1]), np.float32)
    pb = np.zeros((h, ga.shape[1]), np.float32)
    pa[: ga.shape[0]] = ga
    pb[: gb.shape[0]] = gb
    dx, dy = _shift(pa, pb)
    # bring ours onto the truth: undo (dx, dy), wrapping horizontally
    m = np.float32([[1, 0, -dx], [0, 1, -dy]])
    wrapped = np.concatenate([ours_s, ours_s, ours_s], axis=1)
    m3 = np.float32([[1, 0, -dx - truth.shape[1]], [0, 1, -dy]])
    al = cv2.warpAffine(wrapped, m3, (truth.shape[1], truth.shape[0]), flags=cv2.INTER_LINEAR)
    del m
    va = truth.max(axis=2) > 0
    vb = al.max(axis=2) > 0
    both = va & vb
    # erode so interpolation at the coverage edges does not count
    both = cv2.erode(both.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    diff = truth.astype(np.float32)[both] - al.astype(np.float32)[both]
    mse = float((diff**2).mean()) if diff.size else float("inf")
    psnr = 10 * np.log10(255.0**2 / max(mse, 1e-9))
    ta, tb = _grey(truth), _grey(al)
    ldx, ldy = [], []
    for x0 in range(0, truth.shape[1] - tile + 1, tile):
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
    # the wrap, on our panorama alone: its last tile continued by its first
    go = _grey(ours)
    seam = np.concatenate([go[:, -tile:], go[:, :tile]], axis=1)
    rows = np.flatnonzero((seam > 0).all(axis=1))
    wdx = wdy = float("nan")
    if len(rows) > 32:
        band = seam[rows[0] : rows[-1] + 1]
        # compare the seam region with the truth's region around the same scene (aligned)
        left = al[:, :tile]
        right = al[:, -tile:]
        lr = np.concatenate([right, left], axis=1)
        tr = np.concatenate([truth[:, -tile:], truth[:, :tile]], axis=1)
        ok = (lr.max(axis=2) > 0) & (tr.max(axis=2) > 0)
        rws = np.flatnonzero(ok.all(axis=1))
        if len(rws) > 32:
            rr = slice(rws[0], rws[-1] + 1)
            wdx, wdy = _shift(_grey(tr)[rr], _grey(lr)[rr])
        del band
    return PanoramaScore(
        scale=scale,
        offset=(dx, dy),
        local_dx=np.array(ldx),
        local_dy=np.array(ldy),
        psnr_db=float(psnr),
        wrap_dx=float(wdx),
        wrap_dy=float(wdy),
    )
