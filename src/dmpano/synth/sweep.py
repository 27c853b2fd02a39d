"""Ground-truth hand-held 360° sweeps rendered from an equirectangular panorama.

:func:`plan_sweep` turns a :class:`SweepConfig` into the exact per-frame camera
(yaw, pitch, roll, focal, gain, ``R``, ``K``, ``to_prev``) and the sprites;
:func:`render_sweep` renders the frames lazily; :func:`write_sweep` writes a sweep
folder atomically::

    out_dir/frames/00000.png ...      lossless frames, H x W x 3 uint8 BGR
    out_dir/masks/00000.png ...       union of sprite masks, 0/255 (only with sprites)
    out_dir/sprite_ids/00000.png ...  0 = background, else the front sprite's id
    out_dir/sweep.mp4                 the same frames as a video
    out_dir/cylinder.png              the true cylindrical panorama (background only)
    out_dir/truth.json                see :mod:`dmpano.synth.truth`

Camera conventions are those of :mod:`dmpano.synth.camera`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import OutputError, check_param
from dmpano.io.atomic import check_apart, check_replaceable
from dmpano.io.names import display_path, utf8_alias
from dmpano.synth.camera import (
    Equirect,
    intrinsics,
    load_panorama,
    relative_homography,
    rotation_matrix,
    supersampled_intrinsics,
)
from dmpano.synth.sprites import SpriteLayer, plan_sprites
from dmpano.synth.truth import Truth, ZoomSegment

#: largest per-frame focal ratio during a zoom ramp
MAX_ZOOM_STEP = 1.15

VIDEO_CODECS = ("ffv1", "mp4v", "none")


def _is_number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


@dataclass(frozen=True)
class SweepConfig:
    """Parameters of a synthetic hand-held sweep (angles in degrees, sizes in pixels).

    Attributes
    ----------
    width, height : int
        Frame size.
    focal_px : float
        Base focal length in pixels.
    fps : float
        Frame rate written into the video and the truth.
    pan_deg, overlap_deg : float
        The camera pans ``pan_deg + overlap_deg`` to the right in total (default 390).
    pan_speed_deg : float
        Mean pan per frame; the frame count follows from it (``ceil(total / speed) + 1``
        pan frames plus the zoom episodes).
    max_pan_deg_per_frame : float
        Hard upper bound of the per-frame pan.
    pan_speed_variation : float
        Relative amplitude of the smooth speed variation (reduced if needed to respect
        ``max_pan_deg_per_frame``).
    tilt_deg, roll_deg : float
        Bounds of the pitch and roll wobble: a sum of 3 sinusoids (periods 40-120
        frames, random phases) plus a small shake, ``|value| <= amplitude``.
    shake_deg : float
        Amplitude of the high-frequency shake inside the wobble (capped at half the
        wobble amplitude).
    base_pitch_deg : float
        Mean pitch (positive up).
    start_yaw_deg : float or None
        Yaw of frame 0; None draws it from ``seed``.
    seed : int
        Seed of every random choice (>= 0).
    noise_sigma : float
        Standard deviation of the Gaussian sensor noise (grey levels), added last.
    exposure_drift : float
        Gain ramps linearly from 1 (first frame) to ``1 + exposure_drift`` (last frame).
    zoom_segments : tuple of (float, float)
        ``(at_fraction, peak_scale)``: at that fraction of the pan the camera stops,
        the focal ramps to ``peak_scale * focal_px`` (cosine ramp of at least
        ``zoom_ramp_frames`` frames, per-frame ratio <= 1.15), holds for
        ``zoom_hold_frames`` frames, ramps back, and the pan resumes.
    zoom_ramp_frames, zoom_hold_frames : int
    n_sprites : int
        Moving sprites (alternately walkers and stars).
    sprite_max_area_frac : float
        Upper bound of a sprite's area as a fraction of the frame.
    supersample : int
        Anti-aliasing factor of the renderer (1 = off).
    """

    width: int = 384
    height: int = 288
    focal_px: float = 384.0
    fps: float = 30.0
    pan_deg: float = 360.0
    overlap_deg: float = 30.0
    pan_speed_deg: float = 1.8
    max_pan_deg_per_frame: float = 2.5
    pan_speed_variation: float = 0.3
    tilt_deg: float = 1.5
    roll_deg: float = 1.5
    shake_deg: float = 0.1
    base_pitch_deg: float = 0.0
    start_yaw_deg: float | None = None
    seed: int = 0
    noise_sigma: float = 2.0
    exposure_drift: float = 0.0
    zoom_segments: tuple[tuple[float, float], ...] = ()
    zoom_ramp_frames: int = 10
    zoom_hold_frames: int = 10
    n_sprites: int = 0
    sprite_max_area_frac: float = 0.10
    supersample: int = 2

    def __post_init__(self) -> None:
        def need_int(name: str, lo: int, hi: int) -> None:
            v = getattr(self, name)
            check_param(
                isinstance(v, int | np.integer) and not isinstance(v, bool) and lo <= v <= hi,
                name,
                f"an integer in [{lo}, {hi}]",
                v,
            )
            object.__setattr__(self, name, int(v))

        def need_num(name: str, lo: float, hi: float, lo_open: bool = False) -> None:
            v = getattr(self, name)
            ok = _is_number(v) and (v > lo if lo_open else v >= lo) and v <= hi
            check_param(ok, name, f"a number in {'(' if lo_open else '['}{lo}, {hi}]", v)
            object.__setattr__(self, name, float(v))

        need_int("width", 16, 8192)
        need_int("height", 16, 8192)
        need_num("focal_px", 1.0, 1e5)
        need_num("fps", 0.0, 1000.0, lo_open=True)
        need_num("pan_deg", 0.0, 1440.0)
        need_num("overlap_deg", 0.0, 360.0)
        check_param(
            self.pan_deg + self.overlap_deg > 0,
            "pan_deg + overlap_deg",
            "a total pan > 0",
            self.pan_deg + self.overlap_deg,
        )
        need_num("max_pan_deg_per_frame", 0.0, 45.0, lo_open=True)
        need_num("pan_speed_deg", 0.0, self.max_pan_deg_per_frame, lo_open=True)
        need_num("pan_speed_variation", 0.0, 0.9)
        need_num("tilt_deg", 0.0, 30.0)
        need_num("roll_deg", 0.0, 30.0)
        need_num("shake_deg", 0.0, 5.0)
        need_num("base_pitch_deg", -45.0, 45.0)
        if self.start_yaw_deg is not None:
            need_num("start_yaw_deg", -360.0, 360.0)
        need_int("seed", 0, 2**63 - 1)
        need_num("noise_sigma", 0.0, 100.0)
        need_num("exposure_drift", -0.9, 5.0)
        need_int("zoom_ramp_frames", 1, 1000)
        need_int("zoom_hold_frames", 1, 10000)
        need_int("n_sprites", 0, 64)
        need_num("sprite_max_area_frac", 0.0, 1.0, lo_open=True)
        need_int("supersample", 1, 4)
        segs = self.zoom_segments
        check_param(
            isinstance(segs, list | tuple),
            "zoom_segments",
            "a sequence of (at_fraction, peak_scale) pairs",
            segs,
        )
        norm = []
        for seg in segs:
            ok = isinstance(seg, list | tuple) and len(seg) == 2 and all(_is_number(v) for v in seg)
            ok = ok and 0.0 <= seg[0] <= 1.0 and 0.25 <= seg[1] <= 8.0 and seg[1] != 1.0
            check_param(
                ok,
                "zoom_segments",
                "pairs (at_fraction in [0, 1], peak_scale in [0.25, 8], != 1)",
                seg,
            )
            norm.append((float(seg[0]), float(seg[1])))
        object.__setattr__(self, "zoom_segments", tuple(norm))

    @property
    def total_pan_deg(self) -> float:
        return self.pan_deg + self.overlap_deg

    def to_dict(self) -> dict:
        """All fields, JSON-ready (``zoom_segments`` as a list of lists)."""
        d = asdict(self)
        d["zoom_segments"] = [list(z) for z in self.zoom_segments]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SweepConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ParameterError`."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        check_param(not unknown, "config", f"only SweepConfig fields {sorted(names)}", unknown)
        d = dict(d)
        if "zoom_segments" in d:
            d["zoom_segments"] = tuple(tuple(z) for z in d["zoom_segments"])
        return cls(**d)


# --------------------------------------------------------------------------- planning


def _smooth(
    rng: np.random.Generator, t: np.ndarray, n: int, pmin: float, pmax: float
) -> np.ndarray:
    """Sum of ``n`` sinusoids with random periods / phases / weights, scaled to max |.| = 1."""
    periods = rng.uniform(pmin, pmax, n)
    phases = rng.uniform(0.0, 2.0 * math.pi, n)
    weights = rng.uniform(0.4, 1.0, n)
    g = np.zeros(len(t))
    for p, ph, w in zip(periods, phases, weights, strict=True):
        g += w * np.sin(2.0 * math.pi * t / p + ph)
    m = np.abs(g).max() if len(g) else 0.0
    return g / m if m > 0 else g


def _wobble(rng: np.random.Generator, n: int, amplitude: float, shake: float) -> np.ndarray:
    """Smooth hand wobble plus shake, bounded by ``amplitude`` (degrees), shape (n,)."""
    t = np.arange(n, dtype=np.float64)
    g = _smooth(rng, t, 3, 40.0, 120.0)
    u = rng.uniform(-1.0, 1.0, n + 2)
    hf = 0.25 * u[:-2] + 0.5 * u[1:-1] + 0.25 * u[2:]
    sh = min(shake, amplitude / 2.0)
    return (amplitude - sh) * g + sh * hf


def _ramp_frames(scale: float, minimum: int) -> int:
    """Frames of a cosine ramp to ``scale`` whose per-frame ratio stays <= MAX_ZOOM_STEP."""
    lk = abs(math.log(scale))
    n = max(1, minimum)
    while lk * math.sin(math.pi / (2 * n)) > math.log(MAX_ZOOM_STEP) * (1 - 1e-9):
        n += 1
    return n


def plan_sweep(config: SweepConfig | None = None, panorama_name: str = "panorama") -> Truth:
    """The exact camera path of a sweep (no rendering).

    Parameters
    ----------
    config : SweepConfig, optional
        Defaults to ``SweepConfig()``.
    panorama_name : str
        Recorded in the truth.

    Returns
    -------
    Truth
        With empty ``sprite_ids_visible`` and no cylinder (those come from rendering).
    """
    cfg = SweepConfig() if config is None else config
    check_param(isinstance(cfg, SweepConfig), "config", "a SweepConfig", type(cfg).__name__)
    seeds = np.random.SeedSequence(cfg.seed).spawn(6)
    r_yaw, r_speed, r_tilt, r_roll, r_sprite, _ = (np.random.default_rng(s) for s in seeds)

    start = float(r_yaw.uniform(-180.0, 180.0))
    if cfg.start_yaw_deg is not None:
        start = float(cfg.start_yaw_deg)

    # ---- pan steps with smoothly varying speed, summing exactly to the total pan
    total = cfg.total_pan_deg
    n_steps = max(1, math.ceil(total / cfg.pan_speed_deg - 1e-9))
    g = _smooth(r_speed, np.arange(n_steps, dtype=np.float64), 2, 60.0, 160.0)
    var = cfg.pan_speed_variation
    while True:
        raw = 1.0 + var * g
        steps = raw * (total / raw.sum())
        if steps.max() <= cfg.max_pan_deg_per_frame + 1e-12 or var < 1e-6:
            break
        var *= 0.8
    if steps.max() > cfg.max_pan_deg_per_frame + 1e-9:  # var ~ 0: uniform steps
        steps = np.full(n_steps, total / n_steps)
    progress = np.concatenate([[0.0], np.cumsum(steps)])

    # ---- timeline: pan frames, with the zoom episodes inserted
    zooms = sorted(cfg.zoom_segments)
    pan_index: list[int] = []
    scale: list[float] = []
    segments: list[ZoomSegment] = []
    zi = 0
    for k in range(n_steps + 1):
        pan_index.append(k)
        scale.append(1.0)
        while zi < len(zooms) and round(zooms[zi][0] * n_steps) == k:
            at, peak = zooms[zi]
            n = _ramp_frames(peak, cfg.zoom_ramp_frames)
            first = len(pan_index) - 1
            lk = math.log(peak)
            ramp = [math.exp(lk * 0.5 * (1.0 - math.cos(math.pi * j / n))) for j in range(n + 1)]
            profile = ramp[1:] + [peak] * (cfg.zoom_hold_frames - 1) + ramp[-2::-1]
            pan_index.extend([k] * len(profile))
            scale.extend(profile)
            segments.append(
                ZoomSegment(
                    at_fraction=at,
                    first=first,
                    last=len(pan_index) - 1,
                    peak_scale=peak,
                    hold=(first + n, first + n + cfg.zoom_hold_frames - 1),
                )
            )
            zi += 1
    n_frames = len(pan_index)
    yaw = start + progress[np.array(pan_index)]
    focal = cfg.focal_px * np.array(scale)
    pitch = cfg.base_pitch_deg + _wobble(r_tilt, n_frames, cfg.tilt_deg, cfg.shake_deg)
    roll = _wobble(r_roll, n_frames, cfg.roll_deg, cfg.shake_deg)
    gain = 1.0 + cfg.exposure_drift * np.arange(n_frames) / max(1, n_frames - 1)

    rot = np.stack(
        [
            rotation_matrix(math.radians(y), math.radians(p), math.radians(r))
            for y, p, r in zip(yaw, pitch, roll, strict=True)
        ]
    )
    kk = np.stack([intrinsics(f, cfg.width, cfg.height) for f in focal])
    to_prev = np.empty((n_frames, 3, 3))
    to_prev[0] = np.eye(3)
    for t in range(1, n_frames):
        to_prev[t] = relative_homography(kk[t], rot[t], kk[t - 1], rot[t - 1])

    # ---- sprites, each crossing the view at its own time of the pan
    sprites = ()
    if cfg.n_sprites:
        pan_frames = np.array([i for i in range(n_frames) if scale[i] == 1.0])
        frac = (np.arange(cfg.n_sprites) + 0.5) / cfg.n_sprites
        meet = pan_frames[np.clip(np.round(frac * (len(pan_frames) - 1)).astype(int), 0, None)]
        half_v = math.degrees(math.atan((cfg.height / 2.0) / focal.max()))
        sprites = tuple(
            plan_sprites(
                cfg.n_sprites,
                r_sprite,
                meet,
                yaw[meet],
                cfg.width,
                cfg.height,
                float(focal.min()),
                float(focal.max()),
                cfg.sprite_max_area_frac,
                max_pitch_deg=half_v - cfg.tilt_deg - 1.0,
                base_pitch_deg=cfg.base_pitch_deg,
            )
        )
    return Truth(
        config=cfg,
        panorama=panorama_name,
        width=cfg.width,
        height=cfg.height,
        fps=float(cfg.fps),
        yaw_deg=yaw,
        pitch_deg=pitch,
        roll_deg=roll,
        focal=focal,
        gain=gain,
        R=rot,
        K=kk,
        to_prev=to_prev,
        zoom_segments=tuple(segments),
        sprites=sprites,
    )


# --------------------------------------------------------------------------- rendering


@dataclass(frozen=True, eq=False)
class SweepFrame:
    """One rendered frame.

    Attributes
    ----------
    index : int
    image : ndarray, shape (H, W, 3), uint8, BGR
        The frame as a camera would deliver it (gain and noise applied).
    mask : ndarray, shape (H, W), uint8 or None
        255 where a sprite covers at least half of the pixel, 0 elsewhere (None
        without sprites).
    ids : ndarray, shape (H, W), uint8 or None
        0 = background, else the id of the front-most sprite (same support as ``mask``).
    sprite_ids_visible : tuple of int
    """

    index: int
    image: np.ndarray
    mask: np.ndarray | None
    ids: np.ndarray | None
    sprite_ids_visible: tuple[int, ...]


class Sweep:
    """A lazily rendered sweep: ``len(sweep)``, ``sweep[t]``, ``for frame in sweep``.

    Frames are rendered on demand (random access is deterministic: frame ``t``'s noise
    depends on ``(seed, t)`` only), so memory does not grow with the sweep length.

    Attributes
    ----------
    config : SweepConfig
    panorama : Equirect
    truth : Truth
        The planned camera path (``sprite_ids_visible`` empty: it is known per frame).
    """

    def __init__(self, panorama: Equirect, config: SweepConfig) -> None:
        self.config = config
        self.panorama = panorama
        self.truth = plan_sweep(config, panorama.name)
        self._sprites = (
            SpriteLayer(list(self.truth.sprites), config.supersample, float(self.truth.focal.max()))
            if self.truth.sprites
            else None
        )

    def __len__(self) -> int:
        return self.truth.n_frames

    def __iter__(self) -> Iterator[SweepFrame]:
        for t in range(len(self)):
            yield self.frame(t)

    def __getitem__(self, t: int) -> SweepFrame:
        return self.frame(t)

    def frame(self, t: int, *, noise: bool = True) -> SweepFrame:
        """Render frame ``t`` (``noise=False`` skips gain and noise, for tests)."""
        check_param(
            isinstance(t, int | np.integer) and 0 <= t < len(self),
            "t",
            f"a frame index in [0, {len(self) - 1}]",
            t,
        )
        t = int(t)
        cfg = self.config
        tr = self.truth
        s = cfg.supersample
        fine, rays = self.panorama.render_fine(tr.R[t], tr.focal[t], cfg.width, cfg.height, s)
        mask = ids = None
        visible: tuple[int, ...] = ()
        if self._sprites is not None:
            ids = np.zeros((cfg.height, cfg.width), np.uint8)
            ks = supersampled_intrinsics(tr.K[t], s)
            self._sprites.composite(fine, rays, ks, tr.R[t], t, ids)
            mask = np.where(ids > 0, 255, 0).astype(np.uint8)
            visible = tuple(int(i) for i in np.unique(ids) if i > 0)
        if s > 1:
            img = cv2.resize(fine, (cfg.width, cfg.height), interpolation=cv2.INTER_AREA)
        else:
            img = fine
        if noise and (cfg.noise_sigma > 0 or tr.gain[t] != 1.0):
            f = img.astype(np.float32)
            if tr.gain[t] != 1.0:
                f *= np.float32(tr.gain[t])
            if cfg.noise_sigma > 0:
                rng = np.random.default_rng([cfg.seed, 0x5EED, t])
                f += rng.standard_normal(f.shape, dtype=np.float32) * np.float32(cfg.noise_sigma)
            img = np.clip(np.rint(f), 0, 255).astype(np.uint8)
        return SweepFrame(index=t, image=img, mask=mask, ids=ids, sprite_ids_visible=visible)


def render_sweep(
    panorama_path: str | Path | Equirect | np.ndarray, config: SweepConfig | None = None
) -> Sweep:
    """A lazily rendered sweep of ``panorama_path`` (a path, an Equirect or an image).

    Raises
    ------
    InputError
        The panorama cannot be read.
    ParameterError
        Bad ``config``.
    """
    cfg = SweepConfig() if config is None else config
    check_param(isinstance(cfg, SweepConfig), "config", "a SweepConfig", type(cfg).__name__)
    return Sweep(load_panorama(panorama_path), cfg)


# --------------------------------------------------------------------------- writing


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB of two uint8 images (inf when identical)."""
    d = a.astype(np.float64) - b.astype(np.float64)
    mse = float(np.mean(d * d))
    return math.inf if mse == 0.0 else 10.0 * math.log10(255.0**2 / mse)


def _imwrite(path: Path, image: np.ndarray) -> None:
    # encoded in memory: cv2.imwrite crashes on a folder name that is not UTF-8
    ok, buf = cv2.imencode(path.suffix, image)
    try:
        if not ok:
            raise OSError("the encoder refused the image")
        buf.tofile(path)
    except OSError as exc:
        raise OutputError(f"could not write {display_path(path)!r}: {exc}") from exc


def _open_video(path: Path, codec: str, fps: float, size: tuple[int, int]) -> cv2.VideoWriter:
    fourcc = {"mp4v": "mp4v", "ffv1": "FFV1"}[codec]
    with utf8_alias(path) as name:  # the link may go once the file is open
        w = cv2.VideoWriter(str(name), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), fps, size)
    if not w.isOpened():
        raise OutputError(f"OpenCV cannot write {codec!r} video to {display_path(path)!r}")
    return w


def video_psnr(video: str | Path, frames_dir: str | Path) -> tuple[int, float, float]:
    """Read a video back and compare it with the PNG frames it was made from.

    Returns
    -------
    (n_frames_read, mean_psnr_db, min_psnr_db)
        The mean of per-frame PSNRs (a lossless frame counts as 99 dB in the mean).
    """
    with utf8_alias(video) as name:  # the link may go once the file is open
        cap = cv2.VideoCapture(str(name), cv2.CAP_FFMPEG)
    vals = []
    try:
        while True:
            ok, im = cap.read()
            if not ok:
                break
            png = Path(frames_dir) / f"{len(vals):05d}.png"
            ref = None
            if png.is_file():
                ref = cv2.imdecode(np.fromfile(png, np.uint8), cv2.IMREAD_COLOR)
            if ref is None or ref.shape != im.shape:
                vals.append(0.0)
                continue
            vals.append(min(99.0, psnr(ref, im)))
    finally:
        cap.release()
    if not vals:
        return 0, 0.0, 0.0
    return len(vals), float(np.mean(vals)), float(np.min(vals))


def _is_sweep_folder(folder: Path) -> bool:
    """Whether ``folder`` was written by :func:`write_sweep` (it holds ``truth.json``)."""
    return (Path(folder) / "truth.json").is_file()


def check_sweep_output(
    panorama_path: str | Path | Equirect | np.ndarray, out_dir: str | Path, force: bool
) -> Path:
    """Raise :class:`~dmpano.errors.OutputError` unless :func:`write_sweep` may write
    ``out_dir``: it may not be, contain or lie inside ``panorama_path`` (a file), and an
    existing one is replaced only with ``force`` and only when it is a sweep folder
    (``truth.json`` inside) or empty. Returns ``out_dir`` as a Path."""
    out = Path(out_dir)
    if isinstance(panorama_path, str | Path):  # the panorama read must survive the write
        check_apart(out, [panorama_path])
    check_replaceable(out, force, _is_sweep_folder, "a sweep folder (with truth.json)")
    return out


def write_sweep(
    panorama_path: str | Path | Equirect | np.ndarray,
    out_dir: str | Path,
    config: SweepConfig | None = None,
    *,
    force: bool = False,
    video: str = "ffv1",
    verify_video: bool = True,
    cylinder: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> Truth:
    """Render a sweep and write it to ``out_dir`` atomically.

    Everything is written into a hidden temporary folder next to ``out_dir``, which is
    renamed to ``out_dir`` only when complete; an interrupted run leaves no partial
    ``out_dir``. Frames stream to disk one at a time.

    Parameters
    ----------
    panorama_path : str, Path, Equirect or ndarray
    out_dir : str or Path
    config : SweepConfig, optional
    force : bool
        Replace an existing ``out_dir`` that is a sweep folder (``truth.json`` inside) or
        empty; any other folder is refused, and so is an ``out_dir`` that is, contains or
        lies inside ``panorama_path``.
    video : {"ffv1", "mp4v", "none"}
        Codec of ``sweep.mp4``. ``"ffv1"`` (default): lossless FFV1 in the MP4
        container, read back bit-exact by OpenCV/FFmpeg (about the size of the PNGs;
        not every desktop player plays it). ``"mp4v"``: MPEG-4 part 2, lossy, about
        34 dB on these textured, noisy frames (OpenCV's FFmpeg writer pins the
        quantiser at ``qmin = 3`` and converts to 4:2:0, which alone caps PSNR near
        39 dB); ~15x smaller. ``"none"``: no video.
    verify_video : bool
        Read the video back and record its frame count and PSNR against the PNGs
        (``psnr_db`` is the mean over frames, a bit-exact frame counting as 99 dB;
        ``lossless`` tells whether every frame came back bit-exact).
    cylinder : bool
        Also render ``cylinder.png``.
    progress : callable(done, total), optional
        Called after each frame (``total`` counts frames plus one step for the cylinder).

    Returns
    -------
    Truth
        As loaded back from ``out_dir`` (``root`` set).

    Raises
    ------
    OutputError
        ``out_dir`` exists (without ``force``) or cannot be written.
    """
    from dmpano.synth.cylinder import cylinder_geometry, render_cylinder
    from dmpano.synth.truth import load_truth

    check_param(video in VIDEO_CODECS, "video", f"one of {VIDEO_CODECS}", video)
    out = check_sweep_output(panorama_path, out_dir, force)
    parent = out.parent if str(out.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {str(parent)!r}: {exc.strerror or exc}") from exc

    sweep = render_sweep(panorama_path, config)
    cfg = sweep.config
    n = len(sweep)
    total_steps = n + (1 if cylinder else 0)
    tmp = parent / f".{out.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        (tmp / "frames").mkdir(parents=True)
        has_sprites = bool(sweep.truth.sprites)
        if has_sprites:
            (tmp / "masks").mkdir()
            (tmp / "sprite_ids").mkdir()
        writer = None
        if video != "none":
            writer = _open_video(tmp / "sweep.mp4", video, cfg.fps, (cfg.width, cfg.height))
        visible = []
        try:
            for fr in sweep:
                _imwrite(tmp / "frames" / f"{fr.index:05d}.png", fr.image)
                if has_sprites:
                    _imwrite(tmp / "masks" / f"{fr.index:05d}.png", fr.mask)
                    _imwrite(tmp / "sprite_ids" / f"{fr.index:05d}.png", fr.ids)
                if writer is not None:
                    writer.write(fr.image)
                visible.append(fr.sprite_ids_visible)
                if progress is not None:
                    progress(fr.index + 1, total_steps)
        finally:
            if writer is not None:
                writer.release()
        video_info = None
        if video != "none":
            video_info = {"file": "sweep.mp4", "fourcc": "FFV1" if video == "ffv1" else "mp4v"}
            if verify_video:
                nread, mean_db, min_db = video_psnr(tmp / "sweep.mp4", tmp / "frames")
                video_info.update(
                    {
                        "frames": nread,
                        "psnr_db": round(mean_db, 3),
                        "min_psnr_db": round(min_db, 3),
                        "lossless": bool(nread == n and min_db >= 99.0),
                    }
                )
        geom = None
        if cylinder:
            geom = cylinder_geometry(sweep.truth)
            cyl = render_cylinder(
                sweep.panorama,
                geom.focal_px,
                geom.height,
                horizon_row=geom.horizon_row,
                width=geom.width,
                yaw0_deg=geom.yaw0_deg,
                supersample=cfg.supersample,
            )
            _imwrite(tmp / "cylinder.png", cyl)
            geom = type(geom)(**{**asdict(geom), "image": "cylinder.png"})
            if progress is not None:
                progress(total_steps, total_steps)
        truth = Truth(
            **{
                **{f.name: getattr(sweep.truth, f.name) for f in fields(Truth)},
                "sprite_ids_visible": tuple(visible),
                "cylinder": geom,
                "video": video_info,
            }
        )
        (tmp / "truth.json").write_text(
            json.dumps(truth.to_json_dict(), indent=1) + "\n", encoding="utf-8"
        )
        check_replaceable(out, force, _is_sweep_folder, "a sweep folder (with truth.json)")
        if out.exists():
            trash = parent / f".{out.name}.old-{os.getpid()}-{uuid.uuid4().hex[:8]}"
            out.rename(trash)
            tmp.rename(out)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            tmp.rename(out)
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"cannot write sweep to {str(out)!r}: {exc.strerror or exc}") from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return load_truth(out)


__all__ = [
    "MAX_ZOOM_STEP",
    "Sweep",
    "SweepConfig",
    "SweepFrame",
    "plan_sweep",
    "psnr",
    "render_sweep",
    "video_psnr",
    "write_sweep",
]
