"""The moving-object stage of ``dmpano build`` (§4), streaming over a window of frames.

One pass over the frames, holding ``4 * frame_gap + 1`` of them: for every frame the
three-frame difference against its neighbours (:mod:`dmpano.dynamic.detect`), one mask
per object, its contour (:mod:`dmpano.dynamic.contour`), the sprite cut along it. A
frame with objects is then registered again to its successor with the objects excluded,
and analysed once more with that motion (register -> detect -> mask -> re-register ->
detect): a large mover that pulled the first motion no longer blurs its own difference
image. The first detection is a draft, masks only (the exclusion grows them by a margin,
so their contours would not change it); contours and sprites come from the second.
What is kept per object is small: the contour, the mask cropped to its box and the
sprite as PNG bytes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.contour import refine
from dmpano.dynamic.detect import (
    Region,
    difference_image,
    find_regions,
    pair_homography,
    texture,
    warp_to,
)
from dmpano.geometry import band_error
from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import prepare, register_pair, to_grey
from dmpano.motion.result import FrameMotion


@dataclass
class FrameObject:
    """One object in one frame.

    Attributes
    ----------
    t : int
        Position of the frame in the sequence.
    index : int
        Input frame number.
    contour : ndarray, shape (N, 2), float64
        Closed polygon in frame pixels (x, y).
    region : Region
        The mask the contour encloses, cropped to its box.
    sprite_png : bytes
        BGRA PNG of the frame cut along the contour (alpha 255 inside, feathered to 0 at
        the contour: :func:`sprite_alpha`), the crop of ``region``'s box.
    track : int
        Track id once linked (0 before).
    panorama_xy : ndarray (2,) or None
        Centroid in panorama pixels, once located.
    panorama_bbox : ndarray (4,) or None
    """

    t: int
    index: int
    contour: np.ndarray
    region: Region
    sprite_png: bytes
    track: int = 0
    panorama_xy: np.ndarray | None = None
    panorama_bbox: np.ndarray | None = None

    @property
    def centroid(self) -> np.ndarray:
        ys, xs = np.nonzero(self.region.mask)
        return np.array([xs.mean() + self.region.x0, ys.mean() + self.region.y0])

    @property
    def bbox(self) -> list[float]:
        """Bounding box of the contour ``[x0, y0, x1, y1]`` (frame pixels)."""
        lo, hi = self.contour.min(axis=0), self.contour.max(axis=0)
        return [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]


@dataclass
class ObjectsResult:
    """What the stage found.

    Attributes
    ----------
    width, height : int
        Frame size.
    frames : dict of int -> list of FrameObject
        Objects per frame position (frames without any are absent).
    reregistered : int
        Pairs whose motion was replaced by the registration that ignores the objects.
    unconfirmed : int
        Objects dropped because the solved cameras explain them
        (:func:`dmpano.dynamic.confirm.confirm_objects`).
    original : dict of int -> FrameMotion
        The motion stage's result of each re-registered pair (position t + 1 of pair
        (t, t + 1), registered again without frame t's objects and frame t - 1's).
    tracks : list of list of FrameObject
        Filled by :func:`dmpano.dynamic.track.link_tracks`.
    """

    width: int
    height: int
    frames: dict = field(default_factory=dict)
    reregistered: int = 0
    tracks: list = field(default_factory=list)
    unconfirmed: int = 0
    original: dict = field(default_factory=dict)
    margin: int = 4
    focal: float = float("nan")  #: the focal length of the motion compensation (px)

    def mask(self, t: int, margin: int | None = None) -> np.ndarray | None:
        """Frame t's object pixels (H, W) bool, grown by ``margin`` px; None when none."""
        objs = self.frames.get(t)
        if not objs:
            return None
        out = np.zeros((self.height, self.width), bool)
        for o in objs:
            o.region.paint(out)
        m = self.margin if margin is None else margin
        if m > 0:
            # grown within the objects' box only (a fifth of a whole frame's dilation)
            x0 = max(min(o.region.bbox[0] for o in objs) - m, 0)
            y0 = max(min(o.region.bbox[1] for o in objs) - m, 0)
            x1 = min(max(o.region.bbox[2] for o in objs) + m + 1, self.width)
            y1 = min(max(o.region.bbox[3] for o in objs) + m + 1, self.height)
            disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * m + 1, 2 * m + 1))
            box = out[y0:y1, x0:x1].view(np.uint8)
            out[y0:y1, x0:x1] = (
                cv2.dilate(box, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
            )
        return out

    def held_mask(
        self,
        t: int,
        carry: Callable[[int, int], np.ndarray | None],
        hold: int,
        margin: int | None = None,
    ) -> np.ndarray | None:
        """Frame t's object pixels (:meth:`mask`); where the frame holds less than
        :data:`_HELD_SHARE` of the object area of a frame within ``hold`` of it (the
        detection dropped a mover for a frame or two: a slow walker at the still phase of
        its gait leaves a sliver of three-frame difference), also the objects of the
        frames that hold that much, carried into frame t: ``carry(s, t)`` is the pixel
        homography (3, 3) frame s -> frame t (None: not comparable, e.g. a zoomed frame).
        Such a mover would otherwise be the only sample of the place it stands on, and be
        painted into the median background.
        (H, W) bool, None when no object is near."""
        out = self.mask(t, margin)

        def area(u: int) -> int:
            return sum(o.region.area for o in self.frames.get(u, ()))

        near = [s for s in range(t - hold, t + hold + 1) if s != t and s in self.frames]
        most = max((area(s) for s in near), default=0)
        if area(t) >= _HELD_SHARE * most:
            return out
        for s in near:
            h = carry(s, t) if area(s) >= _HELD_SHARE * most else None
            if h is None:
                continue
            m = self.mask(s, margin).astype(np.uint8)
            moved = cv2.warpPerspective(
                m, h, (self.width, self.height), flags=cv2.INTER_NEAREST, borderValue=0
            )
            out = moved > 0 if out is None else out | (moved > 0)
        return out

    @property
    def count(self) -> int:
        return sum(len(v) for v in self.frames.values())


#: a frame with less than this share of the object area of a frame near it (see
#: :meth:`ObjectsResult.held_mask`) keeps the objects of those that have it out of its
#: median: 0.8 removes a slow walker's ghost (27.3 dB against 25.3 without, on the true
#: cylinder) and leaves a sweep of ordinary walkers as it was (33.9 dB; 0.95 costs it 0.3)
_HELD_SHARE = 0.8

#: the sprites' alpha rises from 0 to 255 over this many pixels inside the contour: a
#: soft edge over the panorama, not a staircase (and a mask a pixel too wide shows less)
SPRITE_FEATHER_PX = 2.0


def sprite_alpha(mask: np.ndarray, feather: float = SPRITE_FEATHER_PX) -> np.ndarray:
    """Feathered alpha (H, W) uint8 of a region's mask (H, W) bool: rising linearly from
    the contour (the mask's edge, half a pixel outside its boundary pixels' centres) to
    255 at ``feather`` pixels inside it; 0 outside. The ramp lies inside the mask, so the
    sprite keeps its box (the viewer places it by it)."""
    # distance of each mask pixel's centre to the nearest pixel outside (1 on the boundary)
    inside = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    t = np.clip((inside - 0.5) / feather, 0, 1)
    return np.round(t * 255).astype(np.uint8)


def _sprite(image: np.ndarray, region: Region) -> bytes:
    x0, y0, x1, y1 = region.bbox
    crop = image[y0 : y1 + 1, x0 : x1 + 1]
    if crop.ndim == 2:
        crop = cv2.cvtColor(crop, cv2.COLOR_GRAY2BGR)
    ok, buf = cv2.imencode(".png", np.dstack([crop, sprite_alpha(region.mask)]))
    return buf.tobytes() if ok else b""


class _Chain:
    """Homographies and exposure between any two frames from the pair motions."""

    def __init__(self, motions: list, focal: float, width: int, height: int) -> None:
        self.focal, self.width, self.height = focal, width, height
        self.ok = np.array([m.result.ok for m in motions])
        self.h = [np.eye(3)] + [
            pair_homography(m.result.to_prev, focal, width, height) for m in motions[1:]
        ]
        self.g = np.array([m.result.gain if m.result.ok else 1.0 for m in motions])

    def update(self, u: int, pair) -> None:
        """Pair u (u -> u-1) has a new motion (a PairResult)."""
        self.ok[u] = pair.ok
        self.h[u] = pair_homography(pair.to_prev, self.focal, self.width, self.height)
        self.g[u] = pair.gain if pair.ok else 1.0

    def usable(self, t: int, s: int) -> bool:
        lo, hi = min(t, s), max(t, s)
        return bool(self.ok[lo + 1 : hi + 1].all())

    def to(self, t: int, s: int) -> tuple[np.ndarray, float]:
        """(homography frame s -> frame t, gain bringing s to t's exposure)."""
        m = np.eye(3)
        for u in range(min(t, s) + 1, max(t, s) + 1):
            m = m @ self.h[u]
        gain = float(np.prod(self.g[min(t, s) + 1 : max(t, s) + 1]))
        if s < t:
            return np.linalg.inv(m), 1.0 / gain
        return m, gain


#: frames the focal length is calibrated on, and the relative focal lengths tried
_CALIB_FRAMES = 12
_CALIB_FACTORS = np.geomspace(0.6, 1.6, 15)
#: and, when the best is at an end of that range, at most this many steps further
_CALIB_MORE_STEPS = 12


def calibrate_focal(images: list, motions: list, focal: float) -> float:
    """The focal length whose rotation homographies best align the whole frames.

    The pan-induced scale the pipeline estimates the focal length from can be off by
    15 % on small frames, and the perspective term of the motion compensation (largest
    at the frame edges) depends on it: this picks, among ``focal`` times 0.6 .. 1.6, the
    one with the smallest mean difference between frames two apart over the first frames
    (and, when that is at an end of the range, goes on in steps of 7 % while the
    difference falls, up to 2.3 times further).
    """
    pairs = [
        (t, t + 2)
        for t in range(len(images) - 2)
        if motions[t + 1].result.ok and motions[t + 2].result.ok
    ]
    if not pairs:
        return focal
    h, w = images[0].shape[:2]
    small = [
        cv2.resize(to_grey(im), (w // 2, h // 2), interpolation=cv2.INTER_AREA) for im in images
    ]
    half = np.diag([0.5, 0.5, 1.0])
    # half-resolution pixels: x_half = (x + 0.5) / 2 - 0.5
    shift = np.array([[1.0, 0, -0.25], [0, 1.0, -0.25], [0, 0, 1.0]]) @ half

    def cost_of(f: float) -> float:
        cost = 0.0
        for a, b in pairs:
            hb = pair_homography(motions[a + 1].result.to_prev, f, w, h) @ pair_homography(
                motions[b].result.to_prev, f, w, h
            )
            m = shift @ hb @ np.linalg.inv(shift)
            warped, valid = warp_to(small[b], m, (w // 2, h // 2))
            d = np.abs(warped - small[a].astype(np.float32))[valid]
            cost += float(d.mean()) if d.size else 0.0
        return cost

    costs = [cost_of(focal * k) for k in _CALIB_FACTORS]
    i = int(np.argmin(costs))
    best, best_cost = focal * _CALIB_FACTORS[i], costs[i]
    # the best at an end of the range: the first focal length was far off (the pairs'
    # scale thrown by water or leaves gave 166 px for 384 on a test sweep); go on that
    # way, a step at a time, while the alignment improves
    if i in (0, len(costs) - 1):
        step = _CALIB_FACTORS[1] / _CALIB_FACTORS[0]
        step = step if i else 1 / step
        for _ in range(_CALIB_MORE_STEPS):
            f = best * step
            cost = cost_of(f)
            if not cost < best_cost:
                break
            best, best_cost = f, cost
    return best


#: a re-registration that moves the pair by less than this (px of the analysed frames, on
#: the central band) leaves the draft's difference image and regions standing: a quarter
#: of the misregistration the threshold already allows for (0.1 px sent 118 of the 377
#: drafts of a 848x480 clip to be analysed again, 0.25 px 32; the same DAVIS F either way)
_SAME_MOTION_PX = 0.25


def shrink_matrix(k: int) -> np.ndarray:
    """Full-size pixels -> pixels of the frame shrunk k times: ``x_s = (x + 0.5) / k - 0.5``."""
    c = 0.5 / k - 0.5
    return np.array([[1.0 / k, 0.0, c], [0.0, 1.0 / k, c], [0.0, 0.0, 1.0]])


def _shrunk_motion(m: FrameMotion, k: int) -> FrameMotion:
    """A frame motion expressed in the pixels of frames shrunk k times."""
    if k == 1:
        return m
    s = shrink_matrix(k)
    to_prev = s @ m.result.to_prev @ np.linalg.inv(s)
    return replace(m, result=replace(m.result, to_prev=to_prev))


def _grown(contour: np.ndarray, region: Region, k: int, width: int, height: int):
    """A contour and region found in a frame shrunk k times, at full size."""
    if k == 1:
        return contour, region
    big = np.repeat(np.repeat(region.mask, k, axis=0), k, axis=1)
    x0, y0 = region.x0 * k, region.y0 * k
    big = big[: max(0, height - y0), : max(0, width - x0)]
    return (contour + 0.5) * k - 0.5, Region(x0=x0, y0=y0, mask=big)


def _neighbours(t: int, n: int, k: int, chain: _Chain) -> list[int]:
    """The frames frame t is compared with: t-k and t+k, and t-2k and t+2k for the pixels
    near the frame's edges that only one of the first two sees (and near the sequence's
    ends)."""
    return [s for s in (t - k, t + k, t - 2 * k, t + 2 * k) if 0 <= s < n and chain.usable(t, s)]


def find_objects(
    frames: Iterable,
    motions: list,
    focal: float,
    config: ObjectsConfig = ObjectsConfig(),
    motion_config: MotionConfig = MotionConfig(),
    progress: Callable[[int], None] | None = None,
) -> tuple[ObjectsResult, list]:
    """Detect, outline and cut out the moving objects of every frame; re-register pairs.

    Parameters
    ----------
    frames : iterable of Frame (``.image``) or ndarray (H, W, 3) uint8
        The frames again, in order (the same as ``motions``).
    motions : list of FrameMotion
        The motion stage's result (``to_prev``, ``gain``, ``ok``).
    focal : float
        Focal length (px) for the rotation homographies of the motion compensation.
    config : ObjectsConfig
    motion_config : MotionConfig
        For the re-registration.

    Returns
    -------
    (ObjectsResult, list of FrameMotion)
        The objects, and the motions with the re-registered pairs replaced.
    """
    motions = list(motions)
    n = len(motions)
    k = config.frame_gap
    window: dict[int, np.ndarray] = {}  # the frames analysed (shrunk when large)
    full: dict[int, np.ndarray] = {}  # their full-size images, when shrunk
    shrink = 1
    result: ObjectsResult | None = None
    chain: _Chain | None = None
    nxt = 0  # next frame to analyse
    grads: dict[int, np.ndarray] = {}  # the frames' texture, once computed (draft, final)

    def grad(t: int) -> np.ndarray:
        if t not in grads:
            grads[t] = texture(window[t])
        return grads[t]

    drafts: dict[int, tuple] = {}  # t -> the draft's regions, while its motion holds

    def analyse(t: int, draft: bool = False) -> None:
        """Frame t's objects. A draft (before the re-registration) keeps only the masks:
        the re-registration excludes them grown by a margin, so neither their contours
        nor their sprites matter, and the frame is analysed again after it (from the
        draft's regions when the re-registration left the motion as it was)."""
        cur = window[t]
        if not draft and t in drafts:
            regions, smooth = drafts.pop(t)
        else:
            others = []
            for s in _neighbours(t, n, k, chain):
                h, gain = chain.to(t, s)
                others.append((window[s], h, gain))
            if len(others) < 2:
                return
            diff = difference_image(cur, others, config.shift_tolerance_px)
            regions, smooth = find_regions(diff, config, lambda: grad(t))
            if draft:
                drafts[t] = (regions, smooth)
        least = config.min_area_frac * result.width * result.height
        objs = []
        for reg in regions:
            if draft:
                contour, final = np.zeros((0, 2)), reg
            else:
                got = refine(cur, smooth, reg, config, grad(t))
                if got is None:
                    continue
                contour, final = got
            if final.area * shrink**2 < least:
                continue
            contour, final = _grown(contour, final, shrink, result.width, result.height)
            objs.append(
                FrameObject(
                    t=t,
                    index=int(motions[t].index),
                    contour=contour,
                    region=final,
                    sprite_png=b"" if draft else _sprite(full.get(t, cur), final),
                )
            )
        if objs:
            result.frames[t] = objs
        else:
            result.frames.pop(t, None)

    def excluded(t: int) -> np.ndarray | None:
        """Frame t's pixels the re-registration ignores: its draft's objects and the
        previous frame's (final) ones carried into it, grown by twice the margin for
        their own motion. A mover that fills a fifth of the frame pulls the first motion
        towards its own, and its draft then holds the background's slide instead of it;
        the previous frame still had it (DAVIS soapbox, the five clips at half size:
        main-object F 0.407 -> 0.457, the mean 0.700 -> 0.713)."""
        out = result.mask(t)
        if t - 1 in result.frames and chain.usable(t, t - 1):
            h, _ = chain.to(t, t - 1)
            prev = result.mask(t - 1, 2 * result.margin).astype(np.uint8)
            size = (prev.shape[1], prev.shape[0])
            moved = cv2.warpPerspective(prev, h, size, flags=cv2.INTER_NEAREST) > 0
            out = moved if out is None else out | moved
        return out

    def reregister(t: int) -> bool:
        """Pair (t, t+1) again, the reference's (frame t's) objects excluded; the chain
        follows. True when the motion was replaced."""
        if t + 1 >= n or t not in result.frames or not motions[t + 1].result.ok:
            return False
        if t + 1 not in window:
            return False
        # at the motion stage's own size: the result replaces the pair's motion, which the
        # chain, the closure and the cameras read (registered at the analysed size
        # instead, a quarter of the work on a 848x480 clip, a full turn of 480x640 stills
        # 20° apart came out with a focal length 6 % short)
        again = register_pair(
            prepare(full.get(t, window[t]), motion_config),
            prepare(full.get(t + 1, window[t + 1]), motion_config),
            motion_config,
            # from the pair's motion: the objects pulled it by a pixel or so, which the
            # re-match from init_level reaches; the full search from no motion cost 60 %
            # more and moved more drafts' motions past _SAME_MOTION_PX (three walkers of up
            # to 15 % of the frame: the stage 6.4 -> 4.3 s, the panorama's spread 1.11 ->
            # 1.12 px, 1.48 px without the re-registration)
            init=motions[t + 1].result.theta,
            exclude=excluded(t),
        )
        if not again.ok:
            return False
        old = motions[t + 1].result.to_prev
        moved = band_error(again.to_prev, old, result.width, result.height) / shrink
        if moved > _SAME_MOTION_PX:
            drafts.pop(t, None)  # the difference image moves with it: analysed again
        result.original.setdefault(t + 1, motions[t + 1])
        motions[t + 1] = replace(motions[t + 1], result=again)
        chain.update(t + 1, _shrunk_motion(motions[t + 1], shrink).result)
        result.reregistered += 1
        return True

    def need(t: int) -> int:
        return max([t, *_neighbours(t, n, k, chain)])

    for j, frame in enumerate(frames):
        if j >= n:
            break
        image = getattr(frame, "image", frame)
        if result is None:
            hh, ww = image.shape[:2]
            result = ObjectsResult(width=ww, height=hh, margin=config.exclude_margin_px)
            # a large frame is analysed shrunk (the thresholds, spacings and windows are
            # tuned in pixels of frames whose longer side is up to work_side: 9x less work
            # at 1280x720; a phone's upright 480x848, once analysed whole, 4x)
            shrink = max(1, -(-max(ww, hh) // config.work_side))
        if shrink > 1:
            full[j] = image
            image = cv2.resize(image, (ww // shrink, hh // shrink), interpolation=cv2.INTER_AREA)
        window[j] = image
        if j < _CALIB_FRAMES - 1 and j < n - 1:
            continue  # the first frames calibrate the focal length first
        if chain is None:
            first = [window[p] for p in sorted(window)]
            small_motions = [_shrunk_motion(m, shrink) for m in motions]
            focal = calibrate_focal(first, small_motions[: len(first)], focal / shrink)
            result.focal = focal * shrink
            sh, sw = window[j].shape[:2]
            chain = _Chain(small_motions, focal, sw, sh)
        while nxt < n and need(nxt) <= j:
            draft = config.reregister and nxt + 1 < n and motions[nxt + 1].result.ok
            analyse(nxt, draft)
            if draft and nxt in result.frames:
                reregister(nxt)
                analyse(nxt)  # in full, with the motion that ignored the objects
            drafts.pop(nxt, None)
            nxt += 1
            for old in [p for p in window if p < min(nxt - 1 - 4 * k, j - _CALIB_FRAMES)]:
                del window[old]
                full.pop(old, None)
                grads.pop(old, None)
        if progress is not None:
            progress(1)
    if result is None:
        result = ObjectsResult(width=0, height=0)
    return result, motions
