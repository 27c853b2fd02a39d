"""``dmpano build``: the pipeline of the paper, top to bottom.

1. inter-frame motion (§2, §3.1), streaming, while looking for the closing frame;
1b. moving objects (§4): detected, outlined and cut out; their pairs registered again;
2. accumulated transforms and exposure (eq. 19);
   2b. zoom segments (§5): zoomed frames read at base scale and kept out of the mosaic;
3. head-tail closure and the cone (§3.3, eq. 21-29) — or a partial panorama;
   3b. zooming hot spots (§5): representative levels and their rectangles;
   3c. on a closed turn, the objects differenced again through the solved cameras: those
   that vanish (the pairs' misregistration) are dropped, their pairs' first motion
   restored and the cameras solved again;
4. the mosaic pass: strips (§3.2) and the temporal-median background (§3.4), which
   ignores the moving objects and keeps the levels' frames; the objects' tracks and the
   dynamic mosaic (§4, Fig. 7c);
5. the bundle, written atomically;
6. the build report (``report.html``, issue 7): a separate step whose failure is logged,
   never the build's.

Each stage is a function with a typed result (:func:`_motion` -> :class:`MotionStage`,
:func:`_moving_objects`, :func:`_chain` -> :class:`Chain`, :func:`_cameras` ->
:class:`Cameras`, :func:`_mosaic`); :func:`run_pipeline` calls them in this order, and the
focal length is decided in :func:`_cameras` alone (the pans' perspective in :class:`Chain`
is its start).
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import logging
import math
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from dmpano import __version__
from dmpano.cameras.between import frames_between
from dmpano.cameras.perspective import (
    MATCH_SIDE,
    MIN_PAIRS,
    FocalReading,
    match_pair,
    read_focal,
)
from dmpano.cameras.vertical import VerticalReading, read_vertical
from dmpano.dynamic.config import ObjectsConfig
from dmpano.errors import InputError, check_param
from dmpano.geometry import apply_homography, image_centre
from dmpano.io import imwrite, make_folder, open_frames, prefetch, require_frames
from dmpano.io.cache import FrameCache
from dmpano.io.frames import hdr_warning, warn_shortfall
from dmpano.mosaic.accumulate import (
    accumulate_gains,
    estimate_focal,
    estimate_focal_links,
    fill_failed,
    solve_gains,
    to_cylindrical,
)
from dmpano.mosaic.build import MosaicGeometry, build_panorama, plan_geometry
from dmpano.mosaic.closure import (
    Closure,
    ClosureSearch,
    overlap_gain,
    refine_on_rotation,
    remeasure_on_rotation,
)
from dmpano.mosaic.config import MosaicConfig
from dmpano.mosaic.graph import solve_chain
from dmpano.mosaic.rotations import (
    OPEN_FOCAL_PRIOR,
    RotationModel,
    axes_yaw_deg,
    build_rotation_model,
    plan_cylinder,
    stack_band_info,
)
from dmpano.motion import MotionConfig, estimate_motion, motion_to_json
from dmpano.motion.pair import prepare, refine_motion, residual, to_grey, working_size
from dmpano.motion.result import FrameMotion
from dmpano.multires import MultiresConfig
from dmpano.multires.zoom import (
    ZoomSpot,
    confirm_levels,
    find_zoom_spans,
    frame_scales,
    in_panorama,
    measure_levels,
    place_levels,
    plan_zoom_spots,
    rebase_links,
    rebase_motions,
    unzoom_matrix,
    zoom_spots_to_json,
)
from dmpano.report import ReportConfig

log = logging.getLogger(__name__)

#: relative error of an open pan's focal length beyond the solve's formal one (measured on
#: synthetic drifting partial pans of 120-260°: +2.1-2.2 %)
OPEN_FOCAL_BIAS = 0.02

#: frame pairs (long links, spread over the pan) an open pan's perspective is read on
READING_PAIRS = 20

#: largest |log| ratio of a closed turn's focal length to the one the same cameras solved
#: as an open pan give (hard hand-held sweeps: 1.9-4.5 % for the true closures; 12-15 % for
#: false ones, a repetitive scene matched a grid cell off): beyond it the match is false
MAX_CLOSURE_FOCAL_OFF = 0.08
#: a closing match that the open solve refutes and the frames' perspective would keep
#: stands only if its closed solve fits its constraints within this RMS (whitened px): the
#: true loops of the hard sweeps fit within 0.03-0.23 px (1.4 px before false movers'
#: pairs were restored), a false one 143° round on test-sphere 6-11 px
MAX_KEPT_CLOSURE_RMS_PX = 3.0

#: closing matches tried at most, best first, before the pan is left open (each costs a
#: solve of the cameras; a grid every 45° passes at most two returns near a turn)
MAX_RETURNS = 3

#: a return looked for where the open pan's cameras place it (:func:`_return_by_geometry`):
#: the frames nearest every RETURN_STEP_DEG of the turn's uncertainty (twice the focal
#: length's relative error times 360°, at most RETURN_MAX_HALF_DEG either way; a frame
#: overlaps frame 0 enough for the match some 10° either side), RETURN_UNKNOWN_FOCAL the
#: relative error without a reading of the frames' perspective
RETURN_STEP_DEG = 5.0
RETURN_MAX_HALF_DEG = 15.0
RETURN_UNKNOWN_FOCAL = 0.05
#: the objects confirmed by the cameras (stage 3c) at most this many times: the cameras
#: solved again once false objects' pairs have their first motion back align better and
#: explain more
CONFIRM_ROUNDS = 3

#: what levels the panorama when the scene's lines do not (the manifest's level_source)
LEVEL_BY_AXES = "the plane the optical axes sweep"

#: the frames whose lines give the vertical (:func:`_upright`): the nearest every
#: UPRIGHT_STEP_DEG of the pan, read at most UPRIGHT_SIDE px long
UPRIGHT_STEP_DEG = 15.0
UPRIGHT_SIDE = 640

#: widest span (degrees) a pan that never closed the circle may be given (a wider one has
#: more than a turn of frames whose return was not matched: its focal length is capped)
MAX_OPEN_SPAN_DEG = 359.0


@dataclass(frozen=True)
class BuildConfig:
    """Every stage's configuration (each defaults to its stage's defaults)."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    mosaic: MosaicConfig = field(default_factory=MosaicConfig)
    multires: MultiresConfig = field(default_factory=MultiresConfig)
    objects: ObjectsConfig = field(default_factory=ObjectsConfig)
    report: ReportConfig = field(default_factory=ReportConfig)
    jpeg_quality: int = 92
    #: decoded frames kept for the later passes (MiB); the rest are decoded again
    frame_cache_mb: float = 256.0
    #: decoded frames past frame_cache_mb written to an unnamed temporary file for the
    #: later passes (MiB, at most half the free space of the temporary folder), which
    #: read them back instead of decoding them again; 0: none
    frame_spill_mb: float = 8192.0
    #: frames whose longer side exceeds this are read shrunk to it (INTER_AREA) for the
    #: whole build, so the panorama's resolution and memory stay bounded (6000 x 4000
    #: stills at full resolution would need a 150-megapixel mosaic, some 15 GB); 0: never
    frame_max_side: int = 1600
    #: widest panorama_equirect.jpg (px): the plain 360° image other viewers load as one
    #: WebGL texture, and 8192 is the MAX_TEXTURE_SIZE nearly every GPU and phone offers
    #: (4096 on some old phones); a wider panorama is shrunk for it, its tiles and
    #: panorama.jpg keep the full resolution; 0: never shrunk
    max_texture_px: int = 8192


@dataclass
class BuildResult:
    """What a build produced, before it is written (also what the summary prints)."""

    source: dict
    motions: list
    geometry: MosaicGeometry
    panorama: np.ndarray
    mosaic: np.ndarray
    seconds: dict
    config: BuildConfig
    #: zooming hot spots (§5) and the images of their levels (frame position -> BGR frame)
    zoom_spots: list[ZoomSpot] = field(default_factory=list)
    zoom_images: dict = field(default_factory=dict)
    #: (N,) bool, the frames that entered the panorama (zoomed ones did not)
    in_panorama: np.ndarray | None = None
    objects: object = None  #: dmpano.dynamic.ObjectsResult of stage 1b (None when off)
    dynamic_mosaic: np.ndarray | None = None  #: the panorama with the objects pasted
    peak_mb: dict = field(default_factory=dict)  #: stage -> peak resident memory (MB)

    @property
    def wraps(self) -> bool:
        return self.geometry.wraps


class PeakMemory:
    """Peak resident memory of this process per stage, in MB.

    On Linux the kernel's high-water mark ``VmHWM`` (``/proc/self/status``) is read at the
    end of each stage; with ``reset`` it is also reset between stages by writing ``5`` to
    ``/proc/self/clear_refs``, so each stage gets its own peak. Elsewhere (or when the reset
    is refused) ``resource.getrusage``'s ``ru_maxrss`` is used. Without a reset a stage's
    figure is the peak so far (an upper bound that includes the stages before it).

    The reset also resets the process's ``ru_maxrss`` (what ``/usr/bin/time`` and
    ``getrusage`` report), so only :func:`build` asks for it; :func:`run_pipeline` called
    on its own (benchmarks measuring the whole process) leaves the counters alone.
    """

    def __init__(self, reset: bool = False) -> None:
        self.stages: dict[str, float] = {}
        self.resettable = reset and self._reset()

    @staticmethod
    def _reset() -> bool:
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
            return True
        except OSError:
            return False

    @staticmethod
    def peak_mb() -> float | None:
        """The current high-water mark in MB (None when the platform gives none)."""
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmHWM:"):
                        return int(line.split()[1]) / 1024.0
        except (OSError, ValueError, IndexError):
            pass
        try:
            import resource
            import sys

            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            return peak / 1024.0**2 if sys.platform == "darwin" else peak / 1024.0
        except (ImportError, OSError):
            return None

    def done(self, stage: str) -> None:
        """Record ``stage``'s peak and start the next stage's."""
        peak = self.peak_mb()
        if peak is not None:
            self.stages[stage] = peak
        if self.resettable:
            self._reset()


def _closing_motion(closure: Closure) -> np.ndarray:
    """Frame 0 -> frame E pixels as the rotation model reads it: the rotation-aware
    homography when the refinement gave one, else the similarity of eq. 22."""
    return closure.m_e1 if closure.homography is None else closure.homography


def _typical_residual(motions: list) -> float:
    """Median residual (mean absolute grey difference) of the registered pairs so far, at
    least 1 grey level: the scale of a closing match's residual."""
    sads = [m.result.residual_sad for m in motions[1:] if m.result.ok]
    return max(float(np.median(sads)), 1.0) if sads else 1.0


def run_pipeline(
    source,
    config: BuildConfig = BuildConfig(),
    progress: Callable[[str, int, int | None], None] | None = None,
    debug_dir: Path | None = None,
    memory: PeakMemory | None = None,
    cache: FrameCache | None = None,
) -> BuildResult:
    """Run stages 1-4 on an opened frame source (see :func:`dmpano.io.open_frames`).

    Each stage is a function with a typed result (:class:`MotionStage`, the objects,
    :class:`Chain`, :class:`Cameras`, the mosaic); this one only calls them in the paper's
    order and times them.

    Parameters
    ----------
    progress : callable(stage, advance, total), optional
    debug_dir : Path, optional
        Where numbered per-stage debug images go: the motion stage's per-pair images in
        ``debug_dir / "1_motion"`` (see :mod:`dmpano.motion.debug`), the mosaic stage's in
        ``debug_dir / "2_mosaic"`` (see :func:`debug_images`).
    memory : PeakMemory, optional
        Records the peak memory of each stage (default: one that resets nothing).
    cache : FrameCache, optional
        The decoded frames' cache, kept by the caller after the build (the report reads
        its frames from it instead of seeking the video); the caller clears it. Default:
        one of ``config.frame_cache_mb``, dropped after the mosaic pass.
    """
    run = _Run.start(source, config, progress, memory, cache)
    with run.stage("motion"):  # 1. pairs, long links, closing-frame candidates
        motion = _motion(run, None if debug_dir is None else Path(debug_dir) / "1_motion")
    objects = None
    if config.objects.enabled:  # 1b. moving objects (§4), their pairs registered again
        with run.stage("objects"):
            objects, motion = _moving_objects(run, motion)
    with run.stage("closure"):  # 2-3. the chain, the closure, the one camera solve
        chain = _chain(run, motion)
        cameras = _cameras(run, motion, chain, objects)
        # 3b. zooming hot spots (§5): the levels chosen (a moment's work); measured below
        spots = plan_zoom_spots(chain.spans, chain.registered, *run.size, config.multires)
    for _ in range(CONFIRM_ROUNDS if objects is not None and config.objects.confirm else 0):
        # 3c. the objects differenced again through the solved cameras: what vanishes was
        # the pairs' misregistration (timed with the cameras, which it may solve again)
        with run.stage("closure"):
            restored = _confirm_objects(run, motion, cameras, objects)
        if restored is None:
            break
        # the pairs registered again without those false objects have their first motion
        # back, and the cameras are solved again
        motion = restored
        with run.stage("closure"):
            chain = _chain(run, motion)
            cameras = _cameras(run, motion, chain, objects)
            spots = plan_zoom_spots(chain.spans, chain.registered, *run.size, config.multires)
    with run.stage("mosaic"):  # 4. strips and the temporal median (§3.2, §3.4)
        mosaic, panorama, zoom_images = _mosaic(run, motion, cameras, spots, objects)
    with run.stage("zoom"):
        index = [m.index for m in motion.motions]
        _place_levels(spots, zoom_images, cameras.geometry, config.motion, *run.size, index)
    dynamic = None
    if objects is not None:  # §4 step (4): the objects in the panorama, tracked
        with run.stage("objects", peak=False):
            stands_for = np.array([1 + len(m.skipped) for m in motion.motions])
            dynamic = _track_objects(
                objects, cameras.geometry, panorama, config.objects, stands_for
            )
    result = BuildResult(
        source=source.info(),
        motions=motion.motions,
        geometry=cameras.geometry,
        panorama=panorama,
        mosaic=mosaic,
        seconds=run.seconds,
        config=config,
        zoom_spots=spots,
        zoom_images=zoom_images,
        in_panorama=cameras.keep,
        objects=objects,
        dynamic_mosaic=dynamic,
        peak_mb=run.memory.stages,
    )
    if debug_dir is not None:
        debug_images(result, Path(debug_dir) / "2_mosaic")
    return result


def frame_cache(config: BuildConfig) -> FrameCache:
    """An empty cache of decoded frames: ``config.frame_cache_mb`` MiB in memory, then
    ``config.frame_spill_mb`` MiB in a temporary file, at most half the free space there
    (both checked here)."""
    for name in ("frame_cache_mb", "frame_spill_mb"):
        value = getattr(config, name)
        check_param(
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and math.isfinite(value)
            and value >= 0,
            name,
            "a finite number of MiB >= 0",
            value,
        )
    spill = int(config.frame_spill_mb * 2**20)
    if spill:
        try:  # leave the disk at least half of what it had
            spill = min(spill, shutil.disk_usage(tempfile.gettempdir()).free // 2)
        except OSError:
            spill = 0
    return FrameCache(int(config.frame_cache_mb * 2**20), spill_budget=spill)


@dataclass
class _Run:
    """What the stages of one build share: the frames (read at the build's size), the
    cache of decoded frames, the progress callback and the per-stage clocks."""

    source: object
    config: BuildConfig
    cache: FrameCache
    tick: Callable[[str, int, int | None], None]
    memory: PeakMemory
    own_cache: bool = True  #: the cache is dropped after the last pass over the frames
    seconds: dict[str, float] = field(default_factory=dict)

    @classmethod
    def start(
        cls, source, config: BuildConfig, progress, memory: PeakMemory | None, cache=None
    ) -> _Run:
        """Check the build's own parameters and set the size every pass reads frames at."""
        own = cache is None
        cache = frame_cache(config) if own else cache
        check_param(
            isinstance(config.frame_max_side, int) and config.frame_max_side >= 0,
            "frame_max_side",
            "an integer number of pixels >= 0",
            config.frame_max_side,
        )
        cap = config.max_texture_px
        check_param(
            isinstance(cap, int) and not isinstance(cap, bool) and (cap == 0 or cap >= 2),
            "max_texture_px",
            "0 (no cap) or an integer number of pixels >= 2",
            cap,
        )
        size = working_size(*source.decoded_size, config.frame_max_side)
        if size != (source.width, source.height):
            log.info(
                "the frames are %dx%d: the build reads them shrunk to %dx%d (frame_max_side %d)",
                *source.decoded_size,
                *size,
                config.frame_max_side,
            )
            source.read_at(size)  # every pass, the bundle and the report see these frames
        return cls(
            source,
            config,
            cache,
            progress or (lambda stage, n, total: None),
            memory if memory is not None else PeakMemory(),
            own_cache=own,
        )

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames as the build reads them."""
        return self.source.width, self.source.height

    @contextlib.contextmanager
    def stage(self, name: str, peak: bool = True):
        """Time a stage (its seconds add up over several blocks); with ``peak``, record
        its peak memory at the end."""
        self.tick(name, 0, None)  # announced, for the progress lines of stages without frames
        t = time.perf_counter()
        yield
        self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t
        if peak:
            self.memory.done(name)

    def frames_again(self, motions: list):
        """The frames the first pass read, once more (see :func:`_read_again`)."""
        return _read_again(self.source, self.cache, [m.index for m in motions])


@dataclass(frozen=True)
class MotionStage:
    """Stage 1 (§2, §3.1): every frame's motion, the long-range links and the closing-frame
    search that the frames were offered to on the way.

    Attributes
    ----------
    motions : list of FrameMotion
        Frame t -> frame t-1 (frame 0's is the identity), in input order.
    links : list of (i, j, m, info)
        Long-range links: the pixel similarity frame i -> frame j (j < i - 1) and where
        its band fit had its information (``info["band_info"]``).
    search : ClosureSearch
        The closing-frame candidates, resolved by the cameras stage.
    first : PreparedFrame
        Frame 0 as prepared for matching (the closing match's exposure is read on it).
    first_focal : float or None
        A first focal length (px) for the objects' motion compensation and the zoom's pan
        scale: the long links' pan-induced scale, else the pairs'.
    """

    motions: list
    links: list
    search: ClosureSearch
    first: object
    first_focal: float | None


def _motion(run: _Run, debug_dir: Path | None) -> MotionStage:
    """Stage 1: the pairs' motion (streaming; decoding overlaps the matching and the frames
    are cached for the later passes), with the closing-frame search and the long-range
    links fed on the fly; then the input checked (skipped frames said, a static or blank
    video refused)."""
    config, source = run.config, run.source
    w, h = run.size
    cx, cy = image_centre(w, h)
    frames = prefetch(run.cache.tap(require_frames(source, 2)))
    search = first = None
    p_t = np.eye(3)
    motions: list = []
    links: list = []
    recent: deque = deque(maxlen=config.mosaic.link_max + 1)  # (pos, prepared, P_t, pan)
    # frames further back than any link reaches are dropped: at 1280x720 each holds some
    # 5 MB of pyramid, and a fast pan needs a few, not link_max
    far = (max(config.mosaic.link_fracs, default=0.0) + _LINK_SLACK) * w

    def done(n: int) -> None:  # input frames dealt with (a registered frame and its gap)
        run.tick("motion", n, source.frame_count)

    for pos, fm in enumerate(estimate_motion(frames, config.motion, done, debug_dir)):
        image = fm.image
        if pos == 0:
            search = ClosureSearch(
                image,
                w,
                config.mosaic.closure_min_widths,
                config.mosaic.closure_candidates,
                config.motion,
                lambda: config.mosaic.closure_max_residual * _typical_residual(motions),
                # the long links' pan-induced scale, for a return whose chained pan is off
                focal_hint=lambda: estimate_focal_links(links, w, h),
            )
            first = fm.frame  # frame 0 as prepared for matching, kept for the closure
            pan = turned = 0.0
        else:
            p_t = p_t @ fm.result.to_prev
            pan = apply_homography(p_t, np.array([[cx, cy]]))[0, 0] - cx
            # the search's pan: the pairs' shifts, each in its own frame's pixels (the
            # chain's scale drifts, 25 % long over a drifting turn)
            turned += cx - apply_homography(fm.result.to_prev, np.array([[cx, cy]]))[0, 0]
            search.offer(pos, image, turned)
            if config.mosaic.links and pos % config.mosaic.link_every == 0:
                for frac in config.mosaic.link_fracs:
                    link = _long_link(pos, fm.frame, p_t, pan, recent, frac * w, config)
                    if link is not None:
                        links.append(link)
        recent.append((pos, fm.frame, p_t.copy(), pan))
        while len(recent) > 2 and abs(pan - recent[1][3]) > far:
            recent.popleft()
        motions.append(FrameMotion(fm.index, fm.result, skipped=fm.skipped))  # drop the frame
    warn_shortfall(source)  # frames skipped or missing: said once, recorded in the manifest
    hdr_warning(source)
    _check_input(motions, w, h, getattr(source, "orientation_deg", 0))
    first_focal = estimate_focal_links(links, w, h) or estimate_focal(
        np.array([m.result.to_prev for m in motions]),
        np.array([m.result.ok for m in motions]),
        w,
        h,
    )
    return MotionStage(motions, links, search, first, first_focal)


def _moving_objects(run: _Run, motion: MotionStage) -> tuple[object, MotionStage]:
    """Stage 1b (§4): the frames read again in a window, the objects found, and every pair
    with objects registered again without them (register -> detect -> mask ->
    re-register), before the transforms are accumulated."""
    from dmpano.dynamic import find_objects

    config = run.config
    focal = motion.first_focal or config.mosaic.assumed_focal(run.size[0])
    frames = run.frames_again(motion.motions)
    try:
        objects, motions = find_objects(
            frames,
            motion.motions,
            focal,
            config.objects,
            config.motion,
            progress=lambda n: run.tick("objects", n, len(motion.motions)),
        )
    finally:
        frames.close()  # stops the reader of the frames past the cache
    return objects, replace(motion, motions=motions)


@dataclass(frozen=True)
class Chain:
    """Stage 2 (eq. 19, §5): the pair motions ready to be chained.

    Attributes
    ----------
    registered : ndarray (N, 3, 3)
        Pixel similarity frame t -> t-1 as registered, failed pairs filled in.
    to_prev : ndarray (N, 3, 3)
        The same with every zoomed frame read as its camera at base scale (§5).
    ok : ndarray (N,) bool
        The pairs that registered.
    gains : ndarray (N,)
        Exposure factor bringing each frame to frame 0's.
    spans : list
        The zoom segments (:func:`dmpano.multires.zoom.find_zoom_spans`).
    keep : ndarray (N,) bool
        The frames that may enter the panorama (the zoomed ones do not).
    links : list of (i, j, m, info)
        The long links at base scale, links to zoomed frames dropped.
    focal, focal_source : float or None, str
        The focal length (px) the pans' perspective gives and what gave it (None: none).
    """

    registered: np.ndarray
    to_prev: np.ndarray
    ok: np.ndarray
    gains: np.ndarray
    spans: list
    keep: np.ndarray
    links: list
    focal: float | None
    focal_source: str

    @property
    def zooms(self) -> np.ndarray:
        """(N,) magnification of each frame relative to the base scale (§5)."""
        return frame_scales(self.spans, len(self.to_prev))


def _chain(run: _Run, motion: MotionStage) -> Chain:
    """Stage 2: accumulated exposure (eq. 19) and the zoom segments (§5), found from the
    accumulated scale factor; the focal length of the pans' perspective."""
    config = run.config
    w, h = run.size
    n = len(motion.motions)
    ok = np.array([m.result.ok for m in motion.motions])
    registered = fill_failed(np.array([m.result.to_prev for m in motion.motions]), ok, w, h)
    gains = np.array([m.result.gain if m.result.ok else 1.0 for m in motion.motions])
    gains = accumulate_gains(gains) if config.mosaic.gain_compensation else np.ones(n)
    to_prev, links = registered, motion.links
    spans, keep = [], np.ones(n, bool)
    if config.multires.zoom_spots:
        # the pan's own scale (cos of the step's angle) is divided out with the first focal
        # length: a large step (stills taken while turning) shrinks the similarity by a few
        # per cent a pair, which would read as one long zoom
        spans = find_zoom_spans(registered, ok, w, h, config.multires, focal=motion.first_focal)
        keep = in_panorama(spans, n, config.multires)
        to_prev = rebase_motions(registered, frame_scales(spans, n), w, h)
        links = rebase_links(links, keep)
    focal = estimate_focal_links(links, w, h)
    focal_source = "pan-induced scale of the long links"
    if focal is None:
        focal = estimate_focal(to_prev, ok & keep, w, h)
        focal_source = "pan-induced scale of the pairs"
    return Chain(registered, to_prev, ok, gains, spans, keep, links, focal, focal_source)


@dataclass(frozen=True)
class Cameras:
    """Stage 3: where every frame goes (the cameras' one solve and its projections), the
    closing match it holds, and the frames that enter the panorama."""

    geometry: MosaicGeometry
    closure: Closure | None
    keep: np.ndarray  #: (N,) bool: not zoomed, and not past the closing frame


def _cameras(run: _Run, motion: MotionStage, chain: Chain, objects=None) -> Cameras:
    """Stage 3: the head-tail closure (§3.3), the chain on the cylinder and its cone (eq.
    21-29), then (``rectify`` 'rotations') the cameras' one solve over the pairs, the links
    and the closure. A closing match that the solve's focal length refutes is dropped and
    the next tried, then the turn solved as an open pan; when its cameras turn a full
    circle, the frames they place a turn on are matched (:func:`_return_by_geometry`) and
    one that passes tried as the closing match. The cameras are then levelled on the
    scene's vertical lines where enough show (:func:`_upright`). ``objects`` (stage 1b's,
    or None): their pixels
    are left out when the pairs and links are measured again."""
    config = run.config
    w, h = run.size
    search = motion.search
    returns = [c for c in (search.resolve(), *search.alternatives) if c is not None]
    focal, focal_source = chain.focal, chain.focal_source
    if focal is None:
        focal = config.mosaic.assumed_focal(w)
        focal_source = f"assumed {config.mosaic.assumed_hfov_deg:g}° field of view"
    # the frames' perspective, read at most once (it decodes and matches frames again):
    # for an open pan, or to judge a closing match, whose refusal then uses it again
    read = functools.cache(lambda: _perspective_focal(run, motion, chain))
    # the returns that passed, best first, then none: a closing match that the cameras
    # refute is dropped and the next tried (a scene that repeats along the pan); a pan
    # whose open cameras turn a full circle is looked at where they place its return
    pending, opened, tried = returns[:MAX_RETURNS], None, set()
    while True:
        found = pending.pop(0) if pending else None
        if found is not None:
            tried.add(found.frame)
        if found is None and opened is not None:
            # the return where the cameras place it was refuted too: the open pan stands
            closure, (geo, problem, model, ratios, step, reading) = None, opened
        else:
            closure, closure_gain = _closing_match(found, motion, chain, config, w, h)
            reading = None  # a closed turn measures the focal length itself
            if closure is None and config.mosaic.rectify == "rotations":
                # an open pan: its focal length from the frames' perspective, where they
                # show it
                reading = read()
                if reading is not None:
                    focal, focal_source = reading.focal, reading.describe()
            geo = _cone(chain, closure, closure_gain, focal, config.mosaic, w, h)
            if config.mosaic.rectify != "rotations":
                break
            problem, model, ratios, step = _solve_rotations(
                run, motion, chain, closure, geo.focal, objects, reading
            )
            if _refuted(closure, model, problem, chain.focal or geo.focal, read):
                continue
            if closure is None:
                opened = (geo, problem, model, ratios, step, reading)
                found = _return_by_geometry(run, motion, chain, model, reading)
                if found is not None and found.frame not in tried:
                    pending.append(found)
                    continue
        model, vertical = _upright(run, motion, chain, model)
        if vertical is not None:
            geo.extra["level_source"] = (
                f"the scene's vertical lines ({vertical.segments} segments in "
                f"{vertical.frames} frames, {vertical.rms_deg:.2f}° RMS): the turn's axis "
                f"tilted {vertical.tilt_deg:.1f}° from the optical axes' plane"
            )
        cylinder, model, focal_source, sigma = _project(
            problem, model, closure, focal_source, step, reading
        )
        geo.extra["focal_sigma_px"] = sigma
        if reading is not None and sigma is not None:
            # what the frames' perspective allows (open above: a long lens)
            high = None if math.isinf(reading.high) else reading.high
            geo.extra["focal_range_px"] = [reading.low, high]
        geo.rotations, geo.cylinder, geo.focal = model, cylinder, model.focal
        if config.mosaic.gain_compensation and ratios:
            geo.gains = _exposures(motion, chain, closure, model, ratios)
        break
    geo.extra["focal_source"] = "length of the closed turn" if geo.wraps else focal_source
    refuted = len(tried) if closure is None else len(tried) - 1
    if closure is None and refuted:
        log.warning(
            "%d closing %s passed frame 0 but not the cameras (false returns): the pan is "
            "left open",
            refuted,
            "match" if refuted == 1 else "matches",
        )
    keep = chain.keep
    if closure is not None:
        # frames after the closing one go round again: the turn is 0..E (§3.3), and a
        # second turn, not held by a closure of its own, would blur it with its drift
        keep = keep & (np.arange(len(keep)) <= closure.frame)
    geo.excluded = None if keep.all() else ~keep
    geo.zoom = chain.zooms if chain.spans else None
    return Cameras(geo, closure, keep)


def _confirm_objects(
    run: _Run, motion: MotionStage, cameras: Cameras, objects
) -> MotionStage | None:
    """Stage 3c: on a closed turn, the objects that the solved cameras explain are dropped
    (:func:`dmpano.dynamic.confirm.confirm_objects`); on an open pan, or with rectify
    'cone' (no camera rotations), they all stay. Returns the motion stage with the pairs
    that were registered again only for dropped objects restored to their first motion,
    or None when there are none (the cameras stand)."""
    from dmpano.dynamic.confirm import confirm_objects

    geo = cameras.geometry
    model = geo.rotations
    if model is None or not geo.wraps:
        # an open pan's cameras are held by its pairs and links alone: on DAVIS soapbox
        # (the camera following a large mover) they dropped parts of it, F 0.457 -> 0.417
        return None
    zoom = geo.zoom
    gains = np.asarray(geo.gains, dtype=np.float64)

    def homography(s: int, t: int) -> np.ndarray | None:
        if zoom is not None and (zoom[s] != 1.0 or zoom[t] != 1.0):
            return None  # the rotation model places frames read at base scale
        return model.homography(s, t)

    def gain(s: int, t: int) -> float:
        return float(gains[s] / max(gains[t], 1e-9))

    wanted = {p for t in objects.frames for p in range(t - 2, t + 3)}
    frames = run.frames_again(motion.motions)
    try:
        pairs = ((pos, getattr(f, "image", f)) for pos, f in enumerate(frames) if pos in wanted)
        dropped = confirm_objects(objects, pairs, homography, gain, run.config.objects)
    finally:
        frames.close()
    if not dropped:
        return None
    # pair (q - 1, q) was registered again without frame q - 1's objects and q - 2's; when
    # most objects were false, every pair is: the re-registrations that the false ones
    # drove pulled the cameras where the true ones stand too (hard sweep 17: 168 of 195
    # dropped, the 27 left where the pairs' scale drifted x1.17, the focal -0.95 %)
    mostly_false = dropped > sum(len(v) for v in objects.frames.values())
    back = [
        q
        for q in objects.original
        if mostly_false or (q - 1 not in objects.frames and q - 2 not in objects.frames)
    ]
    log.info(
        "%d objects dropped: differenced again through the solved cameras they vanish (the "
        "pairs' misregistration, not movers); %d pairs registered again for them restored",
        dropped,
        len(back),
    )
    if not back:
        return None
    motions = list(motion.motions)
    for q in back:
        motions[q] = objects.original.pop(q)
    objects.reregistered -= len(back)
    return replace(motion, motions=motions)


def _exposures(motion: MotionStage, chain: Chain, closure, model, ratios: dict) -> np.ndarray:
    """Every frame's exposure factor from the ratios measured through the solved cameras
    (the pairs', the links' and the closing match's: :func:`solve_gains`), instead of the
    chain of the similarities' ratios (eq. 19), which their keystone biases: on a drifting
    hand-held turn the chain drifted 8 % and the closing match read 5 % where the frames
    differ by 0.2 %, and the panorama came out 4 % dark."""
    ratios = dict(ratios)
    zs = chain.zooms
    if closure is not None and zs[closure.frame] == 1.0 and zs[0] == 1.0:
        grey = [to_grey(im) for im in (closure.image, motion.search.first)]
        r = overlap_gain(*grey, model.homography(closure.frame, 0))
        if r is not None:
            ratios[(closure.frame, 0)] = r
    g = chain.gains
    pair = np.concatenate([[1.0], g[1:] / np.maximum(g[:-1], 1e-9)])
    return solve_gains(pair, ratios)


def _closing_match(
    closure: Closure | None, motion: MotionStage, chain: Chain, config: BuildConfig, w: int, h: int
) -> tuple[Closure | None, float]:
    """A closing match as the search found it (§3.3), read as a camera rotation when the
    panorama is rectified by rotations, with frames 0 and E at base scale (§5); and the
    exposure factor of frame 0 seen through frame E (1 without gain compensation)."""
    if closure is None:
        return None, 1.0
    if config.mosaic.rectify == "rotations":
        # the match read as a camera rotation (a drifted tilt's keystone removed)
        f_read = chain.focal or motion.first_focal or config.mosaic.assumed_focal(w)
        closure = refine_on_rotation(closure, motion.search.first, f_read, config.motion)
    gain = 1.0
    if config.mosaic.gain_compensation:
        # mean(frame 0) / mean(frame E) over the overlap
        _, _, ratio = residual(prepare(closure.image, config.motion), motion.first, closure.m_e1)
        gain = 1.0 / (ratio * chain.gains[closure.frame])
    if chain.spans:
        zs = chain.zooms
        z_e, z_0 = unzoom_matrix(zs[closure.frame], w, h), unzoom_matrix(zs[0], w, h)
        closure = replace(
            closure,
            m_e1=z_e @ closure.m_e1 @ np.linalg.inv(z_0),
            homography=None
            if closure.homography is None
            else z_e @ closure.homography @ np.linalg.inv(z_0),
        )
    return closure, gain


def _cone(
    chain: Chain,
    closure: Closure | None,
    closure_gain: float,
    focal: float,
    config: MosaicConfig,
    w: int,
    h: int,
) -> MosaicGeometry:
    """The chain accumulated on the cylinder (see to_cylindrical), whose focal length the
    closure measures, and the cone (eq. 21-29): a few rounds settle both (with rectify
    'rotations' the rotation model measures the focal length itself, and the cone only
    draws the conic mosaic: two rounds are plenty there)."""
    rounds = 1 if closure is None else (4 if config.rectify == "cone" else 2)
    for _ in range(rounds):
        cyl = to_cylindrical(chain.to_prev, focal, w, h)
        cyl[0] = np.eye(3)
        closing = None
        if closure is not None:
            closing = replace(closure, m_e1=to_cylindrical(closure.m_e1, focal, w, h))
        cyl_links = [(i, j, to_cylindrical(m, focal, w, h)) for i, j, m, _ in chain.links]
        geo = plan_geometry(
            solve_chain(cyl, cyl_links, w, h),
            cyl,
            chain.gains,
            closing,
            w,
            h,
            config,
            closure_gain,
            focal,
        )
        if abs(geo.focal - focal) < 1e-4 * focal:
            break
        focal = geo.focal
    return geo


@dataclass(frozen=True)
class _RotationProblem:
    """The constraints of the cameras' solve (:func:`build_rotation_model`): the pairs and
    the long links, with where each fit had its information."""

    pairs: np.ndarray
    links: list
    pair_info: tuple | None
    link_info: tuple | None
    pair_ok: np.ndarray
    width: int
    height: int

    def solve(self, closure: Closure | None, focal: float, **kw):
        return build_rotation_model(
            self.pairs,
            self.links,
            None if closure is None else closure.frame,
            None if closure is None else _closing_motion(closure),
            focal,
            self.width,
            self.height,
            self.pair_info,
            self.link_info,
            pair_ok=self.pair_ok,
            **kw,
        )


def _solve_rotations(
    run: _Run,
    motion: MotionStage,
    chain: Chain,
    closure: Closure | None,
    focal: float,
    objects=None,
    reading: FocalReading | None = None,
):
    """The cameras' one solve, then (``remeasure_rounds`` times) the consecutive pairs and
    the long links measured again as rotations from those cameras and the solve once more.
    Returns the problem, the :class:`~dmpano.mosaic.rotations.RotationModel`, the last
    round's exposure ratios ``(i, j) -> mean(frame j) / mean(frame i)`` (see
    :func:`_exposures`; empty without a round) and how far the last round moved the focal
    length (px; 0 without a round).

    An open pan with a ``reading`` of its frames' perspective keeps the reading's focal
    length: the similarities' evidence read it 1-3 % long on synthetic partial pans (the
    reading: within 0.4 %) and several times too short on a real long lens. Without one,
    the focal length is held by a prior centred where the evidence put it (``focal``, the
    start) in every round: re-centred on each round's result, it let a real pan's focal
    length run 4-13 % a round without end (winter.mp4: 1984 -> 1451 px over five rounds)."""
    w, h = run.size
    hold = (
        {"focal_fixed": True} if reading is not None else {"focal_prior": (focal, OPEN_FOCAL_PRIOR)}
    )
    # where each band fit had its information: the rotations undo its keystone (a zoomed
    # pair's band lies in the zoomed frames: read it as a plain similarity)
    zs = chain.zooms
    zoomed = (zs != 1.0) | (np.roll(zs, 1) != 1.0)
    pair_info = stack_band_info(
        [
            m.result.diagnostics.get("band_info") if m.result.ok and not z else None
            for m, z in zip(motion.motions, zoomed, strict=True)
        ],
        w,
        h,
    )
    link_info = stack_band_info([info for *_, info in chain.links], w, h) if chain.links else None
    sim_links = [(i, j, m) for i, j, m, _ in chain.links]
    problem = _RotationProblem(chain.to_prev, sim_links, pair_info, link_info, chain.ok, w, h)
    model = problem.solve(closure, focal, **hold)
    # pairs and links measured again as rotations from the cameras, and solved again: each
    # round removes what the similarities' keystone (then the last solve's error) left
    again_ij = [(i, j) for i, j, _ in sim_links if not (zs[i] != 1.0 or zs[j] != 1.0)]
    again_ij += [(t, t - 1) for t in range(1, len(zs)) if not zoomed[t]]
    ratios: dict = {}  # exposure ratios through the last round's cameras (see _exposures)
    step = 0.0
    mc = run.config.mosaic
    side = max(working_size(w, h, run.config.motion.work_max_side, whole=True))
    again_config = replace(
        run.config.motion,
        direct_band_frac=mc.remeasure_band_frac,
        direct_sigma_frac=mc.remeasure_band_frac / 2.0,
        direct_level=mc.remeasure_level(side),
    )
    for _ in range(mc.remeasure_rounds):
        frames = run.frames_again(motion.motions)
        ratios = {}
        try:
            measured = remeasure_on_rotation(
                frames,
                again_ij,
                model.homography,
                again_config,
                exclude=None if objects is None else objects.mask,
                gains=ratios,
            )
        finally:
            frames.close()
        before = model.focal
        model = problem.solve(closure, model.focal, start=model, link_homographies=measured, **hold)
        step = abs(model.focal - before)
    return problem, model, ratios, step


def _perspective_focal(run: _Run, motion: MotionStage, chain: Chain) -> FocalReading | None:
    """An open pan's focal length read from its frames' perspective
    (:mod:`dmpano.cameras.perspective`) on up to :data:`READING_PAIRS` long links spread
    over the pan (frames a third to two thirds of a frame apart, neither zoomed nor out of
    the panorama), the frames matched at most :data:`MATCH_SIDE` pixels long. None when
    too few links match or the frames show no perspective at all."""
    zs, keep = chain.zooms, chain.keep
    links = [
        (i, j) for i, j, *_ in chain.links if zs[i] == 1.0 and zs[j] == 1.0 and keep[i] and keep[j]
    ]
    if len(links) < MIN_PAIRS:
        return None
    links = [
        links[k]
        for k in np.linspace(0, len(links) - 1, min(READING_PAIRS, len(links))).round().astype(int)
    ]
    need = {p for ij in links for p in ij}
    w, h = run.size
    images, k = _greys_again(run, motion, need, MATCH_SIDE)
    size = (round(w / k), round(h / k))
    features: dict = {}
    matches = [match_pair(images[j], images[i], features, i, j) for i, j in links]
    reading = read_focal([m for m in matches if m is not None], *size)
    if reading is None or k == 1:
        return reading
    s = w / size[0]
    return replace(
        reading,
        focal=reading.focal * s,
        low=reading.low * s,
        high=reading.high * s,
        sigma=reading.sigma * s,
    )


def _frames_at(run: _Run, motion: MotionStage, wanted: set[int]) -> dict[int, np.ndarray]:
    """The frames at positions ``wanted`` decoded again (or from the cache), as read:
    position -> (H, W, 3) uint8, in position order; decoding stops at the last."""
    images: dict[int, np.ndarray] = {}
    last = max(wanted)
    frames = run.frames_again(motion.motions)
    try:
        for pos, frame in enumerate(frames):
            if pos in wanted:
                # a copy: a reader may hand out its buffer again (see _keep_frames)
                images[pos] = getattr(frame, "image", frame).copy()
            if pos >= last:
                break
    finally:
        frames.close()
    return images


def _greys_again(
    run: _Run, motion: MotionStage, wanted: set[int], side: int
) -> tuple[dict[int, np.ndarray], int]:
    """The frames at positions ``wanted`` decoded again, in grey, shrunk by the least whole
    factor ``k`` that brings their longer side to at most ``side`` px (INTER_AREA).
    Returns position -> (H / k, W / k) uint8 image, and ``k``."""
    w, h = run.size
    k = max(1, math.ceil(max(w, h) / side))
    size = (round(w / k), round(h / k))
    images = {}
    for pos, image in _frames_at(run, motion, wanted).items():
        grey = to_grey(image)
        images[pos] = grey if k == 1 else cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    return images, k


def _nearest_frames(
    yaw: np.ndarray, usable: np.ndarray, targets: np.ndarray, within: float = math.inf
) -> list[int]:
    """The usable frames nearest each of ``targets`` (degrees of ``yaw``, (N,)), each once,
    in the targets' order; a target with none within ``within`` degrees gives none."""
    out: list[int] = []
    for target in targets:
        off = np.where(usable, np.abs(yaw - target), np.inf)
        t = int(np.argmin(off))
        if off[t] <= within and np.isfinite(off[t]) and t not in out:
            out.append(t)
    return out


def _upright(
    run: _Run, motion: MotionStage, chain: Chain, model: RotationModel
) -> tuple[RotationModel, VerticalReading | None]:
    """The solved cameras levelled on the scene's vertical lines where enough of them show
    (:mod:`dmpano.cameras.vertical`; ``MosaicConfig.vertical_lines``): the frames nearest
    every :data:`UPRIGHT_STEP_DEG` of the pan (neither zoomed nor out of the panorama) are
    decoded again and their line segments read through the cameras. Returns the model
    (unchanged without a reading) and the reading or None."""
    if not run.config.mosaic.vertical_lines:
        return model, None
    yaw = axes_yaw_deg(model.v)
    usable = (chain.zooms == 1.0) & chain.keep
    targets = np.arange(yaw.min(), yaw.max() + 1e-9, UPRIGHT_STEP_DEG)
    wanted = set(_nearest_frames(yaw, usable, targets))
    if not wanted:
        return model, None
    w = run.size[0]
    images, k = _greys_again(run, motion, wanted, UPRIGHT_SIDE)
    # the reading's rays in the reduced pixels: the focal length scaled with them
    reading = read_vertical(images, model.v, model.focal * round(w / k) / w)
    if reading is None:
        return model, None
    turn = reading.rotation(model.v[0][:, 2])
    log.info(
        "the scene's vertical lines (%d segments in %d frames) tilt the turn's axis by "
        "%.1f° from the optical axes' plane: the panorama is levelled on them",
        reading.segments,
        reading.frames,
        reading.tilt_deg,
    )
    return replace(model, v=np.einsum("ij,njk->nik", turn, model.v)), reading


def _return_by_geometry(
    run: _Run, motion: MotionStage, chain: Chain, model, reading: FocalReading | None
) -> Closure | None:
    """The closing frame looked for where an open pan's cameras (``model``) place it: the
    frames nearest a full turn from frame 0, every :data:`RETURN_STEP_DEG` over the turn's
    uncertainty (that of the focal length the cameras hold: the frames' perspective's
    ``reading``, else :data:`RETURN_UNKNOWN_FOCAL`), matched in full against frame 0; the
    best that passes, or None (the cameras turn less than a full circle, or no frame
    passes). For a return that appearance missed: on a drifting turn of test-sphere.jpg
    (a grid every 45°), frames a grid cell early looked more like frame 0 in thumbnails
    than the true return did, a third of a frame higher and rolled 6.5°."""
    yaw = axes_yaw_deg(model.v)  # the optical axes in the levelled world
    yaw = np.abs(yaw - yaw[0])
    rel = RETURN_UNKNOWN_FOCAL if reading is None else reading.sigma / reading.focal
    half = float(np.clip(2.0 * rel * 360.0, RETURN_STEP_DEG, RETURN_MAX_HALF_DEG))
    if yaw.max() < 360.0 - half:
        return None
    usable = (chain.zooms == 1.0) & chain.keep
    usable[0] = False
    targets = np.arange(360.0 - half, 360.0 + half + 1e-9, RETURN_STEP_DEG)
    wanted = _nearest_frames(yaw, usable, targets, within=RETURN_STEP_DEG)
    if not wanted:
        return None
    best = None
    for pos, image in _frames_at(run, motion, set(wanted)).items():
        found = motion.search.verify(pos, image, [model.focal])
        if found is not None and (best is None or found.residual_sad < best.residual_sad):
            best = found
    if best is not None:
        log.info(
            "frame %d, a turn on by the open pan's cameras (%.0f°), matches frame 0 (of %d "
            "frames looked at there): a closing match the appearance search missed",
            best.frame,
            yaw[best.frame],
            len(wanted),
        )
    return best


def _refuted(
    closure: Closure | None,
    model,
    problem: _RotationProblem,
    focal: float,
    second_opinion: Callable[[], FocalReading | None] | None = None,
) -> bool:
    """Whether the closing match is refuted by the pans' own perspective: the cameras
    solved without it, as an open pan from ``focal`` (the pans' reading, or the cone's),
    give a focal length more than :data:`MAX_CLOSURE_FOCAL_OFF` from the closed turn's
    (a repetitive scene can match frame 0 a grid cell off: the loop it closes is a turn
    of the wrong length), and the focal length the frames' own perspective gives
    (``second_opinion``, read only then: :func:`_perspective_focal`) is that far from it
    too. The open solve reads the similarities, whose keystone lengthens it where
    the texture lies at the frames' sides (a grid on a smooth field: +9 %, synthetic
    sweeps of ``test-sphere.jpg``); the reading fits rotations to feature matches. A loop
    that only the reading would keep must also fit its constraints
    (:data:`MAX_KEPT_CLOSURE_RMS_PX`)."""
    if closure is None:
        return False
    f_open = problem.solve(None, focal).focal
    off = abs(math.log(model.focal / f_open))
    if off <= MAX_CLOSURE_FOCAL_OFF:
        return False
    reading = second_opinion() if second_opinion is not None else None
    if (
        reading is not None
        and not math.isinf(reading.high)
        and abs(math.log(model.focal / reading.focal)) <= MAX_CLOSURE_FOCAL_OFF
        and not model.rms_px > MAX_KEPT_CLOSURE_RMS_PX
    ):
        log.info(
            "the closing match implies a focal length of %.0f px, %.0f %% from the open "
            "solve's %.0f px, but near the %.0f px of the frames' perspective: kept",
            model.focal,
            100 * off,
            f_open,
            reading.focal,
        )
        return False
    log.info(
        "the closing match at frame %d implies a focal length of %.0f px, %.0f %% from the "
        "%.0f px the pans' perspective gives, and its solve fits to %.2f px RMS: taken as "
        "a false match",
        closure.frame,
        model.focal,
        100 * off,
        f_open,
        model.rms_px,
    )
    return True


def _project(
    problem: _RotationProblem,
    model,
    closure: Closure | None,
    focal_source: str,
    step: float,
    reading: FocalReading | None = None,
):
    """The cylinder of the solved cameras; for an open pan, the focal length's source and
    uncertainty said (``step``: how far the last round of measuring again moved it), and
    a pan of more than a turn that never closed capped at 360°. Returns the cylinder, the
    (perhaps re-solved) model, the focal length's source and its uncertainty (px; None
    when a closed turn measured it or a capped span fixed it)."""
    cylinder = plan_cylinder(model, wraps=closure is not None)
    if closure is not None:
        return cylinder, model, focal_source, None
    span = math.degrees(cylinder.width / model.focal)
    if span <= MAX_OPEN_SPAN_DEG:
        if reading is not None:
            # the focal length the frames' perspective gave, held by the solve, with the
            # reading's uncertainty (none for a long lens's short end: a bound, and the
            # span then an upper bound, see span_words)
            return cylinder, model, focal_source, reading.sigma
        # without it, the solve's: its formal error is a pixel or so, the similarities'
        # evidence reads the focal length some 2 % long (synthetic partial pans), and the
        # last round of measuring again moved it by ``step``
        sigma = math.hypot(model.focal_sigma, OPEN_FOCAL_BIAS * model.focal, step)
        return (
            cylinder,
            model,
            f"camera solve of the open pan (start: {focal_source}), ± {sigma:.0f} px",
            sigma,
        )
    # more than a turn that never closed: the evidence for the focal length was wrong (no
    # closing frame matched); the span is capped at a full turn
    focal0 = model.focal
    for _ in range(8):
        model = problem.solve(None, model.focal * span / MAX_OPEN_SPAN_DEG, focal_fixed=True)
        cylinder = plan_cylinder(model, wraps=False)
        span = math.degrees(cylinder.width / model.focal)
        if span <= MAX_OPEN_SPAN_DEG + 1.0:
            break
    return (
        cylinder,
        model,
        f"{focal_source}, lengthened {model.focal / focal0:.2f}x: the pan covers more than a "
        "turn but no frame matched frame 0, so the span is capped at 360°",
        None,
    )


def _held(objects, cameras: Cameras, config) -> Callable[[int], np.ndarray | None]:
    """The pixels of frame t the median background ignores: its objects and, where it
    dropped one, those of the frames within ``config.hold_frames`` carried by the cameras
    (:meth:`~dmpano.dynamic.ObjectsResult.held_mask`; frames in the panorama only: a
    zoomed frame's pixels are at another scale)."""
    geo, keep = cameras.geometry, cameras.keep

    def carry(s: int, t: int) -> np.ndarray | None:
        if not (keep[s] and keep[t]):
            return None
        if geo.rotations is not None:
            return geo.rotations.homography(s, t)
        return np.linalg.inv(geo.to_mosaic[t]) @ geo.to_mosaic[s]

    return lambda t: objects.held_mask(t, carry, config.hold_frames)


def _mosaic(run: _Run, motion: MotionStage, cameras: Cameras, spots: list, objects):
    """Stage 4: the mosaic pass over the frames again (from the cache, the rest decoded
    again), keeping the zoom levels' images; the median ignores the moving objects.
    Returns the conic mosaic, the panorama and the levels' images (position -> BGR)."""
    keep = cameras.keep
    wanted = {lv.pos for spot in spots for lv in spot.levels}
    zoom_images: dict[int, np.ndarray] = {}
    total = run.source.frame_count
    again = run.frames_again(motion.motions)
    # the frames after the last one the pass uses (a second turn) are not read at all
    used = max([int(np.flatnonzero(keep).max()) if keep.any() else 0, *wanted]) + 1
    try:
        mosaic, _, panorama = build_panorama(
            _keep_frames(itertools.islice(again, used), wanted, zoom_images),
            cameras.geometry,
            run.config.mosaic,
            progress=lambda n: run.tick("mosaic", n, total),
            exclude=None if objects is None else _held(objects, cameras, run.config.objects),
        )
    finally:
        again.close()
        if run.own_cache:
            run.cache.clear()  # the last pass over the frames
    run.tick("mosaic", len(motion.motions) - used, total)
    return mosaic, panorama, zoom_images


def _place_levels(
    spots: list, images: dict, geo: MosaicGeometry, config: MotionConfig, w, h, frame_index
):
    """Stage 3b's end (§5): each zoom level measured against the previous one from its
    image, what the images do not confirm left out (said in a warning), and placed in the
    panorama."""
    if spots:
        measure_levels(spots, images, config)
        for line in confirm_levels(spots, images, config, frame_index):
            log.warning("%s", line)
        pano_width = geo.panorama_size[0] if geo.wraps else None
        place_levels(spots, geo.frame_to_panorama, w, h, pano_width)


def _keep_frames(frames, wanted: set[int], store: dict):
    """Pass frames through, keeping the images of positions ``wanted`` in ``store``."""
    for t, frame in enumerate(frames):
        if t in wanted:
            store[t] = getattr(frame, "image", frame).copy()
        yield frame


def _read_again(source, cache: FrameCache, indices: list[int]):
    """The selected frames once more: the cached ones, then the rest decoded again; only
    the input frames ``indices`` (those the first pass read), in order."""

    def reopen(start: int):
        again = open_frames(
            source.path, start=start, stop=source.stop, step=source.step, exclude=source.exclude
        )
        if again.decoded_size != (source.width, source.height):
            again.read_at((source.width, source.height))  # as the first pass read them
        return again

    return _same_frames(cache.replay(reopen, source.start, source.step), indices, source)


def _same_frames(frames, indices: list[int], source):
    """``frames`` reduced to the input frames ``indices``: a pass over the frames sees the
    frames of the first one even when a damaged video decodes differently the second time.

    Raises
    ------
    InputError
        A frame the first pass read cannot be read again.
    """
    want = iter(indices)
    nxt = next(want, None)
    try:
        for frame in frames:
            if nxt is None:
                return
            if frame.index < nxt:  # skipped the first time (undecodable then)
                continue
            if frame.index > nxt:
                break
            yield frame
            nxt = next(want, None)
        if nxt is not None:
            raise InputError(
                f"frame {nxt} of {source.describe()} was read once but cannot be read again "
                "(the file is damaged or changed during the build); re-encode it or pass a "
                "folder of images"
            )
    finally:
        frames.close()  # stops the reader of the frames past the cache


def _track_objects(
    objects, geo: MosaicGeometry, panorama: np.ndarray, config: ObjectsConfig, stands_for
):
    """The objects in panorama coordinates, linked into tracks (``stands_for``: the input
    frames each position stands for, see :func:`~dmpano.dynamic.link_tracks`); the dynamic
    mosaic (Fig. 7c), or None when no track was found."""
    from dmpano.dynamic import dynamic_mosaic, link_tracks, locate

    locate(objects, geo)
    link_tracks(objects, geo, config, stands_for)
    return dynamic_mosaic(panorama, objects, geo, config) if objects.tracks else None


#: a long link's frame may lie this many frame widths of pan beyond its reach
_LINK_SLACK = 0.15


def _long_link(pos, frame, p_t, pan, recent, reach, config: BuildConfig):
    """Register frame ``pos`` to the latest kept frame at least ``reach`` pixels of pan back,
    starting from the chain's prediction; None when there is none (or the refinement fails).
    """
    for j, prep_j, p_j, pan_j in reversed(recent):
        if pos - j < 2:
            continue
        if abs(pan - pan_j) >= reach:
            if abs(pan - pan_j) > reach + _LINK_SLACK * frame.width:
                return None
            info: dict = {}
            m, mad = refine_motion(
                prep_j, frame, np.linalg.inv(p_j) @ p_t, config.motion, info_out=info
            )
            if not np.isfinite(mad) or not np.all(np.isfinite(m)):
                return None
            return (pos, j, m, info)
    return None


#: what a pair that could not be registered lacked, by status, and what helps
_FAILED = {
    "no_overlap": (
        "too little overlap",
        "consecutive frames must overlap by about half a frame or more (stills about a "
        "third of the field of view apart at most) and show the same scene",
    ),
    "low_texture": (
        "too little texture",
        "frames of blank sky, walls or a covered lens cannot be registered",
    ),
}


def _failed_pairs(motions: list, then: str = "") -> str | None:
    """``"N of M pairs could not be registered<then> (counts by reason; an example):
    hint"``, or None when every pair registered."""
    pairs = [(m.index, m.result) for m in motions[1:]]
    failed = [(i, r) for i, r in pairs if not r.ok]
    if not failed:
        return None
    counts: dict[str, int] = {}
    for _, r in failed:
        counts[r.status.value] = counts.get(r.status.value, 0) + 1
    order = sorted(counts, key=lambda k: -counts[k])
    parts = [f"{counts[k]} {_FAILED.get(k, (k, ''))[0]}" for k in order]
    index, first = next((i, r) for i, r in failed if r.status.value == order[0])
    hints = [_FAILED[k][1] for k in order if k in _FAILED]
    return (
        f"{len(failed)} of {len(pairs)} pairs could not be registered{then} "
        f"({', '.join(parts)}; frame {index}: {first.reason or first.status.value})"
        + (f": {'; '.join(hints)}" if hints else "")
    )


def _frames_seen(motions: list) -> int:
    """The input frames behind the registered ones (the frame stride's skipped included)."""
    return len(motions) + sum(len(m.skipped) for m in motions)


def _check_input(motions: list, width: int, height: int = 0, orientation: int = 0) -> None:
    """A blank video, a sequence whose pairs mostly do not register or a static camera is
    an error; a short pan is a partial result (failed pairs among registered ones are
    bridged by the chain, and counted in the summary). ``orientation`` is the rotation a
    video's metadata applied to its frames: a sideways pan it turned into an up-down
    one is said to be so, with the fix, rather than blamed on a still camera."""
    pairs = [m.result for m in motions[1:]]
    if all(r.status.value == "low_texture" for r in pairs):
        raise InputError(
            "every frame is blank or without texture, so nothing can be registered; "
            "check the video (lens cap, exposure) or pass another file"
        )
    tu = [abs(r.theta.tu) for r in pairs if r.ok]
    travel = float(np.sum(tu)) if tu else 0.0
    if travel < 0.25 * width:
        failed = _failed_pairs(motions, ", so the camera's motion is unknown")
        if failed is not None and len(tu) < 0.5 * len(pairs):
            raise InputError(failed)  # not a static camera: an unknown motion
        rise = float(np.sum([abs(r.theta.tv) for r in pairs if r.ok])) if tu else 0.0
        if rise >= 0.25 * height > 0:
            tilted = f"{travel:.0f} px sideways but {rise:.0f} px up or down"
            if orientation in (90, 270):
                raise InputError(
                    f"the frames move {tilted}: the video's metadata rotates them by "
                    f"{orientation}°, which turned a sideways pan into an up-down one; if "
                    "the picture was not filmed upright, remove the rotation (ffmpeg -i IN "
                    "-c copy -metadata:s:v:0 rotate=0 OUT.mp4; from FFmpeg 6 on, ffmpeg "
                    "-display_rotation 0 -i IN -c copy OUT.mp4) and build OUT.mp4"
                )
            raise InputError(
                f"the frames move {tilted}: dmpano builds a panorama from a sideways pan; "
                "rotate the frames so that the camera pans left or right"
            )
        raise InputError(
            f"the camera hardly moves (it pans {travel:.0f} px over {_frames_seen(motions)} "
            "frames, "
            f"a quarter frame width is needed): film a turn around you, panning steadily"
        )


def build(
    input_path: str | Path,
    output: str | Path,
    config: BuildConfig = BuildConfig(),
    *,
    force: bool = False,
    start: int = 0,
    stop: int | None = None,
    step: int = 1,
    progress: Callable[[str, int, int | None], None] | None = None,
    debug_dir: str | Path | None = None,
):
    """Build a DMP bundle from a video, a folder of images or a glob.

    The output is checked before any frame is read: an ``output`` that is, contains or
    lies inside the input is refused, and so is an existing one without ``force``, or
    one that is neither a bundle nor empty. A glob's matches inside an old bundle at
    ``output`` are not frames. The bundle is written atomically (see
    :class:`~dmpano.bundle.BundleWriter`): an error or Ctrl-C midway leaves no ``output``
    and no temporary folder, and an ``output`` being replaced stays as it was.

    Parameters
    ----------
    input_path : str or Path
        A video, a folder of images or a glob (see :func:`dmpano.io.open_frames`).
    output : str or Path
        The bundle folder to create.
    config : BuildConfig
    force : bool
        Replace an existing ``output`` that is a bundle or an empty folder.
    start, stop, step : int
        Frame selection, ``range(start, stop, step)`` of input frame numbers.
    progress : callable(stage, advance, total), optional
        Called by the stages as they advance (see :func:`run_pipeline`).
    debug_dir : str or Path, optional
        Folder for numbered per-stage debug images (see :func:`run_pipeline`).

    Returns
    -------
    dmpano.bundle.Bundle
        The bundle, reopened from disk.
    """
    from dmpano.bundle import Bundle, BundleWriter

    # the output is checked before any work: it must not touch the input, and an existing
    # one is replaced only with force and only when it is a bundle (or empty); a glob's
    # matches inside the output are the old bundle's files, not frames
    from dmpano.bundle.writer import is_bundle_folder

    exclude = output if is_bundle_folder(Path(output)) else None
    source = open_frames(input_path, start=start, stop=stop, step=step, exclude=exclude)
    with contextlib.ExitStack() as stack:
        stack.enter_context(source)
        writer = BundleWriter(output, force=force, protect=source.inputs())
        debug = None if debug_dir is None else make_folder(Path(debug_dir), "--debug")
        stack.enter_context(writer)
        memory = PeakMemory(reset=True)  # per-stage peaks (see PeakMemory)
        # the frames stay cached until the report has read its own (seeking an FFV1 video
        # costs 75 ms a frame here, 16 ms for H.264)
        cache = frame_cache(config)
        result = run_pipeline(source, config, progress, debug_dir=debug, memory=memory, cache=cache)

        def read_frame(index: int) -> np.ndarray:
            cached = cache.image(index)
            return source.read_frame(index).image if cached is None else cached

        try:
            write_result(writer, result, read_frame=read_frame, memory=memory, progress=progress)
        finally:
            cache.clear()
    return Bundle.open(output)


def _write_tiles(writer, result: BuildResult, horizon: float) -> dict:
    """The viewer's tile pyramid of the panorama (§6; see dmpano.multires.tiles)."""
    from dmpano.multires.tiles import write_tiles

    geo = result.geometry
    return write_tiles(
        writer.path, result.panorama, focal_px=geo.focal, horizon_row=horizon, wraps=geo.wraps
    )


def write_result(
    writer,
    result: BuildResult,
    read_frame: Callable | None = None,
    memory: PeakMemory | None = None,
    progress: Callable[[str, int, int | None], None] | None = None,
) -> None:
    """Write the images, the manifest and the report of a build into an open BundleWriter.

    Parameters
    ----------
    read_frame : callable(index) -> ndarray, optional
        Reads an input frame again, for the report's pair images (see
        :func:`write_report_step`); without it the report shows no frames.
    memory : PeakMemory, optional
        Records the peak memory of the write and report steps (as in :func:`run_pipeline`).
    progress : callable(stage, advance, total), optional
        Told when the write and the report steps start (``advance`` 0, ``total`` None).
    """
    from dmpano.bundle import cylinder_to_equirect, write_jpeg_with_xmp

    memory = memory if memory is not None else PeakMemory()
    tell = progress or (lambda stage, n, total: None)
    tell("write", 0, None)
    t_write = time.perf_counter()
    geo = result.geometry
    q = result.config.jpeg_quality
    writer.write_image("panorama.jpg", result.panorama, quality=q)
    writer.write_image("mosaic_conic.jpg", result.mosaic, quality=q)
    horizon = _horizon_row(geo)
    equirect = None
    if geo.wraps:
        img, gpano = cylinder_to_equirect(
            result.panorama, geo.focal, horizon, max_width=result.config.max_texture_px
        )
        write_jpeg_with_xmp(writer.path / "panorama_equirect.jpg", img, gpano, quality=q)
        # its pixels against the panorama's (1 unless max_texture_px shrank it)
        scale = gpano["FullPanoWidthPixels"] / result.panorama.shape[1]
        equirect = {"image": "panorama_equirect.jpg", **gpano, "scale": scale}
        if scale < 1:
            log.info(
                "panorama_equirect.jpg is %d px wide (the panorama's %d shrunk to "
                "max_texture_px); the tiles keep the full resolution",
                gpano["FullPanoWidthPixels"],
                result.panorama.shape[1],
            )
    objects_doc = {"tracks": [], "dynamic_mosaic": None}
    if result.objects is not None:
        from dmpano.dynamic import write_objects

        objects_doc = write_objects(writer, result.objects, result.dynamic_mosaic, q)
    tiles = _write_tiles(writer, result, horizon)
    motion_doc = motion_to_json(result.motions, result.source)
    zoom_spots = _write_zoom_spots(writer, result, horizon)
    # every input frame: those the frame stride skipped get the cameras between (issue 14)
    frames = frames_between(
        _frames_doc(result, motion_doc["frames"]),
        [m.skipped for m in result.motions],
        geo.width,
        geo.height,
    )
    manifest = {
        "format": "dmpano-bundle",
        "version": 1,
        "source": result.source,
        "frames": frames,
        "panorama": _panorama_doc(result, horizon, equirect, tiles),
        "objects": objects_doc,
        "zoom_spots": zoom_spots,
        "hotspots": [],
        "build": {
            "dmpano_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "seconds_per_stage": {**result.seconds, "write": time.perf_counter() - t_write},
            "config": {
                "motion": result.config.motion.to_dict(),
                "mosaic": result.config.mosaic.to_dict(),
                "multires": result.config.multires.to_dict(),
                "objects": result.config.objects.to_dict(),
                "report": result.config.report.to_dict(),
            },
        },
    }
    memory.done("write")
    manifest["build"]["peak_rss_mb_per_stage"] = {**result.peak_mb, **memory.stages}
    writer.write_json("manifest.json", manifest)

    # 6. the build report: its own step, after the bundle is complete (see write_report_step)
    tell("report", 0, None)
    t_report = time.perf_counter()
    if write_report_step(writer.path, result.config.report, read_frame):
        memory.done("report")
        build = manifest["build"]
        build["seconds_per_stage"]["report"] = time.perf_counter() - t_report
        build["peak_rss_mb_per_stage"].update(memory.stages)
        writer.write_json("manifest.json", manifest)


def _frames_doc(result: BuildResult, entries: list[dict]) -> list[dict]:
    """The manifest's frames: each motion entry with where the frame goes (its transform to
    the conic mosaic, its rotation), its exposure factor and whether it entered the
    panorama."""
    geo = result.geometry
    frames = []
    for k, (entry, p) in enumerate(zip(entries, geo.to_mosaic, strict=True)):
        zoom = 1.0 if geo.zoom is None else float(geo.zoom[k])
        if zoom != 1.0:  # a frame of a zoom: placed as its camera at base scale (§5)
            entry["zoom_scale"] = zoom
            p = p @ unzoom_matrix(zoom, geo.width, geo.height)
        entry["to_mosaic"] = [[float(x) for x in row] for row in p]
        if geo.rotations is not None:
            entry["rotation"] = [[float(x) for x in row] for row in geo.rotations.v[k]]
        entry["in_panorama"] = True if result.in_panorama is None else bool(result.in_panorama[k])
        # the factor the mosaic multiplied the frame by (its exposure against the panorama's)
        entry["exposure"] = float(geo.gains[k])
        frames.append(entry)
    return frames


def _panorama_doc(result: BuildResult, horizon: float, equirect: dict | None, tiles: dict):
    """The manifest's ``panorama``: the image, its projection, the focal length and where it
    came from, the conic mosaic, the closing match."""
    geo = result.geometry
    pw, ph = geo.panorama_size
    projection = {"kind": "cone" if geo.cone is not None else "mosaic"}
    if geo.cylinder is not None:
        projection = {
            "kind": "rotations",
            "focal_px": geo.cylinder.focal,
            "horizon_row": geo.cylinder.horizon,
            "yaw0_rad": geo.cylinder.yaw0,
            "wraps": geo.cylinder.wraps,
        }
    closure = geo.closure
    return {
        "image": "panorama.jpg",
        "width": pw,
        "height": ph,
        "wraps": geo.wraps,
        "span_deg": geo.span_deg,
        "focal_px": geo.focal,
        "focal_assumed": not geo.wraps,  # not measured by a closed turn
        "focal_source": geo.extra.get("focal_source", ""),
        "focal_sigma_px": geo.extra.get("focal_sigma_px"),  # None when a closed turn gave it
        "focal_range_px": geo.extra.get("focal_range_px"),
        "level_source": geo.extra.get("level_source", LEVEL_BY_AXES),
        "object_only_px": int(geo.extra.get("object_only_px", 0)),
        "horizon_row": horizon,
        "projection": projection,
        "cone": None if geo.cone is None else geo.cone.to_dict(),
        "mosaic": {
            "image": "mosaic_conic.jpg",
            "width": geo.mosaic_size[0],
            "height": geo.mosaic_size[1],
            "origin": list(geo.mosaic_origin),
        },
        "equirect": equirect,
        "tiles": tiles,
        "closure": {
            "frame": None if closure is None else int(result.motions[closure.frame].index),
            "residual_sad": None if closure is None else closure.residual_sad,
            "residual_before_px": _num(geo.residual_before),
            "residual_after_px": _num(geo.residual_after),
        },
    }


def write_report_step(folder: Path, config: ReportConfig, read_frame: Callable | None) -> bool:
    """Write ``report.html`` into a bundle whose manifest is written; never raises
    (Ctrl-C aside).

    A report is a view of the build, not part of it: when it fails, the error is logged
    (logger ``dmpano.pipeline``, level ERROR: printed on stderr unless logging is set up
    otherwise), a one-paragraph ``report.html`` says what failed, and the bundle is
    written and valid all the same. ``dmpano report BUNDLE`` tries again.

    Returns
    -------
    bool
        Whether the report was written.
    """
    from dmpano.report import REPORT_NAME, write_report

    try:
        write_report(folder, config, read_frame)
        return True
    except Exception as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        log.error(
            "the build report failed (%s: %s); the bundle is complete without it; "
            "run `dmpano report BUNDLE` to try again",
            type(exc).__name__,
            message,
        )
        from html import escape

        from dmpano.io import atomic_write_text

        with contextlib.suppress(Exception):  # the log above already says it all
            atomic_write_text(
                Path(folder) / REPORT_NAME,
                '<!DOCTYPE html><html><head><meta charset="utf-8"><title>dmpano report'
                '</title></head><body><h1>dmpano build report</h1><p id="report-error">'
                f"The report could not be made: {escape(type(exc).__name__)}: "
                f"{escape(message)}. The bundle is complete; run <code>dmpano report"
                "</code> on it to try again.</p></body></html>\n",
            )
        return False


def _write_zoom_spots(writer, result: BuildResult, horizon: float) -> list:
    """The levels' images, ``zoom/<spot>/level_<k>.jpg`` at full resolution, their views
    for the viewer, ``zoom/<spot>/view_<k>.webp`` (see dmpano.multires.view), and the
    manifest's ``zoom_spots`` (§5)."""
    from dmpano.multires.view import PanoramaFrame, render_view

    geo = result.geometry
    pano_w, pano_h = result.panorama.shape[1], result.panorama.shape[0]
    frame = PanoramaFrame(pano_w, pano_h, geo.focal, horizon, geo.wraps)
    q = result.config.jpeg_quality
    images, views = [], []
    for spot in result.zoom_spots:
        names, docs = [], []
        root = spot.levels[0].pos
        to_root = np.eye(3)
        for k, lv in enumerate(spot.levels):
            img = result.zoom_images[lv.pos]
            name = f"zoom/{spot.id}/level_{k}.jpg"
            writer.write_image(name, img, quality=q)
            names.append((name, img.shape[1], img.shape[0]))
            # placed as place_levels places it: through the levels to level 0's frame
            to_root = to_root @ lv.to_parent
            chain = to_root.copy()
            view = render_view(
                img,
                lambda xy, m=chain, r=root: geo.frame_to_panorama(r, apply_homography(m, xy)),
                frame,
                lv.scale * geo.focal,
                result.panorama,
            )
            view_name = f"zoom/{spot.id}/view_{k}.webp"
            writer.write_image(view_name, view.image, quality=q)
            h, w = view.image.shape[:2]
            docs.append({"image": view_name, "width": w, "height": h, **view.to_json()})
        images.append(names)
        views.append(docs)
    index = [m.index for m in result.motions]
    doc = zoom_spots_to_json(result.zoom_spots, index, images)
    for spot_doc, spot_views in zip(doc, views, strict=True):
        for level_doc, view_doc in zip(spot_doc["levels"], spot_views, strict=True):
            level_doc["view"] = view_doc
    return doc


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _horizon_row(geo: MosaicGeometry) -> float:
    """Panorama row of the horizon: the cylinder's when levelled by rotations, else the
    height of frame 0's optical axis (the horizon of a level camera)."""
    if geo.cylinder is not None:
        return float(geo.cylinder.horizon)
    c = np.array([image_centre(geo.width, geo.height)])
    return float(geo.frame_to_panorama(0, c)[0, 1])


def debug_images(result: BuildResult, out: Path) -> None:
    """Numbered per-stage images of the mosaic stage (``--debug``)."""
    out.mkdir(parents=True, exist_ok=True)
    imwrite(out / "10_mosaic_conic.jpg", result.mosaic)
    imwrite(out / "20_panorama.jpg", result.panorama)
