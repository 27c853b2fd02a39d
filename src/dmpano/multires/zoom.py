"""Zoom segments, representative levels and zooming hot spots (§5).

The zoomed frames are separated from the panning sequence by the accumulated scale factor
(the product of the pairs' ``s``, eq. 7, ``s ~ f_t / f_{t-1}``); instead of being pasted
into the mosaic, representative frames about ``level_ratio`` apart become the levels of a
"zooming hot spot" (Fig. 9c). Inside a segment a frame is read as a camera at the
panorama's base scale (the rotation the mosaic stage solves for it) magnified by its
accumulated scale: :func:`rebase_motions` re-expresses the pair motions of such frames
at base scale, so that the focal length, the closure and the rotations are not fooled by
the zoom, and :func:`plan_zoom_spots` maps the levels' images through that reading.

Frame positions here are 0-based positions in the processed sequence (``motions[t]``);
the manifest names input frame numbers (``motions[t].index``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from dmpano.geometry import Similarity, apply_homography, centring
from dmpano.multires.config import MultiresConfig


@dataclass(frozen=True)
class ZoomSpan:
    """A zoom segment: frames ``first..last`` (positions, inclusive).

    Attributes
    ----------
    first, last : int
        For a zoom that comes back, ``first`` is the last frame at the base scale before
        the zoom starts and ``last`` the first one back at it. A zoom that does not come
        back holds from the start of the video, or until its end: the base scale is then
        that of the longer pan, before or after it.
    log_scale : ndarray, shape (last - first + 1,), float64
        Log of each frame's accumulated scale relative to the base frame.
    base : int
        The frame at base scale (``first``, or ``last`` when the pan after the zoom is the
        longer one).
    """

    first: int
    last: int
    log_scale: np.ndarray = field(repr=False, compare=False)
    base: int = -1

    def __post_init__(self) -> None:
        if self.base < 0:
            object.__setattr__(self, "base", self.first)

    def scale(self, t: int) -> float:
        """Accumulated scale of frame ``t`` relative to the base frame."""
        return float(math.exp(self.log_scale[t - self.first]))

    @property
    def widest(self) -> int:
        """The frame of the smallest scale: the base frame unless the zoom goes wider."""
        if self.log_scale.min() > -0.05:
            return self.base
        return self.first + int(np.argmin(self.log_scale))

    @property
    def peak(self) -> int:
        """The frame of the largest scale."""
        return self.first + int(np.argmax(self.log_scale))

    @property
    def zoom(self) -> float:
        """Total zoom, narrowest / widest frame."""
        return float(math.exp(np.ptp(self.log_scale)))


def pair_log_scales(
    to_prev: np.ndarray, ok: np.ndarray, width: int, height: int, focal: float | None = None
) -> np.ndarray:
    """Log of each pair's zoom ``s`` (0 for frame 0 and for pairs not registered).

    A pinhole pan alone gives the similarity the scale ``cos g`` (see
    :func:`dmpano.mosaic.accumulate.to_cylindrical`); with ``focal`` it is divided out.

    Parameters
    ----------
    to_prev : ndarray, shape (N, 3, 3)
        Pixel motions frame t -> t-1.
    ok : ndarray, shape (N,), bool

    Returns
    -------
    ndarray, shape (N,), float64
    """
    out = np.zeros(len(to_prev))
    for t in range(1, len(to_prev)):
        if not ok[t]:
            continue
        th = Similarity.from_pixel_matrix(to_prev[t], width, height)
        z = math.log(th.s)
        if focal is not None:
            z -= math.log(math.cos(math.atan2(math.hypot(th.tu, th.tv), focal)))
        out[t] = z
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive index ranges of the True runs of a 1-D bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def find_zoom_spans(
    to_prev: np.ndarray,
    ok: np.ndarray,
    width: int,
    height: int,
    config: MultiresConfig = MultiresConfig(),
    focal: float | None = None,
) -> list[ZoomSpan]:
    """Zoom segments from the accumulated scale factor (§5).

    A pair zooms when the moving average (``smooth`` frames) of the log scale exceeds
    ``log(min_rate)``; runs of zooming pairs are trimmed to the pairs that zoom by that
    much themselves, and two runs are one segment when the zoom holds in between (fewer
    than ``max_hold`` frames, the scale still away from the base; or a pause of no more
    than ``smooth`` frames). A zoom that has not come back (by half of ``min_zoom``) takes
    the scale of the longer pan, before or after it, as its base and holds over the other
    (up to the previous or the next zoom, or the video's start or end). A
    segment must zoom by ``min_zoom`` in all, and its zooming pairs must pan by at most
    ``max_ramp_pan`` frame widths in all (a scale gathered over a longer pan is the pairs'
    drift: no zoom's frames turn that far). The scales' bias (the median over the pairs
    that do not zoom) is taken off first.

    Parameters
    ----------
    to_prev : ndarray, shape (N, 3, 3)
        Pixel motions frame t -> t-1 (failed pairs filled in, see ``fill_failed``).
    ok : ndarray, shape (N,), bool
    focal : float, optional
        Focal length (px) to remove the pan's own scale (see :func:`pair_log_scales`).

    Returns
    -------
    list of ZoomSpan, in order.
    """
    n = len(to_prev)
    z = pair_log_scales(to_prev, ok, width, height, focal)
    if n < 3:
        return []
    k = min(config.smooth, n)
    thr = math.log(config.min_rate)
    smooth = np.convolve(z, np.ones(k) / k, mode="same")
    # the engine's scale is biased by about -0.1 % a pair (and a pan adds its own): over a
    # hundred frames that is a zoom of 10 %, so the median of the frames that do not zoom
    # is taken off first
    still = np.abs(smooth) <= thr
    still[0] = False
    if still.sum() >= 10:
        z = np.where(np.arange(n) > 0, z - float(np.median(z[still])), 0.0)
        smooth = np.convolve(z, np.ones(k) / k, mode="same")
    runs = []
    for a, b in _runs(np.abs(smooth) > thr):
        strong = np.flatnonzero(np.abs(z[a : b + 1]) > thr)
        if len(strong):
            runs.append((a + int(strong[0]), a + int(strong[-1])))
    cum = np.cumsum(z)  # log accumulated scale, frame t relative to frame 0
    # how far (px) each pair moves the frame's content
    shift = np.zeros(n)
    for t in np.flatnonzero(ok[1:]) + 1:
        th = Similarity.from_pixel_matrix(to_prev[t], width, height)
        shift[t] = math.hypot(th.tu, th.tv)
    away = 0.5 * math.log(config.min_zoom)
    spans: list[ZoomSpan] = []
    prev_end = 0  # end of the previous zoom (the pan frames since are at one scale)
    i = 0
    while i < len(runs):
        a, b = runs[i]
        # one segment while the zoom holds between the ramps (or pauses for a moment)
        while i + 1 < len(runs):
            na, nb = runs[i + 1]
            gap = cum[b:na] - cum[a - 1]
            short = na - b - 1 <= config.smooth
            if not short and (na - b - 1 > config.max_hold or np.abs(gap).min() < away):
                break
            b = nb
            i += 1
        i += 1
        next_start = runs[i][0] if i < len(runs) else n
        first, last, base = a - 1, b, a - 1
        returned = abs(cum[b] - cum[a - 1]) <= away
        if not returned:
            # a zoom that does not come back: the base scale is that of the longer pan,
            # before or after it; the other side's frames hold the zoom
            if next_start - b > a - prev_end:
                first, base = prev_end, b
            else:
                last = next_start - 1
        prev_end = b
        log_scale = cum[first : last + 1] - cum[base]
        if returned:
            # back at base scale: what is left is the pairs' drift, spread along the segment
            log_scale = log_scale - np.linspace(0.0, log_scale[-1], len(log_scale))
        if np.ptp(log_scale) < math.log(config.min_zoom):
            continue
        ramp = [t for t in range(first + 1, last + 1) if abs(z[t]) > thr]
        turned = float(sum(shift[t] for t in ramp)) / width
        if turned > config.max_ramp_pan:
            # the camera turned a long way while "zooming": the pairs' scale drifted over
            # frames of few textured blocks (test-sphere: x1.22 over 2.2 frame widths,
            # where the frames themselves show none), not a zoom, which its frames follow
            continue
        spans.append(ZoomSpan(first=first, last=last, log_scale=log_scale, base=base))
    return spans


def frame_scales(spans: list[ZoomSpan], n: int) -> np.ndarray:
    """Every frame's scale relative to the panorama's base (1 outside the segments)."""
    out = np.ones(n)
    for sp in spans:
        out[sp.first : sp.last + 1] = np.exp(sp.log_scale)
    return out


def in_panorama(spans: list[ZoomSpan], n: int, config: MultiresConfig) -> np.ndarray:
    """Which frames enter the panorama: all but those of a segment away from its base scale
    (the background is not distorted by zooming)."""
    keep = np.ones(n, bool)
    tol = math.log(config.base_tolerance)
    for sp in spans:
        keep[sp.first : sp.last + 1] = np.abs(sp.log_scale) <= tol
    return keep


def _scaling(s: float, width: int, height: int) -> np.ndarray:
    """Base-scale pixels -> pixels of a frame magnified ``s`` times about its centre."""
    c = centring(width, height)
    return np.linalg.inv(c) @ np.diag([s, s, 1.0]) @ c


def unzoom_matrix(s: float, width: int, height: int) -> np.ndarray:
    """3x3: pixels of a frame magnified ``s`` times -> the same frame at base scale."""
    return np.linalg.inv(_scaling(s, width, height))


def rebase_motions(to_prev: np.ndarray, scales: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pair motions between the frames read at base scale (``Z_{t-1}^-1 M_t Z_t``, with
    ``Z_t`` the magnification of frame t): scale ~ 1, translations in base-scale pixels.

    Parameters
    ----------
    to_prev : ndarray, shape (N, 3, 3)
    scales : ndarray, shape (N,)
        From :func:`frame_scales`.
    """
    out = to_prev.copy()
    for t in range(1, len(to_prev)):
        if scales[t] != 1.0 or scales[t - 1] != 1.0:
            zp = _scaling(scales[t - 1], width, height)
            out[t] = np.linalg.inv(zp) @ to_prev[t] @ _scaling(scales[t], width, height)
    return out


def rebase_links(links: list[tuple], keep: np.ndarray) -> list[tuple]:
    """The long links ``(i, j, m_pix, ...)`` whose both ends enter the panorama (a link
    into a zoom was registered at the wrong scale)."""
    return [link for link in links if keep[link[0]] and keep[link[1]]]


def choose_levels(span: ZoomSpan, config: MultiresConfig) -> list[int]:
    """Representative frames of a segment: the widest frame (level 0), then frames about
    ``level_ratio`` times apart in scale, and the peak (Fig. 9c).

    The levels are taken between the widest frame and the peak, each as the frame whose
    scale is nearest its target; for the last, of the frames at the peak scale the one
    nearest the widest frame in time (the fewest pairs between them).
    """
    lo, hi = span.widest, span.peak
    step = 1 if hi >= lo else -1
    pos = np.arange(lo, hi + step, step)
    ls = span.log_scale[pos - span.first]
    base = ls[0]
    top = ls.max()
    r = math.log(config.level_ratio)
    out = [int(lo)]
    k = 1
    while base + k * r < top - math.log(config.last_level_gap):
        j = int(np.argmin(np.abs(ls - (base + k * r))))
        if int(pos[j]) not in out:
            out.append(int(pos[j]))
        k += 1
    peak = int(pos[int(np.flatnonzero(ls >= top - 1e-4)[0])])
    if peak not in out:
        out.append(peak)
    return out


@dataclass
class ZoomLevel:
    """One level of a zooming hot spot.

    Attributes
    ----------
    pos : int
        Frame position.
    scale : float
        Relative to the panorama's base scale.
    to_parent : ndarray, shape (3, 3)
        This level's pixels -> the previous level's (the identity for level 0).
    rect_in_parent, rect_in_panorama : tuple of 4 float
        ``(x_min, y_min, x_max, y_max)`` of the level's whole image (its outer pixel
        edges, ``-0.5 .. W - 0.5``), in the previous level's image pixels (level 0: the
        panorama's) and in panorama pixels. Across a 360° panorama's seam ``x_max`` may
        exceed the panorama's width.
    measured : bool
        Whether ``to_parent`` was measured by registering the two images (else it is the
        chain of the pairs between them).
    """

    pos: int
    scale: float
    to_parent: np.ndarray = field(repr=False)
    rect_in_parent: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    rect_in_panorama: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    measured: bool = False


@dataclass
class ZoomSpot:
    """A zooming hot spot: a segment and its levels (level 0 = the widest frame)."""

    id: int
    span: ZoomSpan
    levels: list[ZoomLevel]

    @property
    def panorama_rect(self) -> tuple[float, float, float, float]:
        """The region the zoom shows: level 0's rectangle in the panorama."""
        return self.levels[0].rect_in_panorama


def _outline(width: int, height: int, n: int = 9) -> np.ndarray:
    """Points along the outer edges of a frame (pixel edges at -0.5 and W - 0.5), (4n, 2)."""
    xs = np.linspace(-0.5, width - 0.5, n)
    ys = np.linspace(-0.5, height - 0.5, n)
    top = np.column_stack([xs, np.full(n, -0.5)])
    bottom = np.column_stack([xs, np.full(n, height - 0.5)])
    left = np.column_stack([np.full(n, -0.5), ys])
    right = np.column_stack([np.full(n, width - 0.5), ys])
    return np.concatenate([top, bottom, left, right])


def _bbox(pts: np.ndarray) -> tuple[float, float, float, float]:
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _unwrap_columns(xy: np.ndarray, pano_width: int | None) -> np.ndarray:
    """Columns of points that straddle a 360° seam made continuous (to the right)."""
    if pano_width is None:
        return xy
    xy = xy.copy()
    x = xy[:, 0]
    if np.ptp(x) > pano_width / 2:
        x[x < pano_width / 2] += pano_width
    return xy


def plan_zoom_spots(
    spans: list[ZoomSpan],
    to_prev: np.ndarray,
    width: int,
    height: int,
    config: MultiresConfig = MultiresConfig(),
) -> list[ZoomSpot]:
    """The hot spots of the segments: their levels, each related to the previous one by
    the chain of the pair similarities between them (eq. 19 within the segment, scales
    included); see :func:`measure_levels` and :func:`place_levels` for the rest.

    Parameters
    ----------
    to_prev : ndarray, shape (N, 3, 3)
        The pairs' pixel motions as registered (not rebased).
    """
    spots = []
    for sp in spans:
        # P_t: frame t pixels -> frame `first` pixels, within the segment
        chain = {sp.first: np.eye(3)}
        for t in range(sp.first + 1, sp.last + 1):
            chain[t] = chain[t - 1] @ to_prev[t]
        levels: list[ZoomLevel] = []
        for t in choose_levels(sp, config):
            if not levels:
                levels.append(ZoomLevel(t, sp.scale(t), np.eye(3)))
                continue
            p = levels[-1].pos
            # the chain's motion, with the segment's scale (the pairs' bias taken off)
            th = Similarity.from_pixel_matrix(np.linalg.inv(chain[p]) @ chain[t], width, height)
            th = replace(th, s=sp.scale(t) / sp.scale(p))
            levels.append(ZoomLevel(t, sp.scale(t), th.pixel_matrix(width, height)))
        spots.append(ZoomSpot(id=len(spots) + 1, span=sp, levels=levels))
    return spots


def measure_levels(spots: list[ZoomSpot], images: dict, config) -> None:
    """Register every level to the previous one, starting from the chain, by re-zooming
    (§5, Fig. 8: warp by the predicted scale, re-match): the levels' scales then carry the
    error of one registration each, not the drift of every pair between them. A level
    whose registration fails keeps the chain. Updates the levels in place.

    Parameters
    ----------
    images : dict
        Frame position -> the level's image (H, W, 3) uint8 BGR.
    config : MotionConfig
    """
    from dmpano.motion.pair import prepare, register_pair

    cfg = replace(config, refine_cycles=config.rezoom_cycles)
    for spot in spots:
        prepared = {lv.pos: prepare(images[lv.pos], cfg) for lv in spot.levels}
        for parent, lv in zip(spot.levels, spot.levels[1:], strict=False):
            w, h = prepared[lv.pos].width, prepared[lv.pos].height
            init = Similarity.from_pixel_matrix(lv.to_parent, w, h)
            res = register_pair(prepared[parent.pos], prepared[lv.pos], cfg, init=init)
            if not res.ok:
                # only the parent's pixels that the level's image covers can match (the
                # level may be a frame of the pan far from its parent)
                inside = cv2.warpAffine(np.ones((h, w), np.uint8), lv.to_parent[:2], (w, h))
                exclude = cv2.erode(inside, np.ones((9, 9), np.uint8)) == 0
                res = register_pair(
                    prepared[parent.pos], prepared[lv.pos], cfg, init=init, exclude=exclude
                )
            # a measurement far from the chain is a mismatch, not a correction
            if res.ok and abs(math.log(res.theta.s / init.s)) < 0.05:
                lv.to_parent = res.to_prev
                lv.measured = True
        for parent, lv in zip(spot.levels, spot.levels[1:], strict=False):
            h, w = images[lv.pos].shape[:2]
            lv.scale = parent.scale * Similarity.from_pixel_matrix(lv.to_parent, w, h).s


#: a level's scale against its parent, measured on the two images alone, must agree with
#: the chain's within this factor for the zoom to be one
CONFIRM_SCALE = 1.1


def confirm_levels(
    spots: list[ZoomSpot], images: dict, config, frame_index: list[int] | None = None
) -> list[str]:
    """Keep only what the frames themselves show to be a zoom; returns one line for each
    spot cut short or dropped.

    The segments come from the pairs' accumulated scale, and a scale can accumulate
    without a zoom: a camera walking forward magnifies the near scene (a walk down a path
    read as a 2.5x zoom), a large mover the pairs partly follow shrinks or grows them (a
    cart driving away from a fast-panning camera: x1.49 over 14 frames of DAVIS soapbox,
    where the two frames' background gives x0.91). A level is confirmed when
    :func:`measure_levels` registered it to its parent, or else when ORB features matched
    between the two images alone (RANSAC, :func:`dmpano.motion.wide.feature_seed`) give
    the chain's scale within :data:`CONFIRM_SCALE`. A spot keeps its levels up to the
    first unconfirmed one and is dropped when fewer than two remain (its frames stay out
    of the panorama all the same: their scale is what the motion says, whatever made it).
    Updates ``spots`` in place.

    Parameters
    ----------
    images : dict
        Frame position -> the level's image (H, W, 3) uint8 BGR.
    config : MotionConfig
    frame_index : list of int, optional
        Each position's input frame number, for the lines (else positions).
    """
    from dmpano.motion.pair import prepare
    from dmpano.motion.wide import feature_seed

    def name(pos: int) -> int:
        return pos if frame_index is None else int(frame_index[pos])

    said = []
    kept = []
    for spot in spots:
        levels, failed = spot.levels[:1], None
        for parent, lv in zip(spot.levels, spot.levels[1:], strict=False):
            ratio = lv.scale / parent.scale
            if not lv.measured:
                seed, how = feature_seed(
                    prepare(images[parent.pos], config),
                    prepare(images[lv.pos], config),
                    config,
                    max_scale=CONFIRM_SCALE * max(ratio, 1.0 / ratio),
                )
                off = math.inf if seed is None else abs(math.log(seed.theta.s / ratio))
                if off > math.log(CONFIRM_SCALE):
                    seen = how if seed is None else f"{how}, x{seed.theta.s:.2f}"
                    failed = (parent, lv, ratio, seen)
                    break
            levels.append(lv)
        if failed is not None:
            parent, lv, ratio, seen = failed
            said.append(
                f"frames {name(spot.span.first)}-{name(spot.span.last)}: the pairs' scale "
                f"gives x{ratio:.2f} from frame {name(parent.pos)} to frame {name(lv.pos)}, "
                f"the frames themselves do not ({seen}): the camera moved forward or back, "
                "or a large mover pulled the motion; "
                + ("no zoom spot" if len(levels) < 2 else "its deeper levels left out")
            )
        if len(levels) >= 2:
            spot.levels = levels
            kept.append(spot)
    for k, spot in enumerate(kept, start=1):
        spot.id = k
    spots[:] = kept
    return said


def place_levels(
    spots: list[ZoomSpot],
    frame_to_panorama: Callable[[int, np.ndarray], np.ndarray],
    width: int,
    height: int,
    pano_width: int | None = None,
) -> None:
    """The levels' rectangles: in the previous level's image through ``to_parent``, and in
    the panorama through level 0, placed as its frame is, ``frame_to_panorama``. Updates
    the levels in place.

    Parameters
    ----------
    frame_to_panorama : callable(t, xy (N, 2)) -> (N, 2)
        Frame-t pixels -> panorama pixels (``MosaicGeometry.frame_to_panorama``, which
        reads a zoomed frame as its camera at base scale, magnified).
    pano_width : int, optional
        The width of a 360° panorama (rectangles across its seam are unwrapped).
    """
    outline = _outline(width, height)
    for spot in spots:
        root = spot.levels[0]
        to_root = np.eye(3)
        for k, lv in enumerate(spot.levels):
            to_root = to_root @ lv.to_parent
            xy = apply_homography(to_root, outline)
            lv.rect_in_panorama = _bbox(
                _unwrap_columns(frame_to_panorama(root.pos, xy), pano_width)
            )
            if k == 0:
                lv.rect_in_parent = lv.rect_in_panorama
            else:
                lv.rect_in_parent = _bbox(apply_homography(lv.to_parent, outline))


def zoom_spots_to_json(spots: list[ZoomSpot], frame_index: list[int], images: list) -> list:
    """The manifest's ``zoom_spots`` (see docs/bundle.md).

    Parameters
    ----------
    frame_index : list of int
        Input frame number of every position.
    images : list of list of (name, width, height)
        Per spot, per level: the level image's bundle path and size.
    """
    out = []
    for spot, imgs in zip(spots, images, strict=True):
        levels = []
        for lv, (name, w, h) in zip(spot.levels, imgs, strict=True):
            levels.append(
                {
                    "frame": int(frame_index[lv.pos]),
                    "scale": float(lv.scale),
                    "image": name,
                    "width": int(w),
                    "height": int(h),
                    "rect_in_parent": [float(v) for v in lv.rect_in_parent],
                    "rect_in_panorama": [float(v) for v in lv.rect_in_panorama],
                }
            )
        out.append(
            {
                "id": int(spot.id),
                "first": int(frame_index[spot.span.first]),
                "last": int(frame_index[spot.span.last]),
                "panorama_rect": [float(v) for v in spot.panorama_rect],
                "levels": levels,
            }
        )
    return out
