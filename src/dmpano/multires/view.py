"""Zoom levels as the viewer lays them over the panorama (§5, the "zooming hot spots").

A level's image is a frame of the video: a perspective view whose camera is rolled and
magnified relative to the panorama, and which the viewer used to stretch over its
bounding rectangle in the panorama (two triangles between four corners: misplaced by
several pixels, hard-edged, and at the frame's own exposure). Here each level is resampled
into a **view**: the gnomonic (perspective) image on the plane tangent to the sphere at the
level's centre, levelled (x along the horizon, y down), at the level's own resolution and
centred on that point, so that its four corners are the same distance from the centre of
the sphere and the planar quad the viewer draws between them shows every pixel in the
direction it came from. The view carries an alpha channel: 1 over the frame, falling
smoothly to 0 over its outer ``feather`` pixels; and its colours are scaled to the
panorama's over the area they share.

Directions follow the viewer's tiles (:mod:`dmpano.multires.tiles`): panorama column
``x`` at yaw ``2 pi (x + 0.5) / W`` (360°) or ``(x + 0.5) / focal_px`` (partial), row
``y`` at latitude ``-atan((y - horizon_row) / focal_px)``; world direction of (yaw, lat)
``(cos lat sin yaw, -sin lat, cos lat cos yaw)`` (x right, y down, z forward at yaw 0).
A view of ``W x H`` pixels with tangent point ``c``, east ``e`` and down ``n`` and half
extents ``(a, b)``: its pixel ``(i, j)`` shows direction
``c + (2 a (i + 0.5) / W - a) e + (2 b (j + 0.5) / H - b) n``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.geometry import apply_homography

#: the level's outer pixels over which its alpha falls to 0, as a fraction of its shorter
#: side (at least 4 pixels): wide enough to hide a small exposure or placement mismatch
FEATHER_FRACTION = 0.06
#: the colour gain applied to a level is kept in this range (a wider one is a mismatch)
GAIN_RANGE = (0.6, 1.6)


@dataclass(frozen=True)
class PanoramaFrame:
    """The panorama's directions (see the module docstring)."""

    width: int
    height: int
    focal_px: float
    horizon_row: float
    wraps: bool

    def yaw(self, x):
        return (
            2 * np.pi * (np.asarray(x) + 0.5) / self.width
            if self.wraps
            else (np.asarray(x) + 0.5) / self.focal_px
        )

    def dirs(self, xy: np.ndarray) -> np.ndarray:
        """Panorama pixels (..., 2) -> unit directions (..., 3)."""
        xy = np.asarray(xy, dtype=np.float64)
        yaw = self.yaw(xy[..., 0])
        h = (xy[..., 1] - self.horizon_row) / self.focal_px  # height on the unit cylinder
        d = np.stack([np.sin(yaw), h, np.cos(yaw)], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixels(self, d: np.ndarray) -> np.ndarray:
        """Directions (..., 3) -> panorama pixels (..., 2); a 360° panorama's columns in
        ``[-0.5, W - 0.5)``, a partial one's within half a turn of its middle."""
        d = np.asarray(d, dtype=np.float64)
        yaw = np.arctan2(d[..., 0], d[..., 2])
        rad = np.hypot(d[..., 0], d[..., 2])
        if self.wraps:
            x = np.mod(yaw * self.width / (2 * np.pi), self.width) - 0.5
        else:
            mid = 0.5 * self.width / self.focal_px  # the span's middle, radians
            x = (np.mod(yaw - mid + np.pi, 2 * np.pi) - np.pi + mid) * self.focal_px - 0.5
        return np.stack([x, self.horizon_row + self.focal_px * d[..., 1] / rad], axis=-1)


def direction(yaw: float, pitch: float) -> np.ndarray:
    """Unit direction of ``yaw`` and ``pitch`` (radians, pitch up), shape (3,)."""
    return np.array(
        [math.cos(pitch) * math.sin(yaw), -math.sin(pitch), math.cos(pitch) * math.cos(yaw)]
    )


def tangent_basis(yaw: float, pitch: float) -> np.ndarray:
    """Rows ``(c, e, n)``: the direction at (yaw, pitch), east along the horizon and "down"
    on the tangent plane, shape (3, 3), orthonormal."""
    c = direction(yaw, pitch)
    e = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    n = np.cross(c, e)  # c x e points down in these axes (y down)
    return np.stack([c, e, n])


def _angles(d: np.ndarray) -> tuple[float, float]:
    return float(math.atan2(d[0], d[2])), float(-math.asin(np.clip(d[1], -1, 1)))


@dataclass(frozen=True)
class LevelView:
    """A level resampled for the viewer (see the module docstring).

    Attributes
    ----------
    image : ndarray, shape (H, W, 4), uint8
        BGRA; alpha 0 outside the frame, feathered at its edge.
    yaw_deg, pitch_deg : float
        The tangent point (the view's centre): yaw in the panorama's convention (360° at
        the columns' pixel centres, see the module docstring), pitch up.
    half_extent : (float, float)
        ``(a, b)``: the view spans ``[-a, a] x [-b, b]`` on the unit tangent plane.
    gain : (float, float, float)
        The B, G, R factors applied to the frame's colours.
    fit_px : float
        RMS error (view pixels) of the homography fitted to the frame's placement (0 for
        a placement by camera rotations; more for the paper's conic mosaic).
    """

    image: np.ndarray
    yaw_deg: float
    pitch_deg: float
    half_extent: tuple[float, float]
    gain: tuple[float, float, float]
    fit_px: float

    def to_json(self) -> dict:
        return {
            "yaw_deg": self.yaw_deg,
            "pitch_deg": self.pitch_deg,
            "half_extent": [float(v) for v in self.half_extent],
            "gain": [float(v) for v in self.gain],
            "fit_px": float(self.fit_px),
        }


def _grid(width: int, height: int, n: int = 9) -> np.ndarray:
    xs = np.linspace(-0.5, width - 0.5, n)
    ys = np.linspace(-0.5, height - 0.5, n)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def render_view(
    frame: np.ndarray,
    to_panorama: Callable[[np.ndarray], np.ndarray],
    pano: PanoramaFrame,
    px_per_radian: float,
    panorama: np.ndarray | None = None,
) -> LevelView:
    """The view of one level.

    Parameters
    ----------
    frame : ndarray, shape (h, w, 3), uint8
        The level's image (a frame of the video), BGR.
    to_panorama : callable(xy (N, 2)) -> (N, 2)
        The frame's pixels -> panorama pixels (its placement).
    pano : PanoramaFrame
    px_per_radian : float
        The level's resolution: the panorama's focal times the level's scale.
    panorama : ndarray, shape (H, W, 3), uint8, optional
        The panorama, for the colour gain (1 without it).
    """
    h, w = frame.shape[:2]
    src = _grid(w, h)
    d = pano.dirs(to_panorama(src))
    # the tangent point at the middle of the level's extent (two passes: the extent is
    # measured on the plane of the first guess), then symmetric half extents
    yaw, pitch = _angles(d.mean(axis=0) / np.linalg.norm(d.mean(axis=0)))
    for _ in range(2):
        basis = tangent_basis(yaw, pitch)
        p = d @ basis.T
        uv = p[:, 1:] / p[:, :1]
        mid = (uv.min(axis=0) + uv.max(axis=0)) / 2
        c = basis[0] + mid[0] * basis[1] + mid[1] * basis[2]
        yaw, pitch = _angles(c / np.linalg.norm(c))
    basis = tangent_basis(yaw, pitch)
    p = d @ basis.T
    uv = p[:, 1:] / p[:, :1]
    half = np.abs(uv).max(axis=0)
    width = max(2, math.ceil(2 * half[0] * px_per_radian))
    height = max(2, math.ceil(2 * half[1] * px_per_radian))
    a, b = width / (2 * px_per_radian), height / (2 * px_per_radian)
    # the view's pixels of the grid; a homography fitted from them to the frame (exact
    # for a frame placed by a camera rotation: two pinhole views of the same centre)
    ij = np.column_stack([(uv[:, 0] + a) / (2 * a) * width, (uv[:, 1] + b) / (2 * b) * height])
    ij -= 0.5
    hom, _ = cv2.findHomography(ij, src, 0)
    fit = float(np.sqrt(np.mean(np.sum((apply_homography(np.linalg.inv(hom), src) - ij) ** 2, 1))))
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    img = cv2.warpPerspective(frame, hom, (width, height), flags=flags)
    inside = cv2.warpPerspective(
        np.full((h, w), 255, np.uint8),
        hom,
        (width, height),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
    )
    feather = max(4.0, FEATHER_FRACTION * min(width, height))
    dist = cv2.distanceTransform(np.pad(inside, 1) // 255, cv2.DIST_L2, 5)[1:-1, 1:-1]
    t = np.clip(dist / feather, 0, 1)
    alpha = t * t * (3 - 2 * t)  # smoothstep: no visible edge of the ramp itself
    gain = np.ones(3)
    if panorama is not None:
        gain = _gain(img, alpha, (basis, a, b, width, height), pano, panorama, px_per_radian)
        img = np.clip(img.astype(np.float32) * gain.astype(np.float32), 0, 255).astype(np.uint8)
    out = np.dstack([img, np.round(alpha * 255).astype(np.uint8)])
    return LevelView(
        image=out,
        yaw_deg=float(math.degrees(yaw) % 360.0),
        pitch_deg=float(math.degrees(pitch)),
        half_extent=(float(a), float(b)),
        gain=(float(gain[0]), float(gain[1]), float(gain[2])),
        fit_px=fit,
    )


def view_dirs(basis: np.ndarray, a: float, b: float, ij: np.ndarray, size) -> np.ndarray:
    """Directions (N, 3) of view pixels ``ij`` (N, 2) of a ``size = (W, H)`` view."""
    width, height = size
    u = 2 * a * (ij[:, 0] + 0.5) / width - a
    v = 2 * b * (ij[:, 1] + 0.5) / height - b
    d = basis[0] + u[:, None] * basis[1] + v[:, None] * basis[2]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _gain(img, alpha, plane, pano: PanoramaFrame, panorama, px_per_radian) -> np.ndarray:
    """B, G, R factors bringing the view's colours to the panorama's where both have data,
    compared at the panorama's resolution (the level's own detail is not a difference)."""
    basis, a, b, width, height = plane
    step = max(1, round(px_per_radian / pano.focal_px))
    small = cv2.resize(
        img, (max(1, width // step), max(1, height // step)), interpolation=cv2.INTER_AREA
    )
    weight = cv2.resize(alpha, small.shape[1::-1], interpolation=cv2.INTER_AREA) > 0.99
    sh, sw = small.shape[:2]
    gj, gi = np.mgrid[0:sh, 0:sw]
    ij = np.column_stack(
        [(gi.ravel() + 0.5) * width / sw - 0.5, (gj.ravel() + 0.5) * height / sh - 0.5]
    )
    xy = pano.pixels(view_dirs(basis, a, b, ij, (width, height))).astype(np.float32)
    mx, my = xy[:, 0].reshape(sh, sw), xy[:, 1].reshape(sh, sw)
    ref = cv2.remap(panorama, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    # the panorama's filled pixels only
    weight &= (ref.max(axis=2) > 8) & (my >= 0) & (my <= panorama.shape[0] - 1)
    if weight.sum() < 16:
        return np.ones(3)
    ours = small[weight].astype(np.float64).sum(axis=0)
    theirs = ref[weight].astype(np.float64).sum(axis=0)
    return np.clip(theirs / np.maximum(ours, 1.0), *GAIN_RANGE)
