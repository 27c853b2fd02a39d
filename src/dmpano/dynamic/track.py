"""Tracks, panorama locations and the dynamic mosaic (step 4 of §4, Fig. 7c).

Objects are linked frame to frame by their centroids in panorama coordinates (which do
not move with the camera): each object continues the nearest track seen within the last
few frames, if it is close enough, else it starts a new one. An object the camera turned
away from and met again (after the head-tail closure of a full turn, or further along the
pan) starts a second track: tracks whose sprites have the same colours and whose
positions a plausible speed joins are then joined (:func:`join_tracks`). Ids count from 1
in the order the tracks start.
"""

from __future__ import annotations

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.stage import FrameObject, ObjectsResult

#: a track may skip this many frames (a missed detection) and continue
_MAX_SKIP = 3


def _unwrap(x: np.ndarray, ref: float, width: float | None) -> np.ndarray:
    """Panorama columns brought within half a turn of ``ref`` (a wrapping panorama)."""
    if width is None:
        return x
    return ref + np.mod(x - ref + width / 2.0, width) - width / 2.0


def locate(result: ObjectsResult, geo) -> None:
    """Set every object's ``panorama_xy`` (centroid) and ``panorama_bbox`` (its contour).

    ``geo`` is the build's :class:`~dmpano.mosaic.build.MosaicGeometry`; in a wrapping
    panorama the box is kept contiguous, so it may reach past either edge.
    """
    width = geo.panorama_size[0] if geo.wraps else None
    for t, objs in result.frames.items():
        for o in objs:
            c = geo.frame_to_panorama(t, o.centroid[None])[0]
            pts = geo.frame_to_panorama(t, o.contour)
            if width is not None:
                c[0] = np.mod(c[0], width)
                pts[:, 0] = _unwrap(pts[:, 0], c[0], width)
            o.panorama_xy = c
            o.panorama_bbox = np.concatenate([pts.min(axis=0), pts.max(axis=0)])


def link_tracks(
    result: ObjectsResult, geo, config: ObjectsConfig, stands_for: np.ndarray | None = None
) -> list[list[FrameObject]]:
    """Link the located objects into tracks with stable ids (sets ``track`` of each).

    Parameters
    ----------
    stands_for : ndarray, shape (N,), int, optional
        How many input frames each position stands for: 1 and the frames the frame stride
        skipped before it (``1 + len(motion.skipped)``); all 1 without it.

    Returns
    -------
    list of list of FrameObject
        Tracks seen over at least ``min_track_frames`` input frames (each object counting
        the frames its position stands for: a walker on a slow pan registered every third
        frame is seen as long as with every frame registered), by id (id = position + 1).
    """
    width = geo.panorama_size[0] if geo.wraps else None
    reach = config.track_max_jump_frac * result.width
    tracks: list[list[FrameObject]] = []
    for t in sorted(result.frames):
        objs = result.frames[t]
        live = [k for k, tr in enumerate(tracks) if 0 < t - tr[-1].t <= _MAX_SKIP]
        pairs = []
        for i, o in enumerate(objs):
            for k in live:
                last = tracks[k][-1]
                dx = _unwrap(np.array([o.panorama_xy[0]]), last.panorama_xy[0], width)[0]
                dist = float(
                    np.hypot(dx - last.panorama_xy[0], o.panorama_xy[1] - last.panorama_xy[1])
                )
                if dist <= reach * (t - last.t):
                    pairs.append((dist, i, k))
        taken_o, taken_k = set(), set()
        for _, i, k in sorted(pairs):
            if i in taken_o or k in taken_k:
                continue
            tracks[k].append(objs[i])
            taken_o.add(i)
            taken_k.add(k)
        for i, o in enumerate(objs):
            if i not in taken_o:
                tracks.append([o])

    def seen(tr: list[FrameObject]) -> int:
        return len(tr) if stands_for is None else int(sum(stands_for[o.t] for o in tr))

    kept = [tr for tr in tracks if seen(tr) >= config.min_track_frames]
    kept = join_tracks(kept, width, result.width, config)
    if config.still_frac > 0:
        kept = [
            tr
            for tr in kept
            if not standing_still(tr, width, result.width, result.height, config.still_frac)
        ]
    for o in (o for objs in result.frames.values() for o in objs):
        o.track = 0
    for tid, tr in enumerate(kept, start=1):
        for o in tr:
            o.track = tid
    result.tracks = kept
    return kept


#: a track "stays at the frame's edge" when its box touches it (within this many pixels)
#: in at least this share of its frames
_EDGE_PX, _EDGE_SHARE = 2.0, 0.8


def standing_still(
    track: list[FrameObject], width: float | None, frame_w: int, frame_h: int, frac: float
) -> bool:
    """Whether a track is not a mover (static scenes reported tracks that were neither).

    * Still in the panorama: its centroid's panorama positions span less than ``frac``
      of its object's size (the median of its panorama boxes' larger side): a
      high-contrast part of the background (a red backpack on a still hiker) that the
      difference images flag where the registration is a fraction of a pixel off.
    * Fixed at the frame's edge: its box touches the frame's edge in most of its frames
      (:data:`_EDGE_SHARE`): the border, where fewer neighbours see the scene and the
      motion is least exact, moving with the camera (200-260 px through the panorama on
      the drifting sweeps; its shape changes from frame to frame, its centroid with it).

    A walker that enters at the edge walks in; one the camera follows stays near the
    frame's middle: neither is either.
    """
    pano = np.array([o.panorama_xy for o in track], np.float64)
    pano[:, 0] = _unwrap(pano[:, 0], pano[0, 0], width)
    boxes = np.array([o.panorama_bbox for o in track], np.float64)
    size = float(np.median(np.maximum(boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1])))
    if max(np.ptp(pano[:, 0]), np.ptp(pano[:, 1])) < frac * size:
        return True
    fb = np.array([o.bbox for o in track], np.float64)
    edge = (
        (fb[:, 0] <= _EDGE_PX)
        | (fb[:, 1] <= _EDGE_PX)
        | (fb[:, 2] >= frame_w - 1 - _EDGE_PX)
        | (fb[:, 3] >= frame_h - 1 - _EDGE_PX)
    )
    return bool(edge.mean() >= _EDGE_SHARE)


#: hue and saturation bins of a track's colour histogram
_HIST_BINS = (16, 8)
#: sprites of a track its histogram is taken from (evenly spread)
_HIST_SPRITES = 10


def colour_histogram(track: list[FrameObject]) -> np.ndarray | None:
    """Hue-saturation histogram (16 x 8, float32, sums to 1) of a track's sprites (the
    pixels inside their contours), from up to ten of them; None when none decodes."""
    acc = np.zeros(_HIST_BINS, np.float32)
    for o in track[:: max(1, len(track) // _HIST_SPRITES)]:
        s = cv2.imdecode(np.frombuffer(o.sprite_png, np.uint8), cv2.IMREAD_UNCHANGED)
        if s is None or s.ndim != 3 or s.shape[2] != 4:
            continue
        hsv = cv2.cvtColor(s[..., :3], cv2.COLOR_BGR2HSV)
        inside = (s[..., 3] > 0).astype(np.uint8)
        acc += cv2.calcHist([hsv], [0, 1], inside, list(_HIST_BINS), [0, 180, 0, 256])
    total = float(acc.sum())
    return acc / total if total > 0 else None


def join_tracks(
    tracks: list[list[FrameObject]], width: float | None, frame_width: int, config: ObjectsConfig
) -> list[list[FrameObject]]:
    """Join the tracks of one object seen twice, the later one continuing the earlier.

    Track B continues track A when A ended before B started, the colour histograms of
    their sprites (:func:`colour_histogram`) differ by at most ``join_max_distance``
    (Bhattacharyya), and going from A's last panorama position to B's first (the short
    way round a wrapping panorama of ``width`` columns) needs at most
    ``join_max_speed_frac * frame_width`` px a frame. The closest colours are joined
    first, each track continued at most once and continuing at most one.

    Returns
    -------
    list of list of FrameObject
        The tracks, joined ones as one (in frame order), by first frame.
    """
    if config.join_max_distance <= 0 or len(tracks) < 2:
        return tracks
    hists = [colour_histogram(tr) for tr in tracks]
    speed = config.join_max_speed_frac * frame_width
    pairs = []
    for a, ta in enumerate(tracks):
        for b, tb in enumerate(tracks):
            gap = tb[0].t - ta[-1].t
            if gap <= 0 or hists[a] is None or hists[b] is None:
                continue
            pa, pb = ta[-1].panorama_xy, tb[0].panorama_xy
            dx = _unwrap(np.array([pb[0]]), pa[0], width)[0] - pa[0]
            if np.hypot(dx, pb[1] - pa[1]) > speed * gap:
                continue
            dist = cv2.compareHist(hists[a], hists[b], cv2.HISTCMP_BHATTACHARYYA)
            if dist <= config.join_max_distance:
                pairs.append((dist, a, b))
    after: dict[int, int] = {}
    before: dict[int, int] = {}
    for _, a, b in sorted(pairs):
        if a not in after and b not in before:
            after[a], before[b] = b, a
    joined = []
    for head in (k for k in range(len(tracks)) if k not in before):
        chain, k = list(tracks[head]), head
        while k in after:
            k = after[k]
            chain.extend(tracks[k])
        joined.append(chain)
    return sorted(joined, key=lambda tr: tr[0].t)


def _paste(canvas: np.ndarray, obj: FrameObject, geo) -> None:
    """Alpha-blend one sprite into the panorama through a local homography (the sprite is
    small, so frame -> panorama is close to projective over it)."""
    sprite = cv2.imdecode(np.frombuffer(obj.sprite_png, np.uint8), cv2.IMREAD_UNCHANGED)
    if sprite is None or sprite.ndim != 3 or sprite.shape[2] != 4:
        return
    sh, sw = sprite.shape[:2]
    gx, gy = np.meshgrid(np.linspace(0, sw - 1, 4), np.linspace(0, sh - 1, 4))
    local = np.column_stack([gx.ravel(), gy.ravel()])
    frame_xy = local + np.array([obj.region.x0, obj.region.y0], np.float64)
    pano = geo.frame_to_panorama(obj.t, frame_xy)
    pw, ph = geo.panorama_size
    if geo.wraps:
        pano[:, 0] = _unwrap(pano[:, 0], float(obj.panorama_xy[0]), pw)
    hom, _ = cv2.findHomography(local, pano)
    if hom is None:
        return
    shifts = [0.0]
    if geo.wraps:
        shifts = [-pw, 0.0, pw]
    for sx in shifts:
        lo = np.floor(pano.min(axis=0) + np.array([sx, 0.0])).astype(int)
        hi = np.ceil(pano.max(axis=0) + np.array([sx, 0.0])).astype(int) + 1
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], pw), min(hi[1], ph)
        if x1 <= x0 or y1 <= y0:
            continue
        move = np.array([[1.0, 0, sx - x0], [0, 1.0, -y0], [0, 0, 1.0]])
        warped = cv2.warpPerspective(
            sprite,
            move @ hom,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(0, 0, 0, 0),
        )
        a = warped[..., 3:].astype(np.float32) / 255.0
        view = canvas[y0:y1, x0:x1].astype(np.float32)
        canvas[y0:y1, x0:x1] = (view * (1 - a) + warped[..., :3] * a + 0.5).astype(np.uint8)


def dynamic_mosaic(panorama: np.ndarray, result: ObjectsResult, geo, config: ObjectsConfig):
    """The background panorama with every track's object pasted every ``paste_every``
    frames (Fig. 7c); (H, W, 3) uint8, a copy."""
    canvas = panorama.copy()
    for tr in result.tracks:
        first = tr[0].t
        for o in tr:
            if (o.t - first) % config.paste_every == 0:
                _paste(canvas, o, geo)
    return canvas
