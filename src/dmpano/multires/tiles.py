"""Tiles of the panorama for the viewer (§6 of the paper: a multi-resolution browser view).

The cylinder (``panorama.jpg``) is reprojected onto the equirectangular sphere that Photo
Sphere Viewer's *equirectangular-tiles* adapter loads level by level: a small cropped
**base** image first (shown at once, the whole view), then, as the view needs them, tiles
of ever wider *levels* (each the full ``width x width/2`` sphere cut into ``cols x rows``
square tiles, both powers of two, ``rows = cols / 2``). Only the tiles that meet the
cylinder's band of latitudes (and, for a partial panorama, its span of yaw) are written;
the viewer asks for no other (``row_range`` / ``col_range`` in the layout), so a 20k-pixel
panorama opens with one small base image and the handful of tiles in view.

Conventions
-----------
Cylinder (input, ``H x W``): for a 360° panorama column ``x`` (pixel centre) looks at yaw
``2 pi (x + 0.5) / W``; for a partial one at yaw ``(x + 0.5) / focal_px`` from its left
edge. Row ``y`` is at height ``(y - horizon_row) / focal_px`` on the unit cylinder, i.e. at
latitude ``-atan((y - horizon_row) / focal_px)`` (positive *up* here).

Sphere level of width ``Wl`` (``Hl = Wl / 2``): column ``xe`` at yaw ``2 pi (xe + 0.5) / Wl``
(the same yaw origin as the cylinder), row ``ye`` at latitude ``pi/2 - pi (ye + 0.5) / Hl``.
Tile ``(col, row)`` of a level shows sphere pixels ``[col T, (col+1) T) x [row T, (row+1) T)``
with ``T = Wl / cols`` (the tile size); its image also holds the ``P`` (the level's
``padding``) sphere pixels around them, so it is ``T + 2P`` pixels square and its pixel
``(x, y)`` is sphere pixel ``(col T - P + x, row T - P + y)`` (columns wrapping round
360°). The viewer maps the tile's faces to the inner ``T x T`` pixels: a texture sampler
then interpolates across a tile's border as it does inside, where without the padding it
clamps to the edge pixel and each border shows as a line. Pixels outside the cylinder are
black.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import OutputError, check_param

#: nominal tile edge, pixels (a level's tiles are this size or a little smaller)
TILE_SIZE = 512
#: widest base image, pixels of the full sphere (the first thing the browser loads)
BASE_WIDTH = 2048
#: the viewer's sphere has 64 x 32 faces: a level may have at most 64 columns
MAX_COLS = 64
#: where the tiles go inside the bundle (the manifest's ``panorama.tiles.base_url``)
TILES_DIR = "tiles/panorama"
#: sphere pixels each tile image holds beyond its own on every side (see the module
#: docstring): one JPEG MCU (16 x 16 with 4:2:0 chroma), and tile sizes are multiples of it,
#: so that a tile's padding and its neighbour's own pixels there are the same blocks of the
#: same pixels, decoded alike (with 1 or 2, each image has its own JPEG error there and the
#: border still shows, at half the contrast); the mipmaps' texels align across it too
TILE_PADDING = 16
#: tile file names under ``base_url``
TILE_PATTERN = "{level}/{row}_{col}.jpg"


def _next_pow2(n: float) -> int:
    return 1 << max(0, math.ceil(math.log2(max(1.0, n))))


def plan_levels(full_width: float, tile_size: int = TILE_SIZE) -> list[dict]:
    """The tile levels for a sphere ``full_width`` pixels round, coarsest first.

    The finest level has about ``full_width`` columns of pixels (never fewer, and fewer
    than ``16 cols`` more: the tile size is a multiple of :data:`TILE_PADDING`), in
    ``cols`` tiles (a power of two, at most :data:`MAX_COLS`); each coarser level halves
    ``cols`` and the width, keeping the tile size, down to 4 columns or about the base
    image's width, whichever comes first.

    Returns
    -------
    list of dict
        ``{"width", "cols", "rows", "tile_size"}`` per level, widths increasing.
    """
    cols = min(MAX_COLS, _next_pow2(full_width / tile_size))
    cols = max(cols, 4)
    size = TILE_PADDING * math.ceil(full_width / cols / TILE_PADDING)
    base = base_width(full_width)
    levels = [{"width": cols * size, "cols": cols, "rows": cols // 2, "tile_size": size}]
    while levels[-1]["cols"] > 4 and levels[-1]["width"] // 2 > base:
        c = levels[-1]["cols"] // 2
        levels.append({"width": c * size, "cols": c, "rows": c // 2, "tile_size": size})
    return levels[::-1]


def base_width(full_width: float) -> int:
    """Width of the base sphere: at most :data:`BASE_WIDTH`, half the panorama's when that
    is smaller (so that the first tile level always adds detail), even, at least 256."""
    return max(256, 2 * (min(BASE_WIDTH, int(full_width) // 2) // 2))


class _Sampler:
    """Samples the cylinder at sphere pixels of one level (``cv2.remap``, bilinear).

    The cylinder is first shrunk to about the level's resolution (``INTER_AREA``, so a
    coarse level is not aliased); a wrapping panorama gets one column of the other edge on
    each side so that the seam interpolates across 360°.
    """

    def __init__(self, pano, focal_px, horizon_row, wraps, level_width):
        h, w = pano.shape[:2]
        self.wraps = wraps
        # cylinder pixels per radian of yaw
        self.px_per_rad = w / (2 * math.pi) if wraps else focal_px
        scale = (level_width / (2 * math.pi)) / self.px_per_rad
        if scale < 1:
            sw, sh = max(2, round(w * scale)), max(2, round(h * scale))
            small = cv2.resize(pano, (sw, sh), interpolation=cv2.INTER_AREA)
        else:
            small = pano
        self.sx = small.shape[1] / w
        self.sy = small.shape[0] / h
        self.w_small = small.shape[1]
        if wraps:
            small = np.concatenate([small[:, -1:], small, small[:, :1]], axis=1)
        self.small = np.ascontiguousarray(small)
        self.focal = focal_px
        self.horizon = horizon_row
        self.height = h
        self.level_width = level_width

    def sample(self, x0: int, x1: int, y0: int, y1: int) -> np.ndarray:
        """Sphere pixels ``[x0, x1) x [y0, y1)`` of the level, BGR uint8."""
        wl = self.level_width
        xe = np.arange(x0, x1, dtype=np.float64)
        ye = np.arange(y0, y1, dtype=np.float64)
        yaw = 2 * math.pi * (xe + 0.5) / wl
        x_cyl = yaw * self.px_per_rad - 0.5
        lat = math.pi / 2 - math.pi * (ye + 0.5) / (wl / 2)
        # rows far outside the band are clipped (tan grows without bound towards a pole)
        y_cyl = np.clip(self.horizon - self.focal * np.tan(lat), -4.0, self.height + 3.0)
        xs = (x_cyl + 0.5) * self.sx - 0.5
        if self.wraps:
            xs = np.mod(xs + 0.5, self.w_small) - 0.5 + 1  # +1: the padded column
        ys = (y_cyl + 0.5) * self.sy - 0.5
        map_x = np.broadcast_to(xs.astype(np.float32)[None, :], (len(ye), len(xe)))
        map_y = np.broadcast_to(ys.astype(np.float32)[:, None], (len(ye), len(xe)))
        return cv2.remap(
            self.small,
            np.ascontiguousarray(map_x),
            np.ascontiguousarray(map_y),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )


def latitude_range(height: int, focal_px: float, horizon_row: float) -> tuple[float, float]:
    """Latitudes (radians, positive up) of the cylinder's bottom and top edges."""
    top = math.atan((horizon_row + 0.5) / focal_px)
    bottom = -math.atan((height - 0.5 - horizon_row) / focal_px)
    return bottom, top


def filled_rows(panorama: np.ndarray, min_fill: float = 0.98) -> tuple[int, int]:
    """First and last rows of ``panorama`` whose pixels are at least ``min_fill`` non-black.

    The cylinder's outermost rows are often only partly covered by the sweep (the camera's
    tilt wobbles); the viewer keeps the view inside the filled band. Falls back to the
    whole height when no row is that full.
    """
    filled = (panorama.max(axis=2) > 8).mean(axis=1) >= min_fill
    rows = np.flatnonzero(filled)
    if rows.size == 0:
        return 0, panorama.shape[0] - 1
    return int(rows[0]), int(rows[-1])


def _rows_of(lat_range, sphere_height):
    """Sphere rows (edges, may be fractional) of a latitude range: (v_top, v_bottom)."""
    bottom, top = lat_range
    v_top = (math.pi / 2 - top) / math.pi * sphere_height
    v_bot = (math.pi / 2 - bottom) / math.pi * sphere_height
    return v_top, v_bot


def _encode(path: Path, img: np.ndarray, quality: int) -> None:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise OutputError(f"could not encode tile {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(buf.tobytes())


def write_tiles(
    bundle_dir: str | Path,
    panorama: np.ndarray,
    *,
    focal_px: float,
    horizon_row: float,
    wraps: bool,
    quality: int = 85,
    tile_size: int = TILE_SIZE,
) -> dict:
    """Write the base image and the tile levels of ``panorama`` under ``bundle_dir``.

    Parameters
    ----------
    bundle_dir : str or Path
        The (temporary) bundle folder; files go to ``bundle_dir/tiles/panorama/``.
    panorama : ndarray, shape (H, W, 3), uint8
        The cylinder, BGR (see the module docstring for its coordinates).
    focal_px : float
        Cylinder radius, pixels (``W / 2 pi`` for a 360° panorama).
    horizon_row : float
        Row of latitude 0 (pixel-centre coordinates).
    wraps : bool
        Whether the panorama is a closed 360° turn.
    quality : int
        JPEG quality of the tiles and the base.
    tile_size : int
        Nominal tile edge (pixels).

    Returns
    -------
    dict
        The manifest's ``panorama.tiles`` (see docs/bundle.md): ``base_url``,
        ``tile_pattern``, ``pitch_range_deg`` (the latitudes of the filled rows, see
        :func:`filled_rows`: the view is kept inside them), ``yaw_range_deg`` (null when
        wrapping),
        ``base`` (``image``, ``full_width``, ``full_height``, ``cropped_x``, ``cropped_y``,
        ``cropped_width``, ``cropped_height``) and ``levels`` (coarsest first: ``width``,
        ``cols``, ``rows``, ``tile_size``, ``padding`` (:data:`TILE_PADDING`),
        ``col_range``, ``row_range`` — half-open ranges of the tiles written).
    """
    check_param(
        isinstance(panorama, np.ndarray)
        and panorama.dtype == np.uint8
        and panorama.ndim == 3
        and panorama.shape[2] == 3
        and min(panorama.shape[:2]) >= 2,
        "panorama",
        "a uint8 BGR image of shape (H, W, 3), at least 2 x 2",
        getattr(panorama, "shape", panorama),
    )
    check_param(
        math.isfinite(focal_px) and focal_px > 0, "focal_px", "a finite number > 0", focal_px
    )
    check_param(math.isfinite(horizon_row), "horizon_row", "a finite number", horizon_row)
    check_param(
        isinstance(tile_size, int) and 64 <= tile_size <= 4096,
        "tile_size",
        "an int in [64, 4096]",
        tile_size,
    )
    root = Path(bundle_dir) / TILES_DIR
    h, w = panorama.shape[:2]
    full = float(w) if wraps else 2 * math.pi * focal_px
    span = 2 * math.pi if wraps else min(2 * math.pi, w / focal_px)
    lat = latitude_range(h, focal_px, horizon_row)

    def cols_of(width):  # sphere columns (edges) covered by the panorama at a level width
        return width if wraps else min(width, math.ceil(span / (2 * math.pi) * width))

    levels = []
    for k, lv in enumerate(plan_levels(full, tile_size)):
        t = lv["tile_size"]
        sampler = _Sampler(panorama, focal_px, horizon_row, wraps, lv["width"])
        v_top, v_bot = _rows_of(lat, lv["width"] / 2)
        r0 = max(0, int(v_top // t))
        r1 = min(lv["rows"], math.ceil(v_bot / t))
        c1 = min(lv["cols"], math.ceil(cols_of(lv["width"]) / t))
        pad = TILE_PADDING
        for r in range(r0, r1):
            strip = sampler.sample(-pad, c1 * t + pad, r * t - pad, (r + 1) * t + pad)
            for c in range(c1):
                name = TILE_PATTERN.format(level=k, row=r, col=c)
                _encode(root / name, strip[:, c * t : (c + 1) * t + 2 * pad], quality)
        levels.append({**lv, "padding": pad, "col_range": [0, c1], "row_range": [r0, r1]})

    bw = base_width(full)
    v_top, v_bot = _rows_of(lat, bw / 2)
    y0 = max(0, math.floor(v_top))
    y1 = min(bw // 2, math.ceil(v_bot))
    x1 = cols_of(bw)
    base = _Sampler(panorama, focal_px, horizon_row, wraps, bw).sample(0, x1, y0, y1)
    _encode(root / "base.jpg", base, quality)
    r_top, r_bot = filled_rows(panorama)
    view_lat = (
        -math.atan((r_bot + 0.5 - horizon_row) / focal_px),
        math.atan((horizon_row - (r_top - 0.5)) / focal_px),
    )
    return {
        "base_url": TILES_DIR,
        "tile_pattern": TILE_PATTERN,
        "pitch_range_deg": [math.degrees(view_lat[0]), math.degrees(view_lat[1])],
        "yaw_range_deg": None if wraps else [0.0, math.degrees(span)],
        "base": {
            "image": "base.jpg",
            "full_width": bw,
            "full_height": bw // 2,
            "cropped_x": 0,
            "cropped_y": y0,
            "cropped_width": x1,
            "cropped_height": y1 - y0,
        },
        "levels": levels,
    }
