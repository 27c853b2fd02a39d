"""Coordinate conventions and the 2D similarity of the paper (eq. 5, 7, 14).

Conventions used everywhere in dmpano
-------------------------------------
* Pixel coordinates ``(x, y)``: origin at the *centre* of the top-left pixel, x right,
  y down. A ``W x H`` image spans x in [-0.5, W - 0.5].
* Centred coordinates ``(u, v)`` (the paper's image system, Fig. 1): ``u = x - cx``,
  ``v = y - cy`` with ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``; the optical axis
  meets the image at ``(0, 0)``.
* A motion ``to_prev`` maps a point of the *current* frame t to the *previous*
  (reference) frame t-1, as eq. 7 maps ``u`` (current) to ``u'`` (reference).

The paper's similarity (eq. 7, made exact in eq. 14)::

    s * u' =  cos(a) * u + sin(a) * v + Tu
    s * v' = -sin(a) * u + cos(a) * v + Tv

Eq. 7 is the small-angle form (cos a ~ 1, sin a ~ a). The scanned eq. 14 prints the
rotation with the opposite sign of ``a``; we keep eq. 7's sign so that the two agree,
which makes ``alpha`` the same number in both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: width of the central column band, as a fraction of the frame width, on which
#: registration is scored: the strips the mosaic pastes (Fig. 2) are at most about
#: f * pan-per-frame wide (17 px at 2.5 deg/frame and f = 384), and a similarity cannot
#: follow a pinhole pan's keystone term (v * u * sin(pan) / f) much further out.
BAND_FRAC = 1.0 / 16.0


def image_centre(width: int, height: int) -> tuple[float, float]:
    """Return ``(cx, cy)``, the pixel coordinates of the image centre."""
    return (width - 1) / 2.0, (height - 1) / 2.0


def centring(width: int, height: int) -> np.ndarray:
    """3x3 float64 matrix taking pixel (x, y, 1) to centred (u, v, 1)."""
    cx, cy = image_centre(width, height)
    return np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Similarity:
    """The paper's inter-frame motion ``theta = (Tu, Tv, alpha, s)`` (eq. 7 / 14).

    Maps centred coordinates of the current frame to the reference frame.

    Attributes
    ----------
    tu, tv : float
        Translation in pixels (``Tu ~ -gamma f`` pan, ``Tv ~ beta f`` tilt; eq. 6).
    alpha : float
        Roll angle in radians.
    s : float
        Scale factor ``s ~ f / f'`` (zoom).
    """

    tu: float = 0.0
    tv: float = 0.0
    alpha: float = 0.0
    s: float = 1.0

    def matrix(self) -> np.ndarray:
        """3x3 float64 matrix of eq. 14 in centred coordinates (current -> reference)."""
        c, sn = math.cos(self.alpha), math.sin(self.alpha)
        k = 1.0 / self.s
        return np.array(
            [[k * c, k * sn, k * self.tu], [-k * sn, k * c, k * self.tv], [0.0, 0.0, 1.0]]
        )

    def pixel_matrix(self, width: int, height: int) -> np.ndarray:
        """3x3 float64 matrix in pixel coordinates (current pixel -> reference pixel)."""
        c = centring(width, height)
        return np.linalg.inv(c) @ self.matrix() @ c

    @staticmethod
    def from_matrix(m: np.ndarray) -> Similarity:
        """Recover ``theta`` from a centred 3x3 similarity matrix (the inverse of :meth:`matrix`).

        Only the similarity part of ``m`` is read: ``a = (m00 + m11) / 2`` and
        ``b = (m01 - m10) / 2``; a general affine is thus projected onto a similarity.
        """
        m = np.asarray(m, dtype=np.float64)
        m = m / m[2, 2]
        a = 0.5 * (m[0, 0] + m[1, 1])
        b = 0.5 * (m[0, 1] - m[1, 0])
        k = math.hypot(a, b)
        s = 1.0 / k
        return Similarity(tu=float(m[0, 2] * s), tv=float(m[1, 2] * s), alpha=math.atan2(b, a), s=s)

    @staticmethod
    def from_pixel_matrix(m: np.ndarray, width: int, height: int) -> Similarity:
        """Recover ``theta`` from a pixel-coordinate matrix (inverse of :meth:`pixel_matrix`)."""
        c = centring(width, height)
        return Similarity.from_matrix(c @ np.asarray(m, dtype=np.float64) @ np.linalg.inv(c))

    def inverse(self) -> Similarity:
        """The motion from the reference back to the current frame."""
        return Similarity.from_matrix(np.linalg.inv(self.matrix()))

    def compose(self, other: Similarity) -> Similarity:
        """``self o other``: apply ``other`` first, then ``self`` (matrix product, eq. 18)."""
        return Similarity.from_matrix(self.matrix() @ other.matrix())

    def as_tuple(self) -> tuple[float, float, float, float]:
        """``(Tu, Tv, alpha, s)``."""
        return (self.tu, self.tv, self.alpha, self.s)


def affine_inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3x3 affine matrix (last row 0, 0, 1) in closed form (cheaper than LAPACK)."""
    a, b, c, d = m[0, 0], m[0, 1], m[1, 0], m[1, 1]
    det = a * d - b * c
    ia = np.array([[d, -b], [-c, a]]) / det
    out = np.eye(3)
    out[:2, :2] = ia
    out[:2, 2] = -ia @ m[:2, 2]
    return out


def apply_homography(h: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points through a 3x3 matrix.

    Parameters
    ----------
    h : ndarray, shape (3, 3)
        Homogeneous transform.
    pts : ndarray, shape (N, 2)
        Points ``(x, y)``.

    Returns
    -------
    ndarray, shape (N, 2), float64
    """
    p = np.asarray(pts, dtype=np.float64)
    q = p @ h[:2, :2].T + h[:2, 2]
    w = p @ h[2, :2] + h[2, 2]
    return q / w[:, None]


def central_band_points(
    width: int, height: int, band_frac: float = BAND_FRAC, step: int = 4
) -> np.ndarray:
    """Grid points of the central column band used to score registration.

    The band is ``band_frac * width`` wide (at least 8 px), centred on the middle
    column, and spans the full height; points lie every ``step`` pixels.

    Returns
    -------
    ndarray, shape (N, 2), float64, pixel coordinates (x, y)
    """
    cx, _ = image_centre(width, height)
    half = max(4.0, band_frac * width / 2.0)
    xs = np.arange(math.ceil(cx - half), math.floor(cx + half) + 1, step, dtype=np.float64)
    ys = np.arange(0, height, step, dtype=np.float64)
    gx, gy = np.meshgrid(xs, ys)
    return np.column_stack([gx.ravel(), gy.ravel()])


def band_error(
    h_est: np.ndarray, h_true: np.ndarray, width: int, height: int, band_frac: float = BAND_FRAC
) -> float:
    """Mean distance in pixels between central-band points mapped by two 3x3 motions."""
    pts = central_band_points(width, height, band_frac)
    d = apply_homography(h_est, pts) - apply_homography(h_true, pts)
    return float(np.mean(np.hypot(d[:, 0], d[:, 1])))
