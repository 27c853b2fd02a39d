"""Hierarchical SAD block matching (§2.2, steps 1-2).

One coarse-to-fine driver (:func:`match_hierarchy`) calls one per-level solver
(:func:`solve_level`). Every level has its own grid of non-overlapping ``b x b`` blocks;
a block inherits twice its parent's displacement as the centre of its search window.

Displacements ``(dx, dy)`` are in pixels of their level: the block whose top-left pixel
is at ``(x0, y0)`` in the reference matches the current frame at ``(x0 + dx, y0 + dy)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cache

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: a level whose SAD cube has at most this many pixel differences (or that has more than
#: _LOOP_LIMIT candidates) is solved in one broadcast pass; larger ones with one OpenCV
#: pass per candidate displacement (measured crossover on 384x288 frames)
_BROADCAST_SIZE = 400_000
_LOOP_LIMIT = 49
#: fewest textured, valid parent blocks for textured-only inheritance (else the paper's)
MIN_TEXTURED_PARENTS = 3
#: a broadcast SAD cube of more bytes than this is computed a block at a time
_CUBE_CHUNK = 2 * 2**20


def build_pyramid(grey: np.ndarray, levels: int) -> list[np.ndarray]:
    """Gaussian pyramid of a grey image.

    Parameters
    ----------
    grey : ndarray, shape (H, W), uint8
    levels : int
        Number of levels; level 0 is ``grey`` itself, level l is ``2**l`` times smaller.

    Returns
    -------
    list of ndarray (H_l, W_l), uint8
    """
    pyr = [grey]
    for _ in range(1, levels):
        pyr.append(cv2.pyrDown(pyr[-1]))
    return pyr


def coarsest_level(width: int, height: int, block: int, size_factor: float) -> int:
    """The coarsest level whose smaller side is still at least ``size_factor * block`` (§2.2)."""
    level, side = 0, min(width, height)
    while side // 2 >= size_factor * block:
        side //= 2
        level += 1
    return level


@dataclass(frozen=True)
class Grid:
    """Non-overlapping block grid of one level.

    Attributes
    ----------
    block : int
        Block side in pixels of this level.
    ny, nx : int
        Blocks per column and per row; blocks cover ``[0, nx*block) x [0, ny*block)``
        (the remainder strip at the right and bottom is not matched).
    """

    block: int
    ny: int
    nx: int

    @staticmethod
    def for_image(shape: tuple[int, int], block: int) -> Grid:
        b = min(block, shape[0], shape[1])
        return Grid(b, max(1, shape[0] // b), max(1, shape[1] // b))

    @property
    def count(self) -> int:
        return self.ny * self.nx

    def origins(self) -> np.ndarray:
        """(B, 2) int64 block top-left corners ``(x0, y0)``, row-major (read-only, cached)."""
        return _origins(self.block, self.ny, self.nx)

    def centres(self) -> np.ndarray:
        """(B, 2) float64 block centres in pixel coordinates of this level."""
        return self.origins() + (self.block - 1) / 2.0


@cache
def _origins(block: int, ny: int, nx: int) -> np.ndarray:
    ys, xs = np.mgrid[0:ny, 0:nx]
    out = np.column_stack([xs.ravel() * block, ys.ravel() * block]).astype(np.int64)
    out.flags.writeable = False
    return out


@cache
def _offsets(rx: int, ry: int) -> tuple[np.ndarray, np.ndarray]:
    """Candidate offsets ``(ddx, ddy)``, each (nd,), row-major over (dy, dx)."""
    ddy, ddx = np.mgrid[-ry : ry + 1, -rx : rx + 1]
    ddx, ddy = ddx.ravel(), ddy.ravel()
    ddx.flags.writeable = ddy.flags.writeable = False
    return ddx, ddy


@dataclass
class LevelMatch:
    """Result of matching one level.

    Attributes
    ----------
    disp : ndarray, shape (B, 2), float64
        Best displacement per block (integer unless sub-pixel refined).
    sad : ndarray, shape (B,), float64
        SAD of the best integer match.
    valid : ndarray, shape (B,), bool
        The match lies inside the current image and is not on the window's edge.
    inside : ndarray, shape (B,), bool
        The match lies inside the current image (whatever the window's edge).
    edge_x, edge_y : ndarray, shape (B,), bool
        The best SAD lies on the window's left or right (top or bottom) edge: that
        component of the displacement is not measured (along a straight edge it seldom
        is, see :func:`dmpano.motion.robust.block_aperture`).
    """

    disp: np.ndarray
    sad: np.ndarray
    valid: np.ndarray
    inside: np.ndarray
    edge_x: np.ndarray
    edge_y: np.ndarray


def solve_level(
    ref: np.ndarray,
    cur: np.ndarray,
    grid: Grid,
    pred: np.ndarray,
    radius: tuple[int, int],
    subpixel: bool = False,
) -> LevelMatch:
    """Per-level solver: exhaustive SAD search of every block around its predicted displacement.

    Among equal best SADs the smallest total displacement wins (§2.2 step 2).

    Parameters
    ----------
    ref, cur : ndarray, shape (H, W), uint8
        Reference and current images of this level.
    grid : Grid
    pred : ndarray, shape (B, 2), int
        Predicted displacement ``(dx, dy)`` per block.
    radius : (rx, ry)
        Search radius around the prediction.
    subpixel : bool
        Refine each interior minimum with a 1D parabola along x and along y.
    """
    b, rx, ry = grid.block, int(radius[0]), int(radius[1])
    h, w = ref.shape
    pred = np.asarray(pred, dtype=np.int64)
    org = grid.origins()
    # pad the current frame so every search window is inside the array
    pad_x = int(
        max(0, rx - (org[:, 0] + pred[:, 0]).min(), (org[:, 0] + pred[:, 0]).max() + b + rx - w)
    )
    pad_y = int(
        max(0, ry - (org[:, 1] + pred[:, 1]).min(), (org[:, 1] + pred[:, 1]).max() + b + ry - h)
    )
    curp = cv2.copyMakeBorder(cur, pad_y, pad_y, pad_x, pad_x, cv2.BORDER_REFLECT_101)
    sx, sy = b + 2 * rx, b + 2 * ry
    wx = org[:, 0] + pred[:, 0] - rx + pad_x
    wy = org[:, 1] + pred[:, 1] - ry + pad_y
    windows = sliding_window_view(curp, (sy, sx))[wy, wx]  # (B, sy, sx)
    nd_y, nd_x = 2 * ry + 1, 2 * rx + 1
    if nd_y * nd_x > _LOOP_LIMIT or grid.count * nd_y * nd_x * b * b <= _BROADCAST_SIZE:
        sad = _sad_broadcast(ref, windows, grid)
    else:
        sad = _sad_tiles(ref, windows, grid, rx, ry)
    # sad: (B, nd_y, nd_x) int; candidate total displacement for tie-breaking
    flat = sad.reshape(grid.count, -1)
    best = flat.min(axis=1)
    ddx, ddy = _offsets(rx, ry)
    tot2 = (pred[:, 0:1] + ddx[None]) ** 2 + (pred[:, 1:2] + ddy[None]) ** 2
    tie = np.where(flat == best[:, None], tot2, np.iinfo(np.int64).max)
    k = tie.argmin(axis=1)
    iy, ix = np.divmod(k, nd_x)
    disp = np.column_stack([pred[:, 0] + ix - rx, pred[:, 1] + iy - ry]).astype(np.float64)
    in_x, in_y = (ix > 0) & (ix < nd_x - 1), (iy > 0) & (iy < nd_y - 1)
    interior = in_x & in_y
    if subpixel:
        rows = np.arange(grid.count)
        s0 = flat[rows, k].astype(np.float64)
        ixc, iyc = np.clip(ix, 1, nd_x - 2), np.clip(iy, 1, nd_y - 2)
        sl = sad[rows, iy, ixc - 1].astype(np.float64)
        sr = sad[rows, iy, ixc + 1].astype(np.float64)
        su = sad[rows, iyc - 1, ix].astype(np.float64)
        sd = sad[rows, iyc + 1, ix].astype(np.float64)
        # each axis refined where its own minimum is interior (a block on a vertical
        # edge has its x measured even when its y ran to the window's edge)
        disp[:, 0] += np.where(in_x, _parabola(sl, s0, sr), 0.0)
        disp[:, 1] += np.where(in_y, _parabola(su, s0, sd), 0.0)
    inside = (
        (org[:, 0] + disp[:, 0] >= 0)
        & (org[:, 0] + disp[:, 0] + b <= w)
        & (org[:, 1] + disp[:, 1] >= 0)
        & (org[:, 1] + disp[:, 1] + b <= h)
    )
    return LevelMatch(
        disp=disp,
        sad=best.astype(np.float64),
        valid=inside & interior,
        inside=inside,
        edge_x=~in_x,
        edge_y=~in_y,
    )


def _parabola(sm: np.ndarray, s0: np.ndarray, sp: np.ndarray) -> np.ndarray:
    """Offset in (-0.5, 0.5) of the vertex of the parabola through (-1, sm), (0, s0), (1, sp)."""
    den = sm - 2.0 * s0 + sp
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den > 0, 0.5 * (sm - sp) / den, 0.0)
    return np.clip(off, -0.5, 0.5)


def _ref_blocks(ref: np.ndarray, grid: Grid) -> np.ndarray:
    b = grid.block
    return ref[: grid.ny * b, : grid.nx * b].reshape(grid.ny, b, grid.nx, b)


def _sad_broadcast(ref: np.ndarray, windows: np.ndarray, grid: Grid) -> np.ndarray:
    """SAD cube (B, nd_y, nd_x) in one OpenCV pass (few blocks, many displacements); a
    cube over :data:`_CUBE_CHUNK` bytes block by block, each block's candidates staying
    in the CPU's cache (2.4x faster on an 854x480 clip's coarse level: 18 blocks of 1705
    displacements, 14 -> 6 ms)."""
    b, n = grid.block, grid.count
    blocks = _ref_blocks(ref, grid).transpose(0, 2, 1, 3).reshape(n, b * b)
    nd_y, nd_x = windows.shape[1] - b + 1, windows.shape[2] - b + 1
    reps = nd_y * nd_x
    if n * reps * b * b > _CUBE_CHUNK:
        sad = np.empty((n, nd_y, nd_x), np.int32)
        cand = np.empty((nd_y, nd_x, b, b), np.uint8)
        copies = np.empty((reps, b * b), np.uint8)
        for i in range(n):
            np.copyto(cand, sliding_window_view(windows[i], (b, b)))
            copies[:] = blocks[i]
            cv2.absdiff(cand.reshape(reps, b * b), copies, dst=copies)
            sad[i] = cv2.reduce(copies, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(nd_y, nd_x)
        return sad
    cand = np.ascontiguousarray(sliding_window_view(windows, (b, b), axis=(1, 2)))
    shape = cand.shape[:3]
    # every candidate next to a copy of its block: one absdiff, one row-reduce
    diff = cv2.absdiff(cand.reshape(n, -1), np.tile(blocks, (1, shape[1] * shape[2])))
    return cv2.reduce(diff.reshape(-1, b * b), 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(shape)


def _sad_tiles(ref: np.ndarray, windows: np.ndarray, grid: Grid, rx: int, ry: int) -> np.ndarray:
    """SAD cube (B, nd_y, nd_x) with one OpenCV absdiff and row-reduce per displacement.

    Search windows are laid out as tiles of one image and the reference blocks as the
    top-left corners of equal tiles, so one slice of the tiled image shifts every
    block's window at once.
    """
    b, ny, nx = grid.block, grid.ny, grid.nx
    sy, sx = b + 2 * ry, b + 2 * rx
    tiles = np.zeros((ny * sy + 2 * ry, nx * sx + 2 * rx), np.uint8)
    tiles[: ny * sy, : nx * sx] = (
        windows.reshape(ny, nx, sy, sx).transpose(0, 2, 1, 3).reshape(ny * sy, nx * sx)
    )
    reft = np.zeros((ny, sy, nx, sx), np.uint8)
    reft[:, :b, :, :b] = _ref_blocks(ref, grid)
    reft = reft.reshape(ny * sy, nx * sx)
    nd = (2 * ry + 1) * (2 * rx + 1)
    diffs = np.empty((nd, ny * sy, nx * sx), np.uint8)
    k = 0
    for dy in range(2 * ry + 1):
        for dx in range(2 * rx + 1):
            cv2.absdiff(reft, tiles[dy : dy + ny * sy, dx : dx + nx * sx], dst=diffs[k])
            k += 1
    # one row-reduce over every displacement, then the b rows of each tile
    rows = cv2.reduce(diffs.reshape(-1, sx)[:, :b], 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S)
    sad = rows.reshape(nd, ny, sy, nx)[:, :, :b, :].sum(axis=2)
    return sad.reshape(2 * ry + 1, 2 * rx + 1, ny * nx).transpose(2, 0, 1)


def inherit(parent: Grid, parent_match: LevelMatch, child: Grid) -> np.ndarray:
    """Predictions for the child level: twice the displacement of the parent block
    containing each child block's centre (invalid parents give the median of the valid).

    Returns
    -------
    ndarray, shape (B_child, 2), int64
    """
    cc = child.centres() / 2.0
    px = np.clip((cc[:, 0] // parent.block).astype(np.int64), 0, parent.nx - 1)
    py = np.clip((cc[:, 1] // parent.block).astype(np.int64), 0, parent.ny - 1)
    pidx = py * parent.nx + px
    disp = parent_match.disp
    valid = parent_match.valid
    if not valid.all() and valid.any():
        disp = np.where(valid[:, None], disp, np.median(disp[valid], axis=0))
    return np.rint(2.0 * disp[pidx]).astype(np.int64)


def match_hierarchy(
    ref_pyr: list[np.ndarray],
    cur_pyr: list[np.ndarray],
    block: int,
    start_level: int,
    start_radius: tuple[int, int],
    fine_radius: int,
    subpixel: bool,
    start_pred: np.ndarray | None = None,
    finest_level: int = 0,
    textured: Callable[[int, Grid], np.ndarray] | None = None,
) -> tuple[Grid, LevelMatch]:
    """Coarse-to-fine driver: match ``start_level`` with ``start_radius`` and every finer level
    with ``fine_radius`` around the inherited prediction.

    Parameters
    ----------
    ref_pyr, cur_pyr : list of ndarray (H_l, W_l), uint8
        Pyramids with at least ``start_level + 1`` levels.
    start_pred : ndarray, shape (B, 2), optional
        Predictions at the start level (zeros when omitted).

    finest_level : int
        The last level matched (0, the paper's finest layer, unless the caller hands the
        last octaves to another method).
    textured : callable (level, grid) -> ndarray (B,) bool, optional
        Which reference blocks of a level have texture: a parent block without predicts
        nothing for its children (they get the median of the textured parents, as
        children of invalid ones do), since on a smooth field its best SAD is noise and a
        child inheriting it starts outside its own search (dmpano's addition; None: the
        paper's inheritance).

    Returns
    -------
    (Grid, LevelMatch) of ``finest_level``.
    """
    grid = Grid.for_image(ref_pyr[start_level].shape, block)
    pred = np.zeros((grid.count, 2), np.int64) if start_pred is None else start_pred
    match = solve_level(
        ref_pyr[start_level], cur_pyr[start_level], grid, pred, start_radius, subpixel
    )
    for level in range(start_level - 1, finest_level - 1, -1):
        child = Grid.for_image(ref_pyr[level].shape, block)
        parent = match
        if textured is not None:
            tex = textured(level + 1, grid)
            if (tex & match.valid).sum() >= MIN_TEXTURED_PARENTS:
                parent = replace(match, valid=match.valid & tex)
        pred = inherit(grid, parent, child)
        # sub-pixel parents still leave +-1 px of doubt: radius 1 is not enough (bench)
        match = solve_level(
            ref_pyr[level], cur_pyr[level], child, pred, (fine_radius, fine_radius), subpixel
        )
        grid = child
    return grid, match
