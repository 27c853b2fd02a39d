"""The true cylindrical panorama of a sweep, and exact frame -> cylinder coordinates.

Cylinder conventions
--------------------
A cylinder of radius 1 around the vertical (world y) axis, unrolled into an image of
``width`` columns covering 360° exactly (default ``round(2 pi f)``, so one column is
about one frame pixel at the image centre) and ``height`` rows:

* column ``x`` (pixel centre) looks at yaw ``yaw0 + 2 pi x / width``; ``x = 0`` is the
  optical-axis yaw of the sweep's first frame, and yaw grows to the right, whichever
  way the sweep pans (the cylinder is the scene, not the path: a leftward pan moves
  through decreasing columns);
* row ``y`` is at height ``h = (y - horizon_row) / f`` on the cylinder (y down), i.e. the
  world direction ``(sin yaw, h, cos yaw)``; ``horizon_row`` is the row of the horizon
  (pitch 0), in the middle of the image.

A frame at pitch 0, roll 0, focal ``f`` therefore sees the cylinder's central column at
the same vertical scale as its own central column.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import check_param
from dmpano.synth.camera import TWO_PI, Equirect, load_panorama, pixel_rays
from dmpano.synth.truth import CylinderInfo, Truth, _check_index


def cylinder_width(focal_px: float) -> int:
    """Columns of a 360° cylinder of radius ``focal_px``: ``round(2 pi f)``."""
    return max(8, round(TWO_PI * focal_px))


def render_cylinder(
    panorama_path: str | Path | Equirect | np.ndarray,
    focal_px: float,
    height_px: int,
    horizon_row: float | None = None,
    width: int | None = None,
    yaw0_deg: float = 0.0,
    supersample: int = 2,
) -> np.ndarray:
    """Render the cylindrical panorama (see the module docstring for its geometry).

    Parameters
    ----------
    panorama_path : str, Path, Equirect or ndarray
        The equirectangular panorama.
    focal_px : float
        Vertical scale: row ``y`` is at height ``(y - horizon_row) / focal_px``.
    height_px : int
        Rows.
    horizon_row : float, optional
        Row of the horizon; default ``(height_px - 1) / 2``.
    width : int, optional
        Columns for 360°; default :func:`cylinder_width` of ``focal_px``.
    yaw0_deg : float
        Yaw of column 0 (pixel centre).
    supersample : int
        Anti-aliasing factor (sample a finer grid, reduce with ``INTER_AREA``).

    Returns
    -------
    ndarray, shape (height_px, width, 3), uint8, BGR
    """
    check_param(
        isinstance(focal_px, int | float) and focal_px > 0, "focal_px", "a number > 0", focal_px
    )
    check_param(
        isinstance(height_px, int) and 1 <= height_px <= 65536,
        "height_px",
        "an int in [1, 65536]",
        height_px,
    )
    if width is None:
        width = cylinder_width(focal_px)
    check_param(isinstance(width, int) and 8 <= width <= 1 << 17, "width", "an int >= 8", width)
    check_param(
        isinstance(supersample, int) and 1 <= supersample <= 4,
        "supersample",
        "an int in [1, 4]",
        supersample,
    )
    if horizon_row is None:
        horizon_row = (height_px - 1) / 2.0
    pano = load_panorama(panorama_path)
    s = supersample
    xs = (np.arange(width * s) + 0.5) / s - 0.5
    ys = (np.arange(height_px * s) + 0.5) / s - 0.5
    yaw = math.radians(yaw0_deg) + TWO_PI * xs / width
    lam = np.mod(yaw + math.pi, TWO_PI) - math.pi  # longitude of (sin yaw, h, cos yaw)
    phi = -np.arctan((ys - horizon_row) / focal_px)  # atan2(-h, 1)
    # in runs of columns: OpenCV's remap takes fewer than 32767 of them (a 4K camera's
    # cylinder, supersampled, is 48 000 wide), and the fine grid of a run is what is held;
    # each run spans whole output columns, so INTER_AREA averages the same s x s blocks
    out = []
    for c0 in range(0, width, _RUN_COLUMNS):
        c1 = min(width, c0 + _RUN_COLUMNS)
        cols = lam[c0 * s : c1 * s]
        lam2 = np.broadcast_to(cols[None, :], (len(ys), len(cols)))
        phi2 = np.broadcast_to(phi[:, None], (len(ys), len(cols)))
        fine = pano.sample_lonlat(lam2, phi2)
        if s > 1:
            fine = cv2.resize(fine, (c1 - c0, height_px), interpolation=cv2.INTER_AREA)
        out.append(fine)
    return out[0] if len(out) == 1 else np.concatenate(out, axis=1)


#: output columns rendered at a time by :func:`render_cylinder`
_RUN_COLUMNS = 4096


def _border_points(width: int, height: int, step: float = 4.0) -> np.ndarray:
    xs = np.linspace(-0.5, width - 0.5, max(2, math.ceil(width / step) + 1))
    ys = np.linspace(-0.5, height - 0.5, max(2, math.ceil(height / step) + 1))
    return np.concatenate(
        [
            np.column_stack([xs, np.full_like(xs, -0.5)]),
            np.column_stack([xs, np.full_like(xs, height - 0.5)]),
            np.column_stack([np.full_like(ys, -0.5), ys]),
            np.column_stack([np.full_like(ys, width - 0.5), ys]),
        ]
    )


def cylinder_geometry(truth: Truth, focal_px: float | None = None, margin: int = 2) -> CylinderInfo:
    """The cylinder that holds every frame of a sweep.

    The height is the smallest even number of rows that contains every frame's border
    (exact, through the rays), plus ``margin`` rows above and below; the horizon is in
    the middle; column 0 is the first frame's yaw.

    Parameters
    ----------
    truth : Truth
    focal_px : float, optional
        Radius / vertical scale; default the sweep's base focal length.
    margin : int
    """
    f = float(truth.config.focal_px if focal_px is None else focal_px)
    border = _border_points(truth.width, truth.height)
    reach = 0.0
    for t in range(truth.n_frames):
        d = pixel_rays(truth.K[t], truth.R[t], border)
        h = d[:, 1] / np.hypot(d[:, 0], d[:, 2])
        reach = max(reach, float(np.abs(h).max()) * f)
    height = 2 * (math.ceil(reach + 0.5) + margin)
    return CylinderInfo(
        width=cylinder_width(f),
        height=height,
        focal_px=f,
        horizon_row=(height - 1) / 2.0,
        yaw0_deg=float(truth.yaw_deg[0]),
    )


def true_cylinder_coords(
    truth: Truth,
    t: int,
    xy: np.ndarray,
    cylinder: CylinderInfo | None = None,
    wrap: bool = True,
) -> np.ndarray:
    """Map pixels of frame ``t`` to cylinder pixels, exactly (through their rays).

    Parameters
    ----------
    truth : Truth
    t : int
        Frame index.
    xy : ndarray, shape (N, 2)
        Frame pixel coordinates ``(x, y)``.
    cylinder : CylinderInfo, optional
        Default ``truth.cylinder``, else :func:`cylinder_geometry` of the truth.
    wrap : bool
        True: columns wrapped into ``[-0.5, width - 0.5)`` (the cylinder image).
        False: columns unwrapped along the sweep, continuous over the frame: the yaw
        of each pixel is taken within 180° of the frame's own (unwrapped) yaw, so frames
        past the full turn land at ``x >= width`` (a rightward pan) or ``x <= -width`` (a
        leftward pan, whose frames move to decreasing ``x``).

    Returns
    -------
    ndarray, shape (N, 2), float64, cylinder pixel ``(x, y)``
    """
    t = _check_index(truth, t)
    geo = cylinder or truth.cylinder or cylinder_geometry(truth)
    pts = np.asarray(xy, dtype=np.float64)
    check_param(pts.ndim == 2 and pts.shape[1] == 2, "xy", "an (N, 2) array", pts.shape)
    d = pixel_rays(truth.K[t], truth.R[t], pts)
    rho = np.hypot(d[:, 0], d[:, 2])
    yaw_pix = np.arctan2(d[:, 0], d[:, 2])
    yaw_t = math.radians(truth.yaw_deg[t])
    yaw_pix = yaw_t + (np.mod(yaw_pix - yaw_t + math.pi, TWO_PI) - math.pi)
    x = (yaw_pix - math.radians(geo.yaw0_deg)) * geo.width / TWO_PI
    if wrap:
        x = np.mod(x + 0.5, geo.width) - 0.5
    y = geo.horizon_row + geo.focal_px * d[:, 1] / rho
    return np.column_stack([x, y])
