"""The world's vertical read from the scene's vertical lines (dmpano's addition).

The cameras' solve gives every frame's rotation up to one rotation of the whole world, and
:func:`dmpano.mosaic.rotations.level` chooses its vertical as the normal of the plane the
optical axes sweep. A camera turning about the vertical sweeps that plane only if its tilt
stays put: a hand-held turn whose tilt drifts (a random walk of 12-15°) sweeps a warped
cone, and the plane's normal was 1.5-7° off the true vertical on the hard sweeps, which
the panorama shows as a horizon rising and falling once a turn. The cameras alone cannot
tell such a drift from a tilted axis; the scene can. Walls, poles, trunks and door frames
are vertical, and a vertical line seen by a camera lies in a plane through the camera
centre that contains the vertical: the plane's normal is horizontal. So the segments that
OpenCV's line segment detector finds in frames spread over the pan are read as planes in
the levelled world (through each frame's solved rotation); those whose normals are near
horizontal are the candidate verticals, and the vertical is the direction most nearly
perpendicular to their normals (the smallest eigenvector of their weighted scatter),
refined twice on the segments within a narrowing angle of it. It is taken only with
enough support: segments from several frames, normals spread in azimuth (one wall seen
head-on fixes only one tilt), and a correction of at most :data:`MAX_CORRECTION_DEG`.

Pixel convention: (x, y) with the origin at the centre of the top-left pixel, x right, y
down; camera rays ``(x - cx, y - cy, f)`` with ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``;
the world's "up" is ``(0, -1, 0)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.mosaic.rotations import upright

#: segments shorter than this fraction of the frame's longer side are not read (short
#: ones are texture and lettering, whose directions say nothing of the world)
MIN_SEGMENT_FRAC = 0.08
#: the candidate verticals' normals within these angles of horizontal (degrees): the
#: first pass about the levelled world's vertical, the next two about each estimate
PASSES_DEG = (15.0, 6.0, 3.0)
#: least support: segments, and frames they come from
MIN_SEGMENTS = 12
MIN_FRAMES = 3
#: the normals' azimuth spread: the scatter's middle eigenvalue at least this fraction of
#: its largest (segments all on one wall seen head-on fix one tilt only)
MIN_SPREAD = 0.05
#: the segments of the last pass must agree this well (RMS of their normals' angles from
#: horizontal, degrees): test-sphere's grid 0.1°
MAX_RMS_DEG = 1.0
#: a correction larger than this (degrees) is not trusted (what the drift of a hand-held
#: turn's tilt can tilt the axes' plane by: 7° on the hard sweeps)
MAX_CORRECTION_DEG = 12.0
UP = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True)
class VerticalReading:
    """The vertical the scene's lines give.

    Attributes
    ----------
    up : ndarray, shape (3,)
        The world's up direction, in the levelled world of the rotations it was read with.
    tilt_deg : float
        Its angle from that world's up ``(0, -1, 0)``.
    segments, frames : int
        The segments within the last pass's angle, and the frames they came from.
    rms_deg : float
        Their normals' RMS angle from horizontal about ``up``.
    """

    up: np.ndarray
    tilt_deg: float
    segments: int
    frames: int
    rms_deg: float

    def rotation(self, axis0: np.ndarray) -> np.ndarray:
        """The rotation (3, 3) of the world that turns ``up`` to ``(0, -1, 0)``, frame 0's
        optical axis ``axis0`` (3,) at yaw 0 (:func:`dmpano.mosaic.rotations.upright`)."""
        return upright(self.up, axis0)


def segment_normals(
    grey: np.ndarray, rotation: np.ndarray, focal: float, detector=None
) -> tuple[np.ndarray, np.ndarray]:
    """The planes of one frame's line segments in the world.

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
    rotation : ndarray, shape (3, 3)
        Camera rays -> world rays of this frame.
    focal : float
        Focal length (px) of ``grey``'s pixels.

    Returns
    -------
    (ndarray (M, 3), ndarray (M,))
        Unit normals of the planes through the camera centre and each segment, and the
        segments' lengths (px).
    """
    h, w = grey.shape
    lsd = detector or cv2.createLineSegmentDetector()
    found = lsd.detect(grey)[0]
    if found is None:
        return np.zeros((0, 3)), np.zeros(0)
    seg = found.reshape(-1, 4).astype(np.float64)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    long = length >= MIN_SEGMENT_FRAC * max(w, h)
    seg, length = seg[long], length[long]
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0

    def rays(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.column_stack([x - cx, y - cy, np.full(len(x), focal)]) @ rotation.T

    n = np.cross(rays(seg[:, 0], seg[:, 1]), rays(seg[:, 2], seg[:, 3]))
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-9
    return n[keep] / norm[keep, None], length[keep]


def read_vertical(
    images: dict[int, np.ndarray], rotations: np.ndarray, focal: float
) -> VerticalReading | None:
    """The world's vertical from the line segments of ``images`` (see the module).

    Parameters
    ----------
    images : dict of int -> ndarray (H, W) uint8
        Frame position -> the frame in grey.
    rotations : ndarray, shape (N, 3, 3)
        Every frame's camera rays -> levelled world rays.
    focal : float
        Focal length (px) of the images' pixels.

    Returns
    -------
    VerticalReading or None
        None without enough support (see :data:`MIN_SEGMENTS`, :data:`MIN_FRAMES`,
        :data:`MIN_SPREAD`), when the segments disagree (:data:`MAX_RMS_DEG`) or when the
        correction exceeds :data:`MAX_CORRECTION_DEG`.
    """
    detector = cv2.createLineSegmentDetector()
    parts = [segment_normals(img, rotations[t], focal, detector) for t, img in images.items()]
    if not parts:
        return None
    normals = np.concatenate([p[0] for p in parts])
    weights = np.concatenate([p[1] for p in parts])
    frame = np.concatenate([np.full(len(p[1]), t) for t, p in zip(images, parts, strict=True)])
    up = UP.copy()
    sel = np.zeros(len(normals), bool)
    for limit in PASSES_DEG:
        sel = np.abs(normals @ up) < math.sin(math.radians(limit))
        if sel.sum() < MIN_SEGMENTS:
            return None
        scatter = (normals[sel] * weights[sel, None]).T @ normals[sel]
        vals, vecs = np.linalg.eigh(scatter)  # ascending
        if vals[1] < MIN_SPREAD * vals[2]:
            return None
        up = vecs[:, 0] if vecs[:, 0] @ UP >= 0 else -vecs[:, 0]
    frames = len(set(frame[sel].tolist()))
    tilt = math.degrees(math.acos(min(1.0, float(up @ UP))))
    off = np.degrees(np.arcsin(np.clip(np.abs(normals[sel] @ up), 0.0, 1.0)))
    rms = float(np.sqrt(np.average(off**2, weights=weights[sel])))
    if frames < MIN_FRAMES or tilt > MAX_CORRECTION_DEG or rms > MAX_RMS_DEG:
        return None
    return VerticalReading(up, tilt, int(sel.sum()), frames, rms)
