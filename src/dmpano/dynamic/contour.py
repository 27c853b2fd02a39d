"""Contours of the detected objects, steps (2)-(3) of §4: the region's outline as evenly
spaced control points, moved by the DP active contour (:mod:`dmpano.dynamic.snake`) to
where the intensity gradient and the motion difference both have edges."""

from __future__ import annotations

import math

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.detect import Region
from dmpano.dynamic.snake import SnakeParams, minimise, resample_closed

#: margin (px) around a region's box in which its contour may move
_MARGIN = 8


def outline(mask: np.ndarray) -> np.ndarray | None:
    """The outer boundary of the largest component of a bool mask, (N, 2) float64 (x, y)."""
    m = np.pad(mask.astype(np.uint8), 1)
    cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cs:
        return None
    c = max(cs, key=cv2.contourArea)[:, 0].astype(np.float64) - 1.0
    return c if len(c) >= 3 else None


def _norm_edges(g: np.ndarray) -> np.ndarray:
    scale = float(np.percentile(g, 98.0))
    return np.clip(g / max(scale, 1e-6), 0.0, 1.0)


def _gradient(img: np.ndarray) -> np.ndarray:
    """Gradient magnitude (largest over the channels) of a lightly smoothed image."""
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy)
    return mag.max(axis=2) if mag.ndim == 3 else mag


def image_energy(
    frame: np.ndarray,
    motion: np.ndarray,
    motion_weight: float,
    frame_gradient: np.ndarray | None = None,
) -> np.ndarray:
    """The snake's image term (H, W) float32: minus the normalised edges of the intensity
    and of the motion difference, mixed ``1 - motion_weight : motion_weight``.
    ``frame_gradient`` (H, W) float32, optional: the frame's gradient magnitude, when the
    caller has it (:func:`dmpano.dynamic.detect.texture`: any scale, the edges are
    normalised)."""
    g = _norm_edges(_gradient(frame) if frame_gradient is None else frame_gradient)
    m = _norm_edges(_gradient(motion))
    return (-((1.0 - motion_weight) * g + motion_weight * m)).astype(np.float32)


def spacing_for(area: float, config: ObjectsConfig) -> float:
    """Control-point spacing (px) adapted to the object's size (step 2 of §4)."""
    return float(
        np.clip(config.spacing_frac * math.sqrt(area), config.spacing_min, config.spacing_max)
    )


def refine(
    frame: np.ndarray,
    motion: np.ndarray,
    region: Region,
    config: ObjectsConfig,
    frame_gradient: np.ndarray | None = None,
) -> tuple[np.ndarray, Region] | None:
    """The contour of one object and the mask it encloses.

    Parameters
    ----------
    frame : ndarray, shape (H, W, 3) or (H, W), uint8
    motion : ndarray, shape (H, W), float32
        The smoothed motion difference of the frame.
    region : Region
        The detected mask (the initial contour).
    frame_gradient : ndarray, shape (H, W), float32, optional
        The frame's gradient magnitude (:func:`dmpano.dynamic.detect.texture`), when the
        caller has it: the contour's image term is cut from it, not computed again.

    Returns
    -------
    (ndarray (N, 2) float64, Region) or None
        The closed contour in frame pixels and its filled mask; None when the region has
        no usable outline.
    """
    hh, ww = frame.shape[:2]
    bx0, by0, bx1, by1 = region.bbox
    x0, y0 = max(bx0 - _MARGIN, 0), max(by0 - _MARGIN, 0)
    x1, y1 = min(bx1 + _MARGIN, ww - 1), min(by1 + _MARGIN, hh - 1)
    sub = np.zeros((y1 - y0 + 1, x1 - x0 + 1), bool)
    Region(region.x0 - x0, region.y0 - y0, region.mask).paint(sub)
    line = outline(sub)
    if line is None:
        return None
    spacing = spacing_for(region.area, config)
    pts = resample_closed(line, spacing)
    if config.snake and len(pts) >= 6:
        fg = None if frame_gradient is None else frame_gradient[y0 : y1 + 1, x0 : x1 + 1]
        emap = image_energy(
            frame[y0 : y1 + 1, x0 : x1 + 1],
            motion[y0 : y1 + 1, x0 : x1 + 1],
            config.motion_weight,
            fg,
        )
        params = SnakeParams.automatic(
            pts, spacing, config.alpha, config.beta, config.corner_angle_deg, config.search_px
        )
        pts = minimise(pts, emap, params, config.max_iter).points
    filled = np.zeros(sub.shape, np.uint8)
    cv2.fillPoly(filled, [np.round(pts * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    ys, xs = np.nonzero(filled)
    if len(xs) == 0:
        return None
    cx0, cy0 = xs.min(), ys.min()
    crop = filled[cy0 : ys.max() + 1, cx0 : xs.max() + 1] > 0
    contour = pts + np.array([x0, y0], np.float64)
    return contour, Region(int(x0 + cx0), int(y0 + cy0), crop)
