"""``dmpano watch``: a later video from the panorama's spot, placed in it frame by frame,
and what changed (the paper's full-view surveillance, §1).

The driver reads like the use: for every frame of the new video,

1. shrink it for registration and for comparison (:class:`WatchConfig` widths);
2. place it in the panorama: tracked from the last camera, or found by the global search
   for the first frame and after a cut or a lost track (:mod:`dmpano.watch.locate`);
3. compare it with the background there and sort what differs into movers and changes of
   the scene (:mod:`dmpano.watch.changes`);
4. report the events as they happen (``on_event``) and, at the end, write them
   (:mod:`dmpano.watch.output`).

Frames are read one at a time; nothing but the cameras (a few numbers per frame), the
detector's bounded state and the events is kept.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.errors import InputError
from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import to_grey
from dmpano.watch.changes import ChangeDetector, Event
from dmpano.watch.config import WatchConfig
from dmpano.watch.locate import (
    Camera,
    Found,
    Reference,
    View,
    exposure,
    find,
    predict,
    residual,
    structure_fit,
    track,
)


@dataclass
class Placed:
    """One frame's camera in full-resolution pixels of the new video (None: not placed)."""

    camera: Camera | None
    gain: float
    residual: float
    method: str
    reason: str = ""
    zoom: float = float("nan")  #: magnification against the panorama's base scale
    zoom_level: tuple[int, int] | None = None  #: (spot id, level) of the bundle


class Placements:
    """The :class:`Placed` of every frame, kept in a few bytes each (float32 arrays grown by
    doubling): a sequence (``len``, index, iterate) of :class:`Placed` rebuilt on demand,
    so that hours of live input keep memory flat."""

    _METHODS = ("", "found", "tracked")

    def __init__(self) -> None:
        self._n = 0
        self._rot = np.zeros((64, 3, 3), np.float32)
        self._num = np.zeros((64, 5), np.float32)  # focal, gain, residual, zoom, placed
        self._codes = np.zeros((64, 4), np.int16)  # method, spot, level, reason
        self._reasons: dict[str, int] = {}

    def append(self, p: Placed) -> None:
        if self._n == len(self._rot):
            self._rot = np.concatenate([self._rot, np.zeros_like(self._rot)])
            self._num = np.concatenate([self._num, np.zeros_like(self._num)])
            self._codes = np.concatenate([self._codes, np.zeros_like(self._codes)])
        i = self._n
        ok = p.camera is not None
        if ok:
            self._rot[i] = p.camera.rotation
        focal = p.camera.focal if ok else np.nan
        self._num[i] = (focal, p.gain, p.residual, p.zoom, float(ok))
        spot, level = p.zoom_level if p.zoom_level is not None else (-1, -1)
        reason = self._reasons.setdefault(p.reason, len(self._reasons))
        self._codes[i] = (self._METHODS.index(p.method), spot, level, reason)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i: int) -> Placed:
        if not -self._n <= i < self._n:
            raise IndexError(i)
        i %= self._n
        focal, gain, res, zoom, ok = (float(v) for v in self._num[i])
        method, spot, level, reason = (int(v) for v in self._codes[i])
        cam = None
        if ok:  # float32 holds a rotation to 1e-7: re-orthonormalised
            u, _, vt = np.linalg.svd(self._rot[i].astype(np.float64))
            cam = Camera(u @ vt, focal)
        why = next(k for k, v in self._reasons.items() if v == reason)
        return Placed(
            cam,
            gain,
            res,
            self._METHODS[method],
            why,
            zoom,
            None if spot < 0 else (spot, level),
        )

    def __iter__(self):
        return (self[i] for i in range(self._n))


@dataclass
class WatchResult:
    """What a watch found.

    Attributes
    ----------
    size : (int, int)
        The new video's frame size (W, H).
    fps : float
    placed : Placements
        Per frame of the new video, a :class:`Placed`.
    events : list of Event
    change_cells : ndarray (rows, cols) bool
        The scene-change map at the end, on the detector's cell grid.
    cell_px : int
    seconds : float
        Wall time of the loop.
    """

    size: tuple[int, int]
    fps: float
    placed: Placements = field(default_factory=Placements)
    events: list = field(default_factory=list)
    change_cells: np.ndarray | None = None
    cell_px: int = 4
    compare_scale: float = 1.0  #: comparison pixels per pixel (the events' boxes)
    seconds: float = 0.0


def _factor(width: int, limit: int) -> int:
    return max(1, math.ceil(width / limit))


def _shrink(image: np.ndarray, k: int) -> np.ndarray:
    if k == 1:
        return image
    h, w = image.shape[:2]
    return cv2.resize(image, (w // k, h // k), interpolation=cv2.INTER_AREA)


def _scaled(cam: Camera, s: float) -> Camera:
    return Camera(cam.rotation, cam.focal * s)


def _notify(what, ev, result, detector, on_event, retire) -> None:
    if on_event is not None:
        on_event(what, ev, result)
    if what == "end" and retire is not None and ev.merged_into is None and ev in detector.events:
        detector.events.remove(ev)  # written out: nothing of it stays here
        retire(ev, result)


def _checked(
    ref: Reference, found: Found, grey_c: np.ndarray, s: float, config: WatchConfig
) -> tuple[Found, View | None]:
    """``found`` (track pixels) checked at the comparison size (``s`` comparison pixels per
    track pixel): its exposure and residual measured on the view of its camera; the frame
    is lost when the residual exceeds ``max_residual``, or, for a placement on local
    contrast, by the global search or with a residual over half that (another day's
    light, where grey levels may differ everywhere and a wrong place may differ little
    more), when the view does not fit its structure clearly better than views
    :data:`PROBE_PX` beside it."""
    if not found.ok:
        return found, None
    h, w = grey_c.shape
    cam = _scaled(found.camera, s)
    view = found.view
    if s != 1.0 or view is None or view.valid.shape != (h, w):
        view = ref.render(cam, w, h)
    gain = exposure(grey_c, to_grey(view.image), view.valid)
    res = residual(grey_c, view, gain)
    if found.normalised or found.method == "found" or res > config.max_residual / 2:
        fit = structure_fit(ref, grey_c, cam, view, PROBE_PX)
        if not fit <= PROBE_RATIO:
            why = f"the frame fits the panorama no better there than {PROBE_PX} px beside it"
            return Found(None, gain, res, found.method, why), None
    elif not res <= config.max_residual:
        why = f"the frame differs from the panorama by {res:.0f} grey levels on average"
        return Found(None, gain, res, found.method, why), None
    return Found(found.camera, gain, res, found.method), view


#: a placement on local contrast is checked against views this many pixels beside it ...
PROBE_PX = 16
#: ... whose structural residual must exceed its own by 1 / this
PROBE_RATIO = 0.92


def live_frames(spec: str, idle_s: float = 5.0) -> Iterator[tuple[np.ndarray, float]]:
    """Frames of a camera device, a stream URL or a file that OpenCV opens, as they come:
    ``(image, fps)``. A device number may be given as ``"0"``. Reading stops when the
    source ends (no frame for ``idle_s`` seconds)."""
    src: int | str = int(spec) if spec.isdigit() else spec
    cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise InputError(
            f"cannot open {spec} as a live source; pass a camera device (/dev/video0), a "
            "stream URL (rtsp://...) or a video file that OpenCV's FFmpeg backend reads"
        )
    fps = cap.get(cv2.CAP_PROP_FPS)
    fps = float(fps) if fps and 1.0 <= fps <= 240.0 else 30.0
    try:
        waited = 0.0
        while True:
            ok, img = cap.read()
            if ok and img is not None:
                waited = 0.0
                if img.ndim == 2:
                    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
                yield img, fps
                continue
            if waited >= idle_s:
                return
            time.sleep(0.1)
            waited += 0.1
    finally:
        cap.release()


def file_frames(spec: str | Path) -> Iterator[tuple[np.ndarray, float]]:
    """Frames of a video file, a folder of images or a glob (:func:`dmpano.io.open_frames`),
    ``(image, fps)``. The source is opened at once: a missing or unreadable one raises
    :class:`InputError` here, not when the first frame is asked for."""
    from dmpano.io import open_frames

    source = open_frames(spec)
    return ((f.image, source.fps) for f in source)


def watch(
    bundle,
    frames: Iterator[tuple[np.ndarray, float]],
    config: WatchConfig = WatchConfig(),
    motion: MotionConfig = MotionConfig(),
    objects: ObjectsConfig = ObjectsConfig(),
    on_event: Callable[[str, Event, WatchResult], None] | None = None,
    on_frame: Callable[[int, Placed], None] | None = None,
    sink: Callable[[Event, int, np.ndarray], str] | None = None,
    retire: Callable[[Event, WatchResult], None] | None = None,
) -> WatchResult:
    """Place every frame of ``frames`` in the bundle's panorama and detect what changed.

    Parameters
    ----------
    bundle : dmpano.bundle.Bundle
        Built with camera rotations (the default; a ``--rectify cone`` bundle is refused).
    frames : iterator of (ndarray (H, W, 3) uint8 BGR, float fps)
        See :func:`file_frames` and :func:`live_frames`.
    on_event : callable(str, Event, WatchResult), optional
        Called with ``"start"`` when an event becomes reportable and with ``"end"`` when
        it ends (a change merged into another ends with ``merged_into`` set). Events are
        reported ``max(motion_gaps)`` frames late: a frame is judged against the frames
        before and after it.
    on_frame : callable(int, Placed), optional
        Called after each frame (progress).
    sink : callable(Event, int, ndarray) -> str, optional
        Stores the reported events' crops as they come (:meth:`EventsWriter.sink`);
        without one each event holds a few in memory.
    retire : callable(Event, WatchResult), optional
        Takes each event once it has ended (:meth:`EventsWriter.retire` writes it out);
        it is then dropped, and ``result.events`` holds only the events still open at the
        end. Without one every event stays in ``result.events``.

    Returns
    -------
    WatchResult

    Raises
    ------
    InputError
        The bundle is a cone bundle, or the video has no frame.
    """
    ref = Reference.from_bundle(bundle)
    result: WatchResult | None = None
    detector: ChangeDetector | None = None
    start = time.perf_counter()
    last: list[tuple[int, Camera]] = []  # the last two placed frames and cameras (track
    # pixels), newest last
    for t, (image, fps) in enumerate(frames):
        h, w = image.shape[:2]
        if result is None:
            result = WatchResult((w, h), fps, cell_px=config.cell_px)
            kt = _factor(w, config.track_width)
            kc = _factor(w, config.compare_width)
            detector = ChangeDetector(ref, (w // kc, h // kc), fps, config, objects, sink)
        elif (w, h) != result.size:
            raise InputError(
                f"frame {t} is {w}x{h}, the first was {result.size[0]}x{result.size[1]}; "
                "watch one stream of one size"
            )
        small_t = _shrink(image, kt)
        small_c = small_t if kc == kt else _shrink(image, kc)
        st, sc = small_t.shape[1] / w, small_c.shape[1] / w  # working pixels per pixel
        grey_c = to_grey(small_c)
        found, view, light = None, None, None
        if last and t - last[-1][0] > max(1, round(config.coast_s * fps)):
            last = []  # lost too long: the camera may be anywhere by now
        if last:
            (t1, cam1), (t0, cam0) = last[-1], last[0]
            pred = predict(cam1, cam0 if t0 < t1 else None, steps=t - t1, apart=max(t1 - t0, 1))
            # from the motion continued when there is one, else (or when that fails)
            # searching the §2.2 hierarchy from its coarsest level; grey levels first,
            # then local contrast (another day's light), on a larger frame: its finer
            # structure is what is left to match
            lights = (False, True) if config.normalise else (False,)
            tries = [(False, n) for n in lights] if len(last) > 1 else []
            tries += [(True, n) for n in lights]
            for search, norm in tries:
                img, si = small_t, st
                if norm:
                    if light is None:
                        light = _shrink(image, _factor(w, config.light_track_width))
                    img, si = light, light.shape[1] / w
                got = track(ref, img, _scaled(pred, si / st), motion, search=search, normalise=norm)
                if got.ok:
                    # (the view it drew is at the track's size: of use only unscaled)
                    view_kept = got.view if si == st else None
                    got = replace(got, camera=_scaled(got.camera, st / si), view=view_kept)
                found, view = _checked(ref, got, grey_c, sc / st, config)
                if found.ok:
                    break
        if found is None or not found.ok:  # the first frame, a cut, a lost track
            # on the frame as read (or shrunk to about the panorama's scale): the global
            # search is rare, and its features want every pixel
            kf = _factor(w, max(config.track_width, 2 * ref.frame_size[0]))
            big = _shrink(image, kf)
            sf = big.shape[1] / w
            got = find(ref, big, motion, config.features, config.min_inliers, config.normalise)
            if got.ok:
                got = replace(got, camera=_scaled(got.camera, st / sf))
            found, view = _checked(ref, got, grey_c, sc / st, config)
        if found.ok:
            last = [*last, (t, found.camera)][-2:]
            cam = _scaled(found.camera, 1 / st)
            placed = Placed(
                cam,
                found.gain,
                found.residual,
                found.method,
                zoom=ref.zoom_of(cam, w),
                zoom_level=ref.zoom_level(cam, w, h),
            )
        else:  # ``last`` stays: the next frames try to resume from it (``coast_s``)
            placed = Placed(None, found.gain, found.residual, found.method, found.reason)
        result.placed.append(placed)
        cam_c = None if placed.camera is None else _scaled(placed.camera, sc)
        for what, ev in detector.add(t, small_c, cam_c, placed.gain, view):
            _notify(what, ev, result, detector, on_event, retire)
        if on_frame is not None:
            on_frame(t, placed)
    if result is None:
        raise InputError("the video has no frames; pass a video with at least one frame")
    for what, ev in detector.finish():
        _notify(what, ev, result, detector, on_event, retire)
    result.events = [e for e in detector.events if e.reported]
    result.change_cells = detector.change_mask()
    result.compare_scale = detector.size[0] / result.size[0]
    result.seconds = time.perf_counter() - start
    return result
