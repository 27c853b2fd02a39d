"""The panorama a ``.dmpv`` carries, fitted to the frames it has to rebuild.

The bundle's background is a per-pixel median of the frames warped onto the cylinder
(§3.4): robust to moving objects, and the right picture to look at. As a predictor of
the frames it is blurred: each place is resampled twice on its way into a rebuilt frame
(frame -> cylinder in the mosaic, cylinder -> frame in the decoder), and the median of
samples at different sub-pixel phases smooths again. On the 384x288 static sweep this
caps the rebuilt frames at 32.8 dB whatever the panorama's codec spends.

So the encoder fits the panorama ``P`` to the frames instead: it minimises
``sum_t || S_t P - g_t F_t ||^2`` over each frame's background pixels, where ``S_t`` is
the decoder's own sampling of the cylinder through camera ``t`` and ``g_t`` the frame's
exposure factor, on a cylinder ``scale`` times finer than the frames' pixels so that the
frames' different sub-pixel phases add detail (multi-frame super-resolution). The solver
is iterative back-projection (Irani and Peleg, "Improving resolution by image
registration", CVGIP 1991): each pass warps every frame's residual back onto the cylinder
and moves ``P`` by the mean of what the frames that see a pixel say, starting from the
median. The pixels of the frames' sprites (the moving objects, which the decoder lays over
the background anyway) are left out. A mover the objects stage missed is fitted in where
it was, which is what the frames showed: the fit serves the rebuilt frames' error, the
bundle's median stays the picture to look at. (A Cauchy weight on large residuals was
tried and dropped: -0.04 dB on the static sweep, -0.35 dB on the walkers.)

Measured on the static sweep (``python bench/coding.py``): the rebuilt frames at 35.6 dB
for 119 kB and 40.7 dB for 441 kB (AVIF quality 50 and 90), where the median gave 30.7 dB
for 56 kB and 32.7 dB for 192 kB.

Panorama pixel (x, y), origin at the centre of the top-left pixel; a cylinder ``s`` times
finer has its pixel ``(s x, s y)`` where the coarse one has ``(x, y)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.coding.config import RefineConfig
from dmpano.errors import InputError
from dmpano.mosaic.rotations import (
    CylinderProjection,
    PanoramaSampler,
    RotationModel,
    frame_map,
    grid_interpolated,
)


@dataclass(frozen=True)
class Cameras:
    """What the decoder knows of each frame: the rotations (N, 3, 3) camera rays ->
    levelled world rays, each frame's focal length (N,) px, its exposure factor (N,) and
    the frames' size (width, height)."""

    rotations: np.ndarray
    focal: np.ndarray
    gain: np.ndarray
    size: tuple[int, int]


def finer(cyl: CylinderProjection, scale: float) -> CylinderProjection:
    """``cyl`` sampled ``scale`` times more finely, on the same directions (pixel
    ``(s x, s y)`` of the result is pixel ``(x, y)`` of ``cyl``)."""
    f = cyl.focal * scale
    width = round(2 * math.pi * f) if cyl.wraps else math.floor((cyl.width - 1) * scale) + 1
    height = math.floor((cyl.height - 1) * scale) + 1
    return CylinderProjection(f, width, height, cyl.horizon * scale, cyl.yaw0, cyl.wraps)


def resample(panorama: np.ndarray, cyl: CylinderProjection, to: CylinderProjection):
    """``panorama`` (H, W, C) on ``cyl`` resampled (bicubic) onto the cylinder ``to`` of
    the same directions: (to.height, to.width, C) float32."""
    s = to.focal / cyl.focal
    xs = np.arange(to.width, dtype=np.float32) / np.float32(s)
    ys = np.arange(to.height, dtype=np.float32) / np.float32(s)
    mx, my = np.meshgrid(xs, ys)
    src = panorama.astype(np.float32)
    if cyl.wraps:
        src = np.concatenate([src[:, -2:], src, src[:, :2]], axis=1)
        mx = mx + np.float32(2.0)
    return cv2.remap(src, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)


def _footprint(cyl: CylinderProjection, model: RotationModel) -> tuple[int, int, int, int]:
    """Columns ``[x0, x1)`` (unwrapped: they may lie outside the panorama and are taken
    modulo its width for a full turn) and rows ``[y0, y1)`` of the cylinder the frame
    covers."""
    w, h = model.width, model.height
    s = np.linspace(0.0, 1.0, 17)
    edge = np.concatenate(
        [
            np.stack([s * (w - 1), np.zeros_like(s)], -1),
            np.stack([s * (w - 1), np.full_like(s, h - 1)], -1),
            np.stack([np.zeros_like(s), s * (h - 1)], -1),
            np.stack([np.full_like(s, w - 1), s * (h - 1)], -1),
            [[(w - 1) / 2, (h - 1) / 2]],
        ]
    )
    lr = cyl.to_panorama(model.frame_to_dirs(0, edge))
    x = lr[:, 0]
    if cyl.wraps:  # around the frame's centre, so that a frame across the seam is one run
        x = x[-1] + np.mod(x - x[-1] + cyl.width / 2, cyl.width) - cyl.width / 2
    x0, x1 = math.floor(x.min()) - 1, math.ceil(x.max()) + 2
    y0 = max(0, math.floor(lr[:, 1].min()) - 1)
    y1 = min(cyl.height, math.ceil(lr[:, 1].max()) + 2)
    return x0, x1, y0, y1


def _column_runs(x0: int, x1: int, width: int, wraps: bool) -> list[tuple[int, int, int]]:
    """Unwrapped columns ``[x0, x1)`` as runs ``(panorama column, offset into the run,
    length)`` inside ``[0, width)``."""
    if not wraps:
        a, b = max(x0, 0), min(x1, width)
        return [(a, a - x0, b - a)] if b > a else []
    runs, x = [], x0
    while x < x1:
        col = x % width
        n = min(x1 - x, width - col)
        runs.append((col, x - x0, n))
        x += n
    return runs


def _keep_mask(size: tuple[int, int], items: list, kernel: np.ndarray | None):
    """A frame's (h, w) float32 weight: 0 on its sprites (alpha > 0, grown by ``kernel``)
    and 1 elsewhere; None when no sprite covers a pixel of it."""
    w, h = size
    cover = np.zeros((h, w), np.uint8)
    for x0, y0, sprite in items:
        sh, sw = sprite.shape[:2]
        a0, b0 = max(0, -x0), max(0, -y0)
        a1, b1 = min(sw, w - x0), min(sh, h - y0)
        if a1 > a0 and b1 > b0:
            cover[y0 + b0 : y0 + b1, x0 + a0 : x0 + a1] |= sprite[b0:b1, a0:a1, 3] > 0
    if not cover.any():
        return None
    if kernel is not None:
        cover = cv2.dilate(cover, kernel)
    return (1 - cover).astype(np.float32)


def fit_panorama(
    panorama: np.ndarray,
    cyl: CylinderProjection,
    cameras: Cameras,
    source: Callable[[], Iterable[np.ndarray]],
    config: RefineConfig = RefineConfig(),  # noqa: B008 - frozen, so one shared default is safe
    sprites: dict | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[np.ndarray, CylinderProjection]:
    """The panorama fitted to the frames it rebuilds (see the module docstring).

    Parameters
    ----------
    panorama : ndarray, shape (H, W, 3), uint8
        The start: the bundle's background on ``cyl`` (BGR).
    cyl : CylinderProjection
        Its cylinder.
    cameras : Cameras
        The decoder's cameras (as quantised in the stream).
    source : callable
        ``source()`` -> the frames (h, w, 3) uint8 BGR, in the cameras' order; called once
        per pass (frames are streamed, never all held).
    config : RefineConfig
    sprites : dict, optional
        Frame position -> list of ``(x0, y0, BGRA sprite)``: their pixels are not fitted.
    progress : callable(done, total), optional
        Called after each pass.

    Returns
    -------
    (ndarray, CylinderProjection)
        The fitted panorama (H', W', 3) uint8 on the finer cylinder it lies on.
    """
    fine = finer(cyl, config.scale)
    pano = resample(panorama, cyl, fine)
    n = len(cameras.rotations)
    w, h = cameras.size
    sprites = sprites or {}
    m = config.sprite_margin
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1)) if m else None
    ones = np.ones((h, w), np.float32)
    for k in range(config.iterations):
        num = np.zeros_like(pano)
        den = np.zeros(pano.shape[:2], np.float32)
        sampler = PanoramaSampler(pano, fine)
        count = 0
        for t, frame in enumerate(source()):
            if t >= n:
                break
            count += 1
            rot, focal = cameras.rotations[t], float(cameras.focal[t])
            pred = sampler.sample(*frame_map(fine, rot, focal, w, h))
            res = frame.astype(np.float32) * np.float32(cameras.gain[t]) - pred
            keep = _keep_mask((w, h), sprites[t], kernel) if t in sprites else None
            weight = ones if keep is None else keep
            model = RotationModel(v=rot[None], focal=focal, width=w, height=h)
            x0, x1, y0, y1 = _footprint(fine, model)
            if x1 <= x0 or y1 <= y0:
                continue

            def to_frame(xy, x0=x0, y0=y0, model=model):
                d = fine.dirs(xy + np.array([x0, y0], dtype=np.float64))
                fxy, front = model.dirs_to_frame(0, d)
                return np.where(front[..., None], fxy, -1e4)

            back = grid_interpolated(to_frame, x1 - x0, y1 - y0)
            bx, by = np.ascontiguousarray(back[..., 0]), np.ascontiguousarray(back[..., 1])
            wb = cv2.remap(weight, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            if keep is not None:
                res *= keep[..., None]
            rb = cv2.remap(res, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            for col, off, length in _column_runs(x0, x1, fine.width, fine.wraps):
                num[y0:y1, col : col + length] += rb[:, off : off + length]
                den[y0:y1, col : col + length] += wb[:, off : off + length]
        if count < n:
            raise InputError(
                f"the source has {count} frames where the bundle has {n}; "
                "give the video the bundle was built from"
            )
        seen = den > 0.05
        pano[seen] += num[seen] / den[seen][:, None]
        np.clip(pano, 0.0, 255.0, out=pano)
        if progress is not None:
            progress(k + 1, config.iterations)
    return np.clip(pano + 0.5, 0, 255).astype(np.uint8), fine
