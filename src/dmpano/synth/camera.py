"""Exact pinhole camera inside an equirectangular panorama.

Conventions
-----------
World frame
    x right, y down, z forward (yaw 0, pitch 0 looks along +z). Angles are radians in
    this module; the sweep records degrees.
Equirectangular panorama of size ``(Wp, Hp)``
    Longitude ``lam = atan2(dx, dz)`` in [-pi, pi) runs left to right across the
    columns, ``col = (lam / (2 pi) + 0.5) * Wp - 0.5``; latitude
    ``phi = atan2(-dy, hypot(dx, dz))`` runs from +pi/2 (top) to -pi/2 (bottom),
    ``row = (0.5 - phi / pi) * Hp - 0.5``. Pixel centres follow :mod:`dmpano.geometry`
    (origin at the centre of the top-left pixel), so lam = 0, phi = 0 is the point
    ``((Wp - 1) / 2, (Hp - 1) / 2)``.
Camera rotation
    ``R = Rz(roll) @ Rx(pitch) @ Ry(yaw)`` maps world vectors to camera vectors
    (camera x right, y down, z along the optical axis). The optical axis in the world is
    ``R.T @ (0, 0, 1) = (cos(pitch) sin(yaw), -sin(pitch), cos(pitch) cos(yaw))``:

    * yaw > 0 pans the camera to the right (towards +x, larger longitude);
    * pitch > 0 looks up (towards -y, larger latitude);
    * roll > 0 turns the camera counter-clockwise as seen by its operator, so the
      image content turns *clockwise* on screen (a point above the centre moves right).

    With these signs, the small-angle motion of frame t to frame t-1 is the paper's
    similarity (:class:`dmpano.geometry.Similarity`) with ``Tu ~ f * dyaw``,
    ``Tv ~ -f * dpitch``, ``alpha ~ droll`` and ``s = f_t / f_{t-1}``, where
    ``d* = (*)_t - (*)_{t-1}``.
Intrinsics
    ``K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]`` with ``cx = (W - 1) / 2``,
    ``cy = (H - 1) / 2``. A frame pixel ``p = (x, y, 1)`` sees the world ray
    ``R.T @ inv(K) @ p``.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import InputError, check_param
from dmpano.io.image import imread
from dmpano.io.names import display_path

TWO_PI = 2.0 * math.pi

#: columns copied from each side of the panorama so that bilinear sampling wraps the seam
SEAM_PAD = 4


# --------------------------------------------------------------------------- rotations


def rot_yaw(yaw: float) -> np.ndarray:
    """``Ry(yaw)``, 3x3 float64, world -> camera part of a pan to the right by ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def rot_pitch(pitch: float) -> np.ndarray:
    """``Rx(pitch)``, 3x3 float64, world -> camera part of a tilt up by ``pitch``."""
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def rot_roll(roll: float) -> np.ndarray:
    """``Rz(roll)``, 3x3 float64; positive ``roll`` turns the image content clockwise."""
    c, s = math.cos(roll), math.sin(roll)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_matrix(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """World -> camera rotation ``Rz(roll) @ Rx(pitch) @ Ry(yaw)`` (angles in radians).

    Returns
    -------
    ndarray, shape (3, 3), float64
    """
    return rot_roll(roll) @ rot_pitch(pitch) @ rot_yaw(yaw)


def rotation_angles(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_matrix`: ``(yaw, pitch, roll)`` in radians.

    Valid for |pitch| < pi/2; yaw is returned in (-pi, pi].
    """
    r = np.asarray(r, dtype=np.float64)
    # third row of R is the optical axis in world coordinates
    ax = r[2]
    yaw = math.atan2(ax[0], ax[2])
    pitch = math.atan2(-ax[1], math.hypot(ax[0], ax[2]))
    # R @ Ry(yaw).T @ Rx(pitch).T = Rz(roll)
    rz = r @ rot_yaw(yaw).T @ rot_pitch(pitch).T
    roll = math.atan2(rz[1, 0], rz[0, 0])
    return yaw, pitch, roll


def intrinsics(focal: float, width: int, height: int) -> np.ndarray:
    """``K`` of a ``width x height`` frame with focal length ``focal`` pixels (3x3 float64)."""
    return np.array(
        [[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


def supersampled_intrinsics(k: np.ndarray, factor: int) -> np.ndarray:
    """``K`` of the same camera on a grid ``factor`` times finer.

    Pixel ``xs`` of the fine grid has its centre at frame coordinate
    ``(xs + 0.5) / factor - 0.5``, so averaging ``factor x factor`` blocks (``INTER_AREA``)
    gives back the frame's pixel grid exactly.
    """
    s = float(factor)
    sm = np.array([[s, 0.0, (s - 1.0) / 2.0], [0.0, s, (s - 1.0) / 2.0], [0.0, 0.0, 1.0]])
    return sm @ np.asarray(k, dtype=np.float64)


def relative_homography(
    k_src: np.ndarray, r_src: np.ndarray, k_dst: np.ndarray, r_dst: np.ndarray
) -> np.ndarray:
    """Pixel homography from a source view to a destination view of the same centre.

    ``H = K_dst @ R_dst @ R_src.T @ inv(K_src)``, normalised so that ``H[2, 2] == 1``.
    With ``src = t`` and ``dst = t - 1`` this is the true ``to_prev`` of frame ``t``.

    Returns
    -------
    ndarray, shape (3, 3), float64
    """
    h = k_dst @ r_dst @ r_src.T @ np.linalg.inv(k_src)
    return h / h[2, 2]


# --------------------------------------------------------------------------- rays


def pixel_rays(k: np.ndarray, r: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """World unit rays seen by frame pixels.

    Parameters
    ----------
    k, r : ndarray, shape (3, 3)
        Intrinsics and world -> camera rotation.
    xy : ndarray, shape (N, 2)
        Pixel coordinates ``(x, y)``.

    Returns
    -------
    ndarray, shape (N, 3), float64, unit vectors ``R.T @ inv(K) @ (x, y, 1)``.
    """
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    ph = np.column_stack([p, np.ones(len(p))])
    d = ph @ np.linalg.inv(k).T @ r  # (R.T @ Kinv @ p).T == p.T @ Kinv.T @ R
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def project_rays(k: np.ndarray, r: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world directions into a frame.

    Parameters
    ----------
    k, r : ndarray, shape (3, 3)
    d : ndarray, shape (N, 3)
        World directions (need not be unit).

    Returns
    -------
    xy : ndarray, shape (N, 2), float64
        Pixel coordinates (NaN for directions behind the camera).
    in_front : ndarray, shape (N,), bool
    """
    c = np.asarray(d, dtype=np.float64).reshape(-1, 3) @ r.T @ k.T
    in_front = c[:, 2] > 1e-12
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = c[:, :2] / c[:, 2:3]
    xy[~in_front] = np.nan
    return xy, in_front


def directions_to_lonlat(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Longitude ``atan2(dx, dz)`` and latitude ``atan2(-dy, hypot(dx, dz))`` (radians)."""
    d = np.asarray(d)
    lam = np.arctan2(d[..., 0], d[..., 2])
    phi = np.arctan2(-d[..., 1], np.hypot(d[..., 0], d[..., 2]))
    return lam, phi


def lonlat_to_directions(lam: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit world directions, shape ``lam.shape + (3,)``, of longitudes / latitudes (radians)."""
    lam = np.asarray(lam, dtype=np.float64)
    phi = np.asarray(phi, dtype=np.float64)
    cp = np.cos(phi)
    return np.stack([cp * np.sin(lam), -np.sin(phi), cp * np.cos(lam)], axis=-1)


def lonlat_to_equirect(
    lam: np.ndarray, phi: np.ndarray, pano_width: int, pano_height: int
) -> np.ndarray:
    """Equirect pixel ``(col, row)``, shape ``lam.shape + (2,)``, of longitude / latitude."""
    col = (np.asarray(lam) / TWO_PI + 0.5) * pano_width - 0.5
    row = (0.5 - np.asarray(phi) / math.pi) * pano_height - 0.5
    return np.stack([col, row], axis=-1)


def equirect_to_lonlat(
    xy: np.ndarray, pano_width: int, pano_height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`lonlat_to_equirect` for points ``xy`` of shape (..., 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    lam = ((xy[..., 0] + 0.5) / pano_width - 0.5) * TWO_PI
    phi = (0.5 - (xy[..., 1] + 0.5) / pano_height) * math.pi
    return lam, phi


# --------------------------------------------------------------------------- panorama


class Equirect:
    """An equirectangular panorama ready for fast, seam-aware sampling.

    Parameters
    ----------
    image : ndarray, shape (Hp, Wp, 3) or (Hp, Wp), uint8
        The panorama (BGR, as OpenCV reads it). ``Wp`` should be ``2 * Hp``; other
        aspect ratios are accepted and sampled with the same formulas.
    name : str
        Label recorded in the truth (e.g. the file name).

    Notes
    -----
    The image is padded with :data:`SEAM_PAD` columns copied from the opposite side,
    so bilinear sampling across longitude +-pi is continuous. Rows beyond the poles are
    replicated (``BORDER_REPLICATE``), which is exact enough for views that stay away
    from the poles (the sweeps tilt by a few degrees only).
    """

    def __init__(self, image: np.ndarray, name: str = "panorama") -> None:
        check_param(
            isinstance(image, np.ndarray)
            and image.dtype == np.uint8
            and image.ndim in (2, 3)
            and image.shape[0] >= 4
            and image.shape[1] >= 2 * SEAM_PAD + 4,
            "image",
            "a uint8 array of shape (Hp, Wp[, 3]) at least 4 x 16 pixels",
            getattr(image, "shape", type(image).__name__),
        )
        self.name = name
        self.height, self.width = int(image.shape[0]), int(image.shape[1])
        self.channels = 1 if image.ndim == 2 else int(image.shape[2])
        p = SEAM_PAD
        self._padded = np.ascontiguousarray(
            np.concatenate([image[:, -p:], image, image[:, :p]], axis=1)
        )

    @classmethod
    def load(cls, path: str | Path) -> Equirect:
        """Read a panorama file (JPEG/PNG, colour) with OpenCV.

        Raises
        ------
        InputError
            When the file is missing or not a readable image.
        """
        path = Path(path)
        if not path.is_file():
            raise InputError(f"panorama {display_path(path)!r} does not exist or is not a file")
        try:  # dmpano's imread takes any file name (cv2.imread crashes on non-UTF-8 ones)
            image = imread(path)
        except InputError as exc:
            raise InputError(f"panorama {display_path(path)!r} is not an image: {exc}") from exc
        return cls(image, name=path.name)

    @property
    def image(self) -> np.ndarray:
        """The panorama without its seam padding (a view, do not modify)."""
        return self._padded[:, SEAM_PAD : SEAM_PAD + self.width]

    def paste(self, x0: int, y0: int, patch: np.ndarray) -> None:
        """Write ``patch`` (h, w[, 3]) uint8 into the panorama with its top-left pixel at
        ``(x0, y0)``, its columns wrapping past the right edge (the seam padding is kept in
        step). For the sweeps' dynamic textures, on a copy owned by the sweep."""
        h, w = patch.shape[:2]
        cols = np.arange(x0, x0 + w) % self.width
        self._padded[y0 : y0 + h, cols + SEAM_PAD] = patch
        p = SEAM_PAD
        self._padded[:, :p] = self._padded[:, self.width : self.width + p]
        self._padded[:, -p:] = self._padded[:, p : 2 * p]

    @property
    def pixels_per_radian(self) -> float:
        """Sampling density along the equator (pixels per radian)."""
        return self.width / TWO_PI

    def maps_from_lonlat(self, lam: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps (float32) into the padded image for longitudes / latitudes."""
        kx = np.float32(self.width / TWO_PI)
        bx = np.float32(self.width / 2.0 - 0.5 + SEAM_PAD)
        ky = np.float32(-self.height / math.pi)
        by = np.float32(self.height / 2.0 - 0.5)
        map_x = lam.astype(np.float32, copy=False) * kx + bx
        map_y = phi.astype(np.float32, copy=False) * ky + by
        return map_x, map_y

    def remap(self, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
        """Bilinear sampling of the padded image at maps from :meth:`maps_from_lonlat`."""
        return cv2.remap(
            self._padded, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )

    def sample_lonlat(self, lam: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Bilinear colours at longitudes / latitudes of any 2-D shape ``(h, w)``.

        Returns
        -------
        ndarray, shape (h, w, C) or (h, w), uint8
        """
        mx, my = self.maps_from_lonlat(np.atleast_2d(lam), np.atleast_2d(phi))
        return self.remap(mx, my)

    def render(
        self, r: np.ndarray, focal: float, width: int, height: int, supersample: int = 2
    ) -> np.ndarray:
        """Render the pinhole view ``(R, K(focal, width, height))``.

        The view is sampled bilinearly on a grid ``supersample`` times finer than the
        frame and reduced with ``cv2.INTER_AREA`` (box filter), which keeps the
        ~11 px/deg panorama from aliasing into a ~7 px/deg frame.

        Parameters
        ----------
        r : ndarray, shape (3, 3)
            World -> camera rotation.
        focal : float
            Focal length in frame pixels.
        width, height : int
            Frame size.
        supersample : int
            Fine-grid factor (1 = plain bilinear sampling).

        Returns
        -------
        ndarray, shape (height, width, C) (or (height, width) for a grey panorama), uint8
        """
        s = int(supersample)
        fine, _ = self.render_fine(r, focal, width, height, s)
        if s == 1:
            return fine
        return cv2.resize(fine, (width, height), interpolation=cv2.INTER_AREA)

    def render_fine(
        self, r: np.ndarray, focal: float, width: int, height: int, supersample: int
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The fine grid of :meth:`render` before reduction, and its world rays.

        Returns
        -------
        fine : ndarray, shape (height * s, width * s, C), uint8
            Fine-grid pixel ``(xs, ys)`` sits at frame coordinate ``((xs + 0.5) / s - 0.5,
            (ys + 0.5) / s - 0.5)`` (see :func:`supersampled_intrinsics`).
        rays : tuple of 3 ndarrays, each shape (height * s, width * s), float32
            World ray components ``(dx, dy, dz)`` of each fine pixel (not normalised;
            ``R @ d`` has camera z = 1).
        """
        s = int(supersample)
        ks = supersampled_intrinsics(intrinsics(focal, width, height), s)
        fs, cxs, cys = ks[0, 0], ks[0, 2], ks[1, 2]
        a = ((np.arange(width * s) - cxs) / fs).astype(np.float32)[None, :]
        b = ((np.arange(height * s) - cys) / fs).astype(np.float32)[:, None]
        rt = np.asarray(r, dtype=np.float64).T.astype(np.float32)
        # d = R.T @ (a, b, 1): separable in a (columns) and b (rows)
        dx = a * rt[0, 0] + (b * rt[0, 1] + rt[0, 2])
        dy = a * rt[1, 0] + (b * rt[1, 1] + rt[1, 2])
        dz = a * rt[2, 0] + (b * rt[2, 1] + rt[2, 2])
        lam = np.arctan2(dx, dz)
        phi = np.arctan2(-dy, np.hypot(dx, dz))
        mx, my = self.maps_from_lonlat(lam, phi)
        return self.remap(mx, my), (dx, dy, dz)


def load_panorama(panorama: str | Path | Equirect | np.ndarray) -> Equirect:
    """Accept a path, an :class:`Equirect` or a uint8 image array and return an Equirect."""
    if isinstance(panorama, Equirect):
        return panorama
    if isinstance(panorama, np.ndarray):
        return Equirect(panorama)
    check_param(
        isinstance(panorama, str | Path),
        "panorama",
        "a path, an Equirect or a uint8 image array",
        type(panorama).__name__,
    )
    return Equirect.load(panorama)
