"""Moving-object detection, step (1) of §4: the three-frame difference after motion
compensation, region grouping, thresholding, morphology, one mask per object.

Motion compensation uses the pair motions of the motion stage. A similarity is exact
only near the image centre (the strips are all the mosaic needs); a frame difference
needs the whole frame, where a pinhole pan adds a perspective term of several pixels at
the edges (``f (1 + x**2 / f**2)`` instead of ``f`` per radian). So each pair similarity
is turned into the rotation homography ``K R K^-1`` that agrees with it at the centre
(:func:`pair_homography`): exact for a camera that only turns.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.geometry import centring


def _apply(h: np.ndarray, u: float, v: float) -> np.ndarray:
    q = h @ np.array([u, v, 1.0])
    return q[:2] / q[2]


def pair_homography(to_prev: np.ndarray, focal: float, width: int, height: int) -> np.ndarray:
    """The rotation homography (pixels, current -> previous) that a pair similarity stands for.

    ``R`` turns the optical axis onto the ray of the similarity's image of the centre,
    and the similarity's remaining rotation and scale (roll, zoom) are applied about the
    centre first, so the homography and the similarity agree to first order there.

    Parameters
    ----------
    to_prev : ndarray, shape (3, 3)
        Similarity in pixel coordinates (current -> previous), as ``PairResult.to_prev``.
    focal : float
        Focal length (px).

    Returns
    -------
    ndarray, shape (3, 3), float64, normalised to ``H[2, 2] = 1``.
    """
    c = centring(width, height)
    ci = np.linalg.inv(c)
    a = c @ np.asarray(to_prev, np.float64) @ ci
    t, lin = a[:2, 2], a[:2, :2]
    d = np.array([t[0], t[1], focal])
    d /= np.linalg.norm(d)
    axis = np.cross([0.0, 0.0, 1.0], d)
    sn, cs = np.linalg.norm(axis), d[2]
    rot = np.eye(3)
    if sn > 1e-12:
        k = axis / sn
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + sn * kx + (1 - cs) * kx @ kx  # Rodrigues
    kk = np.diag([focal, focal, 1.0])
    h0 = kk @ rot @ np.linalg.inv(kk)
    e = 1e-3
    j0 = np.column_stack(
        [
            (_apply(h0, e, 0) - _apply(h0, -e, 0)) / (2 * e),
            (_apply(h0, 0, e) - _apply(h0, 0, -e)) / (2 * e),
        ]
    )
    rest = np.eye(3)
    rest[:2, :2] = np.linalg.solve(j0, lin)
    h = ci @ h0 @ rest @ c
    return h / h[2, 2]


def warp_to(
    image: np.ndarray, h: np.ndarray, size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """``dst(x) = image(h^-1 x)`` as float32, with the mask (H, W) bool of covered pixels."""
    out = cv2.warpPerspective(
        image.astype(np.float32),
        h,
        size,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(-1e4,) * 4,
    )
    first = out[..., 0] if out.ndim == 3 else out
    # the interpolation blends the border value into the last pixels: not covered either
    valid = cv2.erode((first > -1.0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    return out, valid


def difference_image(
    cur: np.ndarray, others: list[tuple[np.ndarray, np.ndarray, float]], tolerance_px: int = 0
) -> np.ndarray:
    """The three-frame difference (step 1 of §4): how much each pixel of ``cur`` differs
    from *both* neighbours after motion compensation and exposure gain.

    With more than two neighbours (the nearest first), each pixel takes the smaller
    difference of the first two that cover it: the frame's leading and trailing edges,
    which one nearest neighbour does not see, are compared with the next one on the
    other side. A pixel that only one neighbour covers counts as not covered: a
    two-frame difference flags misregistered texture as readily as a mover.

    Parameters
    ----------
    cur : ndarray, shape (H, W, 3) or (H, W), uint8
    others : list of (image, h, gain)
        The neighbours: image like ``cur``, ``h`` (3, 3) mapping its pixels to ``cur``'s,
        ``gain`` multiplying its values to ``cur``'s exposure.
    tolerance_px : int
        Each pixel is compared with the range of the warped neighbour's values within
        this many pixels (0: with the one value under it); see :func:`_difference_in`.

    Returns
    -------
    ndarray, shape (H, W), float32
        Largest absolute channel difference (grey levels), -1 where no neighbour covers.
    """
    hh, ww = cur.shape[:2]
    if len(others) < 2:
        return np.full((hh, ww), -1.0, np.float32)
    whole = (0, hh, 0, ww)
    mine = _fine(cur)
    # the two nearest neighbours over the whole frame (-1 = not covered, so the minimum
    # is -1 unless both cover) ...
    tol = tolerance_px
    first = _difference_in(mine, _fine(others[0][0], others[0][2]), others[0][1], whole, tol)
    d = _difference_in(mine, _fine(others[1][0], others[1][2]), others[1][1], whole, tol)
    out = np.minimum(first, d)
    first = np.where(first >= 0, first, d)
    # ... the further ones only where those two left pixels uncovered: the bands at the
    # frame's edges (warping only those saves most of the further neighbours' cost)
    for img, h, gain in others[2:]:
        rects = _bands(out < 0)
        src = _fine(img, gain) if rects else None
        for y0, y1, x0, x1 in rects:
            d = _difference_in(mine, src, h, (y0, y1, x0, x1), tol)
            o, f = out[y0:y1, x0:x1], first[y0:y1, x0:x1]
            seen = d >= 0
            np.copyto(o, np.minimum(f, d), where=seen & (f >= 0) & (o < 0))
            np.copyto(f, d, where=seen & (f < 0))
    return out


#: grey levels are compared as 16-bit integers times this (1/64 grey level steps)
_FINE = 64
#: the valid pixels of a warp stay this far (px) from the border the interpolation blends in
_EDGE = 2


def _fine(image: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """uint8 grey levels times ``gain`` -> uint16 in steps of ``1 / _FINE``."""
    lut = np.clip(np.round(np.arange(256) * (_FINE * gain)), 0, 65535).astype(np.uint16)
    return cv2.LUT(image, lut)


def _bands(pending: np.ndarray, tile: int = 16) -> list[tuple[int, int, int, int]]:
    """Disjoint rectangles ``(y0, y1, x0, x1)`` (ends exclusive) covering the True pixels
    of a mask that lie along the frame's edges: runs of ``tile``-px tiles holding any,
    joined down the rows while their columns agree, each shrunk to its pixels."""
    hh, ww = pending.shape
    ny, nx = -(-hh // tile), -(-ww // tile)
    pad = np.zeros((ny * tile, nx * tile), bool)
    pad[:hh, :ww] = pending
    tiles = pad.reshape(ny, tile, nx, tile).any(axis=(1, 3)).view(np.int8)
    started: dict[tuple[int, int], int] = {}  # column run -> first tile row
    boxes = []
    for ty in range(ny + 1):
        runs = set()
        if ty < ny:
            e = np.flatnonzero(np.diff(np.concatenate([[0], tiles[ty], [0]])))
            runs = {(int(a), int(b)) for a, b in zip(e[::2], e[1::2], strict=True)}
        for run in [r for r in started if r not in runs]:
            boxes.append((started.pop(run), ty, *run))
        for run in runs:
            started.setdefault(run, ty)
    rects = []
    for ty0, ty1, tx0, tx1 in boxes:
        y0, x0 = ty0 * tile, tx0 * tile
        sub = pending[y0 : ty1 * tile, x0 : tx1 * tile]
        rows, cols = np.flatnonzero(sub.any(axis=1)), np.flatnonzero(sub.any(axis=0))
        rects.append((y0 + rows[0], y0 + rows[-1] + 1, x0 + cols[0], x0 + cols[-1] + 1))
    return rects


def _difference_in(
    mine: np.ndarray, src: np.ndarray, h: np.ndarray, rect: tuple, tolerance_px: int = 0
) -> np.ndarray:
    """``|mine - src warped by h|`` (largest over the channels, grey levels) over ``rect``
    ``(y0, y1, x0, x1)`` of ``mine``, float32, -1 where ``src`` does not cover.

    Both are :func:`_fine` images: 16-bit warps are 3x faster than float ones and exact
    to 1/64 grey level (8-bit ones round to whole grey levels: 0.005 less F-measure on
    the sprite sweep of ``tests/test_dynamic.py``). With ``tolerance_px`` r > 0 a pixel
    differs by how far it lies outside the range of the warped values within r pixels
    (a grey dilation and erosion): a thin line misplaced by up to r pixels by the motion
    compensation does not differ at all, where it differed by its whole contrast, while
    a mover's inside still does.
    """
    hh, ww = mine.shape[:2]
    y0, y1, x0, x1 = rect
    # a margin so the coverage is eroded as over the whole frame
    edge = _EDGE + tolerance_px
    py0, py1 = max(y0 - edge, 0), min(y1 + edge, hh)
    px0, px1 = max(x0 - edge, 0), min(x1 + edge, ww)
    move = np.array([[1.0, 0.0, -px0], [0.0, 1.0, -py0], [0.0, 0.0, 1.0]]) @ h
    size = (px1 - px0, py1 - py0)
    warped = cv2.warpPerspective(src, move, size, flags=cv2.INTER_LINEAR)
    ones = np.full(src.shape[:2], 255, np.uint8)
    cover = cv2.warpPerspective(ones, move, size, flags=cv2.INTER_LINEAR) == 255
    # the interpolation blends the border into the last pixels: not covered either
    valid = cv2.erode(cover.view(np.uint8), np.ones((2 * edge + 1,) * 2, np.uint8)) > 0
    here = mine[py0:py1, px0:px1]
    if tolerance_px > 0:
        disc = np.ones((2 * tolerance_px + 1,) * 2, np.uint8)
        # saturating uint16 differences: what lies above the range, or below it
        d = cv2.max(
            cv2.subtract(here, cv2.dilate(warped, disc)),
            cv2.subtract(cv2.erode(warped, disc), here),
        )
    else:
        d = cv2.absdiff(here, warped)
    if d.ndim == 3:  # the largest channel difference (vivid objects on grey ground)
        d = cv2.reduce(d.reshape(-1, d.shape[2]), 1, cv2.REDUCE_MAX).reshape(d.shape[:2])
    d = d.astype(np.float32) * np.float32(1.0 / _FINE)
    d[~valid] = -1.0
    return d[y0 - py0 : y1 - py0, x0 - px0 : x1 - px0]


@dataclass
class Region:
    """One moving object's mask in one frame, cropped to its bounding box.

    Attributes
    ----------
    x0, y0 : int
        Frame pixel of the crop's top-left pixel.
    mask : ndarray, shape (h, w), bool
    """

    x0: int
    y0: int
    mask: np.ndarray

    @property
    def bbox(self) -> tuple[int, int, int, int]:
        """``(x0, y0, x1, y1)`` inclusive pixel bounds."""
        h, w = self.mask.shape
        return self.x0, self.y0, self.x0 + w - 1, self.y0 + h - 1

    @property
    def area(self) -> int:
        return int(self.mask.sum())

    def paint(self, out: np.ndarray, value=True) -> None:
        """Set this region's pixels in a full-frame array."""
        h, w = self.mask.shape
        view = out[self.y0 : self.y0 + h, self.x0 : self.x0 + w]
        view[self.mask] = value


def _disc(d: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (d, d))


def fill_holes(binary: np.ndarray) -> np.ndarray:
    """Fill the holes of a uint8 0/1 mask (everything the border cannot reach)."""
    h, w = binary.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = binary
    seed = np.zeros((h + 4, w + 4), np.uint8)
    outside = pad.copy()
    cv2.floodFill(outside, seed, (0, 0), 1)
    return (binary | (1 - outside[1:-1, 1:-1])).astype(np.uint8)


def threshold(diff: np.ndarray, config: ObjectsConfig) -> float:
    """The moving threshold of a difference image: median plus ``threshold_mads`` robust
    sigmas of the covered pixels, at least ``threshold_min``."""
    v = diff[diff >= 0]
    if v.size == 0:
        return float("inf")
    sub = v[:: max(1, v.size // 20000)]
    med = float(np.median(sub))
    mad = 1.4826 * float(np.median(np.abs(sub - med)))
    return max(med + config.threshold_mads * mad, config.threshold_min)


def texture(image: np.ndarray) -> np.ndarray:
    """Intensity gradient magnitude (grey levels per pixel, largest over the channels) of
    a lightly smoothed frame, (H, W) float32."""
    f = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    mag = cv2.magnitude(gx.reshape(-1), gy.reshape(-1)).reshape(gx.shape)
    if mag.ndim == 3:
        mag = cv2.max(cv2.max(mag[..., 0], mag[..., 1]), mag[..., 2])
    return mag


def find_regions(
    diff: np.ndarray,
    config: ObjectsConfig,
    grad: np.ndarray | Callable[[], np.ndarray] | None = None,
) -> tuple[list[Region], np.ndarray]:
    """Regions with large residuals -> one binary mask per moving object (step 1 of §4).

    Region grouping of the smoothed difference, threshold, an opening of the seeds
    against specks, the threshold lowered around them, closing (gaps), hole filling,
    an opening against specks, large-scale grouping of nearby pieces and the minimum area.

    Parameters
    ----------
    diff : ndarray, shape (H, W), float32
        From :func:`difference_image` (-1 = not covered).
    grad : ndarray, shape (H, W), float32, or a function returning it, optional
        The frame's :func:`texture`: the threshold is raised to ``misregistration_px``
        times it. A function is called only when some pixel exceeds the threshold
        (most frames of a sweep have no mover and need no gradient).

    Returns
    -------
    (list of Region, ndarray (H, W) float32)
        The objects, largest first, and the smoothed difference (for the contour's
        motion term).
    """
    hh, ww = diff.shape
    d = np.maximum(diff, 0.0)
    if config.smooth_sigma > 0:
        d = cv2.GaussianBlur(d, (0, 0), config.smooth_sigma)
    thr = threshold(diff, config)
    if not (d > thr).any():
        return [], d  # every later threshold is at least this one
    if callable(grad):
        grad = grad()
    if grad is not None and config.misregistration_px > 0:
        # textured ground misregistered by a fraction of a pixel (or re-coded by a lossy
        # video) differs by about gradient x misregistration: that is not motion
        if config.smooth_sigma > 0:
            grad = cv2.GaussianBlur(grad, (0, 0), config.smooth_sigma)
        thr = np.maximum(thr, config.misregistration_px * grad)
    if config.border_frac > 0:
        # the frame's border: compared with frames further away (a neighbour does not see
        # it) where the similarity is least exact; a mover there shows inside soon enough
        b = max(1, round(config.border_frac * min(hh, ww)))
        edge = np.ones((hh, ww), np.float32)
        edge[b:-b, b:-b] = 0.0
        thr = thr * (1.0 + edge)
    binary = (d > thr).astype(np.uint8)
    if config.seed_px > 1:
        # an object shows as a blob of residual, not as specks: sun glints on water,
        # single leaves, a coding block (the smallest object, min_area_frac, is about
        # twice this wide on the frames it was chosen for)
        binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, _disc(config.seed_px))
    if config.region_threshold_frac < 1.0 and binary.any():
        # "in each region, the difference value is thresholded": around the regions of
        # large residuals a lower threshold takes in the object's weaker parts
        near = cv2.dilate(binary, _disc(2 * config.group_px + 1)) > 0
        low = config.region_threshold_frac * thr
        binary = ((d > low) & near).astype(np.uint8)
    binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, _disc(config.close_px))
    binary = fill_holes(binary)
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, _disc(3))
    min_area = config.min_area_frac * hh * ww
    # large-scale grouping: pieces whose dilations touch form one object
    grouped = binary
    if config.group_px > 0:
        grouped = cv2.dilate(binary, _disc(config.group_px))
    _, labels, stats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
    regions = []
    for k in np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1:
        x, y, w, h = stats[k, :4]
        crop = (labels[y : y + h, x : x + w] == k) & (binary[y : y + h, x : x + w] > 0)
        if crop.sum() < min_area:
            continue
        # one object: several pieces are joined (closing at the grouping scale)
        joined = crop.astype(np.uint8)
        if config.group_px > 1 and cv2.connectedComponents(joined)[0] > 2:
            pad = config.group_px
            big = cv2.copyMakeBorder(joined, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
            big = cv2.morphologyEx(big, cv2.MORPH_CLOSE, _disc(config.group_px))
            joined = fill_holes(big[pad:-pad, pad:-pad]) & (labels[y : y + h, x : x + w] == k)
        ys, xs = np.nonzero(joined)
        x0, x1, y0, y1 = xs.min(), xs.max(), ys.min(), ys.max()
        regions.append(Region(int(x + x0), int(y + y0), joined[y0 : y1 + 1, x0 : x1 + 1] > 0))
    return regions, d
