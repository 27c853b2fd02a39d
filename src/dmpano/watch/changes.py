"""What differs from the background: moving objects and changes of the scene.

Every placed frame is compared with the panorama seen through its camera, at the
exposure measured for it (:mod:`dmpano.watch.locate`). The difference is cut into regions
by the objects stage's detection (§4 step 1: smoothing, a robust threshold raised where
the background is textured, closing, hole filling, grouping; :func:`find_regions`), and
each region is then asked whether it moves: compared with the frames ``g`` before and
``g`` after it (motion compensated through the cameras, for each ``g`` of
``motion_gaps``: §4's three-frame difference), a mover differs from both in a good part
of its pixels; a parked car or an opened door does not, even in the frames where it
appears (it differs from the frames before only). A frame is therefore analysed
``max(motion_gaps)`` frames after it arrives.

* **Movers** are linked from frame to frame in panorama coordinates into tracks.
* **Changes of the scene** are accumulated on a grid of panorama cells: a cell counts the
  frames in a row that saw it changed and still; a cell seen unchanged starts again from
  zero, a cell out of view keeps its count. Cells whose count reaches ``persist_s`` of
  video form the changed regions, each one event, open until its cells are seen unchanged.

Memory is bounded: the ``2 max(motion_gaps) + 1`` frames of the window at the comparison
resolution, the cell grid, the open events (their crops go to the ``sink`` once reported,
at most ``crops_per_event`` held before), and the ended ones until the driver retires
them to disk.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.detect import Region, _disc, fill_holes, find_regions, texture
from dmpano.dynamic.stage import sprite_alpha
from dmpano.watch.config import WatchConfig
from dmpano.watch.locate import Camera, Reference, View, rays_of


@dataclass
class Event:
    """One mover's track or one change of the scene.

    Attributes
    ----------
    id : int
    kind : str
        ``"object"`` (it moves) or ``"change"`` (it appeared or left, and stays).
    first, last : int
        Positions (0-based frame numbers of the watched video) of its first and last view.
    points : list of dict
        Per frame seen: ``frame``, ``pano`` (x, y) of its centre, ``box`` (x0, y0, x1, y1)
        in frame pixels, ``area`` (frame px).
    rect : list of float
        ``[x0, y0, x1, y1]`` in panorama pixels, the union of where it was seen (x0 may
        exceed x1 across the seam of a full turn: the rectangle wraps).
    frames : list of dict
        Its crops written so far (through the detector's ``sink``): ``index`` (frame),
        ``sprite`` (the name the sink gave), ``sprite_origin`` (x, y) and ``scale``
        (crop pixels per frame pixel) in frame pixels, ``panorama_xy``, ``panorama_bbox``.
    held : list of (dict, ndarray)
        Crops not written yet (an event not yet reported, or a detector without a sink):
        the entry as in ``frames`` without ``sprite``, and the BGRA crop.
    """

    id: int
    kind: str
    first: int
    last: int
    points: list = field(default_factory=list)
    rect: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    held: list = field(default_factory=list)
    reported: bool = False
    closed: bool = False
    #: a change found to be part of another (reported apart, grown together): its id
    merged_into: int | None = None
    #: a change's latest good view: (entry as in ``frames``, BGRA crop)
    latest: tuple | None = None


#: the least distance (panorama px) a track must travel to be a mover
MIN_TRAVEL_PX = 6.0


def _wrap(dx: float, width: float | None) -> float:
    if width is None:
        return dx
    return (dx + width / 2) % width - width / 2


class ChangeDetector:
    """Streaming change detection over placed frames; see the module docstring.

    Parameters
    ----------
    ref : Reference
    size : (int, int)
        The comparison frames' size (W, H).
    fps : float
    config : WatchConfig
    objects : ObjectsConfig
        The detection's thresholds (§4 step 1).
    sink : callable(Event, frame, BGRA crop) -> str, optional
        Stores a reported event's crop and returns its name (a file); without one, each
        event holds at most ``crops_per_event`` crops in memory.
    """

    def __init__(
        self,
        ref: Reference,
        size: tuple[int, int],
        fps: float,
        config: WatchConfig = WatchConfig(),
        objects: ObjectsConfig = ObjectsConfig(),
        sink: Callable[[Event, int, np.ndarray], str] | None = None,
    ) -> None:
        self.ref, self.size, self.fps = ref, size, fps
        self.sink = sink
        self.config, self.objects = config, objects
        cyl = ref.cylinder
        c = config.cell_px
        self.grid_shape = (math.ceil(cyl.height / c), math.ceil(cyl.width / c))
        self.streak = np.zeros(self.grid_shape, np.int32)
        self.start = np.full(self.grid_shape, -1, np.int32)  # frame the streak began
        #: the frames around the one analysed: (t, frame, camera, gain, view); a frame is
        #: analysed once the frames ``max(motion_gaps)`` after it are in (or at the end)
        self.lag = max(config.motion_gaps)
        self.window: deque = deque(maxlen=2 * self.lag + 1)
        self.events: list[Event] = []
        self._tracks: list[Event] = []  # open mover tracks
        self._changes: list[Event] = []  # open scene changes
        self._next_id = 1
        self.persist = max(2, round(config.persist_s * fps))
        w, h = size
        ys, xs = np.mgrid[0:h:2, 0:w:2]
        self._grid_xy = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
        self._pending: list = []  # (t, region, camera, frame) of regions not yet judged

    # ---- per frame ---------------------------------------------------------------------
    def add(
        self,
        t: int,
        frame: np.ndarray,
        camera: Camera | None,
        gain: float,
        view: View | None = None,
    ) -> list[tuple[str, Event]]:
        """Add frame ``t`` (comparison size, BGR uint8) placed at ``camera`` (its pixels)
        with exposure ``gain`` (``camera`` None: the frame is not placed); ``view``: the
        panorama seen through ``camera``, when already rendered. The frame ``lag`` frames
        before is analysed now, against the frames before *and* after it (§4's
        three-frame difference). Returns ``(what, event)`` for each event that became
        reportable (``"start"``) or ended (``"end"``) now, in that order."""
        if camera is not None and view is None:
            w, h = self.size
            view = self.ref.render(camera, w, h)
        self.window.append((t, frame, camera, gain, view))
        if len(self.window) <= self.lag:
            return []
        return self._analyse(self.window[-1 - self.lag])

    def _analyse(self, entry) -> list[tuple[str, Event]]:
        t, frame, camera, gain, view = entry
        if camera is None:
            return self._end_stale(t)
        back = view.image
        self._map = (view.mx, view.my)
        # the background as the camera would record it (saturating where its gain pushes
        # the panorama past white); the largest difference over the channels
        # both lightly smoothed: the panorama, resampled twice, is a little softer than the
        # frame, and the finest texture would differ everywhere
        soft = cv2.GaussianBlur(frame, (0, 0), 1.0)
        d = cv2.absdiff(soft, cv2.GaussianBlur(cv2.convertScaleAbs(back, alpha=gain), (0, 0), 1.0))
        diff = cv2.max(cv2.max(d[..., 0], d[..., 1]), d[..., 2]).astype(np.float32)
        inner = cv2.erode(view.valid.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        diff[~inner] = -1.0
        regions, _ = find_regions(
            diff, self.objects, lambda: cv2.max(texture(back), texture(frame))
        )
        movers, still, unknown = [], [], []
        for r in regions:
            moving, moved = self._moves(r, frame, camera, t)
            if moving is None:
                unknown.append(r)
            elif not moving:
                still.append(r)
            else:  # a mover, perhaps grouped with a still change beside it: cut apart
                mover, rest = self._split(r, moved)
                movers.append(mover)
                still.extend(rest)
        out = self._update_scene(t, camera, still, movers + unknown, inner, frame)
        out += self._update_tracks(t, camera, movers, frame)
        # a region no earlier frame shows (it is entering the view): a mover's first
        # frames when a track starts from it in the next frames
        self._pending = [p for p in self._pending if t - p[0] < self.config.max_gap_frames]
        for r in unknown:
            self._pending.append((t, r, camera, frame))
        return out + self._end_stale(t)

    def _split(self, region: Region, moved: np.ndarray) -> tuple[Region, list[Region]]:
        """A moving region cut into its moving part (the pixels that differ from the
        earlier frames, opened, closed and filled: a uniform shirt is still the walker)
        and the still rest beside it (a parked car the walker passes)."""
        # thin lines of moved pixels are the edges of still things (re-coded, resampled):
        # opened away before the mover's blobs are closed into one
        core = cv2.morphologyEx(moved.astype(np.uint8), cv2.MORPH_OPEN, _disc(3))
        close = _disc(self.objects.close_px)
        part = fill_holes(cv2.morphologyEx(core, cv2.MORPH_CLOSE, close))
        part = (part > 0) & region.mask
        if not part.any():
            return region, []
        near = cv2.dilate(part.astype(np.uint8), _disc(self.objects.close_px)) > 0
        rest = region.mask & ~near
        ys, xs = np.nonzero(part)
        mover = Region(
            region.x0 + int(xs.min()),
            region.y0 + int(ys.min()),
            part[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1],
        )
        w, h = self.size
        if rest.sum() < self.objects.min_area_frac * w * h:
            return mover, []
        ys, xs = np.nonzero(rest)
        still = Region(
            region.x0 + int(xs.min()),
            region.y0 + int(ys.min()),
            rest[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1],
        )
        return mover, [still]

    def _moves(
        self, region: Region, frame: np.ndarray, camera: Camera, t: int
    ) -> tuple[bool | None, np.ndarray | None]:
        """Whether ``region`` of frame ``t`` moves: whether, for some gap ``g`` of
        ``motion_gaps``, a ``moving_frac`` of its pixels differ both from frame ``t - g``
        and from frame ``t + g`` (from the one that covers them, when only one does);
        None when no such pair covers half of it. Also which of its pixels (its box,
        bool) moved so."""
        x0, y0, x1, y1 = region.bbox
        cur = frame[y0 : y1 + 1, x0 : x1 + 1].astype(np.float32)
        judged, frac = False, 0.0
        moved = np.zeros(region.mask.shape, bool)
        seen = {e[0]: e for e in self.window if e[2] is not None}
        for gap in self.config.motion_gaps:
            diffs = [self._differs(seen.get(t + s * gap), camera, region, cur) for s in (-1, 1)]
            diffs = [d for d in diffs if d is not None]
            if not diffs:
                continue
            # moved: different from the frame before *and* from the one after, where each
            # covers it (§4 step 1); what appears and stays differs from one side only
            over = np.ones(region.mask.shape, bool)
            covered = np.zeros(region.mask.shape, bool)
            for d, cov in diffs:
                over &= d | ~cov
                covered |= cov
            over &= covered & region.mask
            use = covered & region.mask
            if use.sum() < 0.5 * region.area:
                continue
            frac = max(frac, over.sum() / use.sum())
            moved |= over
            judged = True
        if not judged:
            return None, None
        return bool(frac >= self.config.moving_frac), moved

    def _differs(self, entry, camera: Camera, region: Region, cur: np.ndarray):
        """Which pixels of ``region`` (its box) differ from the frame of ``entry`` (motion
        compensated through the two cameras), and which that frame covers; None when
        there is no such frame."""
        if entry is None:
            return None
        x0, y0, x1, y1 = region.bbox
        w, h = self.size
        hom = _homography(entry[2], camera, w, h)  # this frame's pixels -> that frame's
        m = hom @ np.array([[1, 0, x0], [0, 1, y0], [0, 0, 1.0]])
        warped = cv2.warpPerspective(
            entry[1],
            m,
            (x1 - x0 + 1, y1 - y0 + 1),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderValue=(0, 0, 0),
        )
        covered = warped.max(axis=2) > 0
        d = np.abs(cur - warped.astype(np.float32)).max(axis=2)
        # the noise level from the box's background (its misregistration and coding
        # noise), not from the object itself
        around = covered & ~region.mask
        noise = float(np.median(d[around])) if around.sum() >= 50 else 4.0
        thr = max(self.objects.threshold_min, 3.0 * noise + 6.0)
        # textured ground misregistered by a fraction of a pixel, or re-coded
        # differently by a lossy video, differs by about its gradient: not motion
        grad = cv2.GaussianBlur(texture(cur.astype(np.uint8)), (0, 0), 1.0)
        thr = np.maximum(thr, self.objects.misregistration_px * grad)
        return d > thr, covered

    def _pano_of(self, camera: Camera, xy: np.ndarray) -> np.ndarray:
        w, h = self.size
        return self.ref.cylinder.to_panorama(rays_of(xy, camera.focal, w, h) @ camera.rotation.T)

    def _cells(self, camera: Camera, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of the panorama cells seen at ``mask`` (H, W bool) pixels of the
        current frame (every second pixel; ``camera`` is the current frame's)."""
        sub = mask[::2, ::2]
        if not sub.any():
            return np.zeros(0, int), np.zeros(0, int)
        mx, my = (m[::2, ::2][sub] for m in self._map)
        c = self.config.cell_px
        gh, gw = self.grid_shape
        col = np.floor((mx + 0.5) / c).astype(int)
        col = np.mod(col, gw) if self.ref.cylinder.wraps else np.clip(col, 0, gw - 1)
        row = np.clip(np.floor((my + 0.5) / c).astype(int), 0, gh - 1)
        return row, col

    # ---- changes of the scene ------------------------------------------------------------
    def _update_scene(
        self,
        t: int,
        camera: Camera,
        still: list[Region],
        others: list[Region],
        inner: np.ndarray,
        frame: np.ndarray,
    ) -> list[tuple[str, Event]]:
        """Count the still changes into the cell grid; open, grow and close the changes
        of the scene. ``others`` (movers, regions not yet judged) only date a change: a
        change that appeared in view differs from the frames before it for a moment."""
        seen = self._cell_mask(camera, inner)
        hit = self._cell_mask(camera, self._painted(still))
        hit_any = hit | self._cell_mask(camera, self._painted(others))
        self.start[hit_any & (self.start < 0)] = t
        self.streak[seen & hit] += 1
        cleared = seen & ~hit
        self.streak[cleared] = 0
        self.start[seen & ~hit_any] = -1
        core = (self.streak >= self.persist).astype(np.uint8)
        out: list[tuple[str, Event]] = []
        if not core.any() and not self._changes:
            return out
        # a change's extent: the cells changed and still at least twice, around a core
        # seen changed for the whole ``persist_s`` (its edges leave the view sooner)
        # cells of one change are grouped across gaps as the objects' pieces are
        # (``group_px``), and across the seam of a full turn
        r = max(1, math.ceil(self.objects.group_px / self.config.cell_px))
        kernel = np.ones((2 * r + 1, 2 * r + 1), np.uint8)
        labels, n, shift = self._components(self.streak >= 2, kernel)
        c = self.config.cell_px
        w, h = self.size
        gw = self.grid_shape[1]
        alive = set()
        for k in range(1, n):
            part = labels == k
            if not (core.astype(bool) & part).any():
                continue
            cells = part & (self.streak >= 2)
            if cells.sum() * c * c < self.objects.min_area_frac * w * h:
                continue
            owners = [e for e in self._changes if e.id not in alive and _overlaps(e, cells)]
            rows, cols = np.nonzero(cells)
            cols = (cols - shift) % gw + shift  # contiguous across the seam ...
            if cols.min() >= gw:  # ... starting in the turn
                cols = cols - gw
            rect = [float(cols.min() * c), float(rows.min() * c)]
            rect += [float((cols.max() + 1) * c - 1), float((rows.max() + 1) * c - 1)]
            if not owners:
                starts = self.start[cells]
                first = int(starts[starts >= 0].min(initial=t))
                ev = Event(self._next_id, "change", first, t, reported=True)
                self._next_id += 1
                self._changes.append(ev)
                self.events.append(ev)
                out.append(_notice(ev))
            else:  # parts reported apart that have grown together: one change
                ev = owners[0]
                for o in owners[1:]:
                    o.merged_into, o.closed = ev.id, True
                    ev.first = min(ev.first, o.first)
                    ev.frames = sorted(ev.frames + o.frames, key=lambda f: f["index"])
                    self._changes.remove(o)
                    self.events.remove(o)
                    out.append(_notice(o))
            ev._cells = cells  # type: ignore[attr-defined]
            ev.rect = rect
            alive.add(ev.id)
            if (seen & cells).any():
                ev.last = t
                self._crop_change(ev, t, camera, cells, frame)
        for ev in list(self._changes):
            if ev.id not in alive:  # its cells were seen unchanged: the change is over
                ev.closed = True
                self._changes.remove(ev)
                out.append(_notice(ev))
        return out

    def _components(self, mask: np.ndarray, kernel: np.ndarray) -> tuple[np.ndarray, int, int]:
        """Connected components of ``mask`` (grid cells) dilated by ``kernel``: (labels, count
        with the background, the column the labels start at). For a full turn the grid is
        first turned so that it starts at an empty column, so that a change across the
        seam is one component; labels are turned back."""
        grown = cv2.dilate(mask.astype(np.uint8), kernel)
        shift = 0
        if self.ref.cylinder.wraps:
            empty = np.nonzero(~grown.any(axis=0))[0]
            shift = int(empty[0]) if len(empty) else 0
        n, labels = cv2.connectedComponents(np.roll(grown, -shift, axis=1), connectivity=8)
        return np.roll(labels, shift, axis=1), n, shift

    def _painted(self, regions: list[Region]) -> np.ndarray:
        w, h = self.size
        mask = np.zeros((h, w), bool)
        for r in regions:
            r.paint(mask)
        return mask

    def _cell_mask(self, camera: Camera, mask: np.ndarray) -> np.ndarray:
        out = np.zeros(self.grid_shape, bool)
        rows, cols = self._cells(camera, mask)
        out[rows, cols] = True
        return out

    def _crop_change(self, ev: Event, t: int, camera: Camera, cells: np.ndarray, frame) -> None:
        """The frame's view of a change: once per ``persist`` frames for its first
        ``crops_per_event`` crops, then once per 30 s; its cells' pixels boxed, alpha 255
        over the change."""
        kept = ev.frames + [e for e, _ in ev.held]
        # once a change has its first crops, one more each half minute: a change that
        # stays for hours keeps a bounded record
        every = self.persist if len(kept) < self.config.crops_per_event else 30 * self.fps
        if kept and t - kept[-1]["index"] < every:
            return
        w, h = self.size
        rows, cols = self._cells(camera, np.ones((h, w), bool))
        inside = cells[rows, cols].reshape(-1)
        if inside.sum() < 4:
            return
        pts = self._grid_xy[inside]
        x0, y0 = (int(v) for v in pts.min(axis=0))
        x1, y1 = (int(min(v + 1, s - 1)) for v, s in zip(pts.max(axis=0), (w, h), strict=True))
        mask = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        ij = pts.astype(int) - (x0, y0)
        mask[ij[:, 1], ij[:, 0]] = 255
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8), anchor=(0, 0))
        crop = np.dstack([frame[y0 : y1 + 1, x0 : x1 + 1], mask])
        self._keep(ev, t, crop, (x0, y0, x1, y1), camera, 1.0)
        ev.points.append(
            {
                "frame": t,
                "pano": [float(np.mean(ev.rect[0::2])), float(np.mean(ev.rect[1::2]))],
                "box": [x0, y0, x1, y1],
                "area": int((mask > 0).sum()),
            }
        )

    def _keep(self, ev: Event, t: int, crop: np.ndarray, box, camera: Camera, scale: float):
        """Keep ``crop`` (BGRA) of frame ``t`` covering ``box`` (comparison pixels) at
        ``scale`` crop pixels per comparison pixel: written at once for a reported event
        with a sink; else held, at most ``crops_per_event`` (every second one dropped past
        that, so that they stay spread over the event's time)."""
        cyl = self.ref.cylinder
        lr = self._pano_of(camera, _corners(box))
        if cyl.wraps:  # contiguous across the seam
            lr[:, 0] = lr[0, 0] + np.array([_wrap(v - lr[0, 0], cyl.width) for v in lr[:, 0]])
        cx = float(np.mod(lr[:, 0].mean(), cyl.width)) if cyl.wraps else float(lr[:, 0].mean())
        entry = {
            "index": t,
            "sprite_origin": [float(box[0]), float(box[1])],
            "scale": float(scale),
            "panorama_xy": [cx, float(lr[:, 1].mean())],
            "panorama_bbox": [
                float(lr[:, 0].min()),
                float(lr[:, 1].min()),
                float(lr[:, 0].max()),
                float(lr[:, 1].max()),
            ],
        }
        ev.held.append((entry, crop))
        if ev.kind == "change":  # what stands there now, for the change map: the latest
            # of the views that show most of it
            area = int((crop[..., 3] > 0).sum())
            if ev.latest is None or area >= 0.8 * int((ev.latest[1][..., 3] > 0).sum()):
                ev.latest = (entry, crop)
        if ev.reported and self.sink is not None:
            self._flush(ev)
        elif len(ev.held) > self.config.crops_per_event:
            ev.held = ev.held[::2]

    def _flush(self, ev: Event) -> None:
        for entry, crop in ev.held:
            ev.frames.append({**entry, "sprite": self.sink(ev, entry["index"], crop)})
        ev.held = []

    # ---- movers --------------------------------------------------------------------------
    def _update_tracks(
        self, t: int, camera: Camera, movers: list[Region], frame: np.ndarray
    ) -> list[tuple[str, Event]]:
        cyl = self.ref.cylinder
        width = cyl.width if cyl.wraps else None
        reach = self.config.max_jump_frac * self.size[0] * self.ref.focal / camera.focal
        taken: set[int] = set()  # python ids of the tracks continued by this frame
        out: list[tuple[str, Event]] = []
        self._focal = camera.focal
        for r in movers:
            ys, xs = np.nonzero(r.mask)
            centre = np.array([[xs.mean() + r.x0, ys.mean() + r.y0]])
            p = self._pano_of(camera, centre)[0]
            best, dist = None, reach
            for ev in self._tracks:
                if id(ev) in taken:
                    continue
                q = ev.points[-1]["pano"]
                d = math.hypot(_wrap(p[0] - q[0], width), p[1] - q[1])
                if d < dist:
                    best, dist = ev, d
            if best is None:  # numbered when reported (most short tracks never are)
                best = Event(-1 - len(self._tracks) - len(taken), "object", t, t)
                self._tracks.append(best)
                for item in self._entering(p, reach, width):
                    self._add_point(best, *item)
            taken.add(id(best))
            self._add_point(best, t, r, camera, frame, p)
            if (
                not best.reported
                and len(best.points) >= self.config.min_track_frames
                and self._travelled(best, width)
            ):
                best.reported = True
                best.id = self._next_id
                self._next_id += 1
                self.events.append(best)
                if self.sink is not None:
                    self._flush(best)
                out.append(_notice(best))
        return out

    def _travelled(self, ev: Event, width: float | None) -> bool:
        """Whether a track's centre has moved over the panorama by at least a quarter of
        its size (at least :data:`MIN_TRAVEL_PX`): something that appears and stays also
        differs from the frames before it, for a moment, without going anywhere."""
        p0 = ev.points[0]["pano"]
        far = max(
            math.hypot(_wrap(p["pano"][0] - p0[0], width), p["pano"][1] - p0[1]) for p in ev.points
        )
        x0, y0, x1, y1 = ev.points[-1]["box"]
        size = math.sqrt((x1 - x0 + 1) * (y1 - y0 + 1)) * self.ref.focal / self._focal
        return far >= max(MIN_TRAVEL_PX, 0.25 * size)

    def _add_point(self, ev: Event, t: int, r: Region, camera: Camera, frame, p) -> None:
        cyl = self.ref.cylinder
        width = cyl.width if cyl.wraps else None
        ev.first, ev.last = min(ev.first, t), max(ev.last, t)
        x0, y0, x1, y1 = r.bbox
        ev.points.append(
            {
                "frame": t,
                "pano": [float(p[0]), float(p[1])],
                "box": [int(x0), int(y0), int(x1), int(y1)],
                "area": r.area,
            }
        )
        _grow_rect(ev, self._pano_of(camera, _corners(r.bbox)), width)
        if (len(ev.points) - 1) % self.config.crop_every:
            return
        alpha = sprite_alpha(r.mask.astype(np.uint8) * 255)
        self._keep(ev, t, np.dstack([frame[y0 : y1 + 1, x0 : x1 + 1], alpha]), r.bbox, camera, 1.0)

    def _entering(self, p: np.ndarray, reach: float, width: float | None) -> list:
        """The pending regions (entering the view) that lead to a new track starting at
        panorama point ``p``: followed back frame by frame, nearest first; oldest first."""
        chain, here = [], p
        for t in sorted({q[0] for q in self._pending}, reverse=True):
            best, dist = None, reach
            for item in self._pending:
                if item[0] != t:
                    continue
                _, r, cam, _ = item
                ys, xs = np.nonzero(r.mask)
                q = self._pano_of(cam, np.array([[xs.mean() + r.x0, ys.mean() + r.y0]]))[0]
                d = math.hypot(_wrap(q[0] - here[0], width), q[1] - here[1])
                if d < dist:
                    best, dist = (item, q), d
            if best is None:
                break
            item, here = best
            self._pending.remove(item)
            chain.append((*item, here))
        return chain[::-1]

    def _end_stale(self, t: int) -> list[tuple[str, Event]]:
        out = []
        for ev in list(self._tracks):
            if t - ev.last > self.config.max_gap_frames:
                self._tracks.remove(ev)
                if ev.reported:
                    ev.closed = True
                    out.append(_notice(ev))
        return out

    def finish(self) -> list[tuple[str, Event]]:
        """Analyse the last frames (against the frames before them only) and end every
        open event (the video is over); returns the events reported or ended so."""
        out = []
        for entry in list(self.window)[max(0, len(self.window) - self.lag) :]:
            out += self._analyse(entry)
        self.window.clear()
        for ev in self._tracks:
            if ev.reported:
                ev.closed = True
                out.append(_notice(ev))
        for ev in self._changes:
            ev.closed = True
            out.append(_notice(ev))
        self._tracks, self._changes = [], []
        return out

    def change_mask(self) -> np.ndarray:
        """(grid rows, grid cols) bool: the cells where the scene changed and stayed so."""
        return self.streak >= self.persist


def _notice(ev: Event) -> tuple[str, Event]:
    """What happened to ``ev`` now: ``("start", ev)`` or ``("end", ev)``."""
    return ("end" if ev.closed else "start"), ev


def _overlaps(ev: Event, cells: np.ndarray) -> bool:
    old = getattr(ev, "_cells", None)
    return old is not None and bool((old & cells).any())


def _corners(bbox) -> np.ndarray:
    x0, y0, x1, y1 = bbox
    return np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]], np.float64)


def _grow_rect(ev: Event, pts: np.ndarray, width: float | None) -> None:
    """Grow the event's panorama rectangle to hold ``pts`` (N, 2), continuous across the
    seam (x0 kept near the track's first point; a rectangle past the seam wraps)."""
    x = pts[:, 0].copy()
    ref = ev.rect[0] if ev.rect else float(x[0])
    if width is not None:
        x = ref + np.array([_wrap(v - ref, width) for v in x])
    lo = [float(x.min()), float(pts[:, 1].min())]
    hi = [float(x.max()), float(pts[:, 1].max())]
    if ev.rect:
        lo = [min(lo[0], ev.rect[0]), min(lo[1], ev.rect[1])]
        hi = [max(hi[0], ev.rect[2]), max(hi[1], ev.rect[3])]
    ev.rect = [lo[0], lo[1], hi[0], hi[1]]


def _homography(src: Camera, dst: Camera, width: int, height: int) -> np.ndarray:
    """Pixels of a frame seen by ``dst`` -> pixels of one seen by ``src`` (3, 3)."""

    def k(f: float) -> np.ndarray:
        return np.array([[f, 0, (width - 1) / 2.0], [0, f, (height - 1) / 2.0], [0, 0, 1.0]])

    return k(src.focal) @ src.rotation.T @ dst.rotation @ np.linalg.inv(k(dst.focal))
