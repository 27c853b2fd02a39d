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

import contextlib
import json
import math
import os
import re
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import OutputError, ParameterError, check_param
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
from dmpano.synth.textures import TEXTURE_KINDS, animate, cut, texture_box
from dmpano.synth.truth import Truth, ZoomSegment

#: largest per-frame focal ratio during a zoom ramp
MAX_ZOOM_STEP = 1.15

VIDEO_CODECS = ("ffv1", "mp4v", "h264", "none")

#: the ffmpeg executable that writes H.264 (looked up on PATH when not absolute)
FFMPEG = "ffmpeg"

#: x264's constant rate factor when no bit-rate is given (ffmpeg's own default)
H264_CRF = 23

#: ``SweepConfig.wobble`` choices
WOBBLES = ("bounded", "drift")

#: Gaussian smoothing (frames) of the drift's angular velocity and of the step variation
DRIFT_SMOOTH_FRAMES = 12.0
STEP_SMOOTH_FRAMES = 10.0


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
        The camera pans ``pan_deg + overlap_deg`` in total (default 390), to the right
        unless ``pan_direction`` is -1.
    pan_speed_deg : float
        Mean pan per frame; the frame count follows from it (``ceil(total / speed) + 1``
        pan frames plus the zoom episodes).
    max_pan_deg_per_frame : float
        Hard upper bound of the per-frame pan.
    pan_speed_variation : float
        Relative amplitude of the smooth speed variation (reduced if needed to respect
        ``max_pan_deg_per_frame``); unused with a step range.
    tilt_deg, roll_deg : float
        ``wobble="bounded"``: bounds of the pitch and roll wobble, a sum of 3 sinusoids
        (periods 40-120 frames, random phases) plus a small shake,
        ``|value| <= amplitude``. ``wobble="drift"``: the peak-to-peak range
        (``max - min``) of the random walk, hit exactly.
    shake_deg : float
        Amplitude of the high-frequency shake inside the wobble (capped at half the
        wobble amplitude, a quarter of the range in drift mode).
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
    sprite_speed_deg : float or None
        Azimuthal speed of every sprite (degrees per frame, alternately rightwards and
        leftwards); None (default) draws each one's in 0.2-0.6.
    supersample : int
        Anti-aliasing factor of the renderer (1 = off).
    pan_direction : {1, -1}
        1 pans right (yaw grows), -1 pans left (yaw decreases).
    pan_step_min_deg, pan_step_max_deg : float or None
        Both None (default): the smooth ``pan_speed_variation``. Both set: the per-frame
        pan steps follow smoothed noise mapped onto ``[min, max]`` (both ends reached
        exactly, mean ``total / ceil(total / pan_speed_deg)``); requires
        ``min <= pan_speed_deg <= max <= max_pan_deg_per_frame``.
    wobble : {"bounded", "drift"}
        ``"bounded"`` (default): the sinusoidal wobble above. ``"drift"``: tilt and roll
        are random walks (integrated Gaussian-smoothed noise, plus the shake), not pulled
        back to their start, rescaled so that their ranges are ``tilt_deg`` and
        ``roll_deg``; the pitch's mid-range is ``base_pitch_deg``, the roll's 0.
    tilt_return_deg, roll_return_deg : float or None
        Drift only: the walk's value at the closing frame (the first frame a full turn
        from frame 0, or the last frame of a shorter pan) minus its value at frame 0,
        exactly (a random walk bridged to that end point). None: whatever the walk gives.
    scene_change : tuple (lon_deg, lat_deg, width_deg, height_deg, from_frame) or None
        A change of the scene (for ``dmpano watch``): from frame ``from_frame`` on, a box
        of that angular size centred on that longitude / latitude of the panorama shows
        a new object (a textured, brightly coloured panel, drawn by :func:`changed_panorama`)
        and stays there. None (default): the scene does not change.
    dynamic_textures : tuple of (kind, lon_deg, lat_deg, width_deg, height_deg)
        Boxes of the panorama whose texture moves from frame to frame though nothing in
        them is an object: ``kind`` ``"water"`` (travelling ripples, glints) or
        ``"foliage"`` (leaves swaying and flickering), see :mod:`dmpano.synth.textures`.
        They are background: no mask marks them. Default: none.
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
    sprite_speed_deg: float | None = None
    supersample: int = 2
    pan_direction: int = 1
    pan_step_min_deg: float | None = None
    pan_step_max_deg: float | None = None
    wobble: str = "bounded"
    tilt_return_deg: float | None = None
    roll_return_deg: float | None = None
    scene_change: tuple[float, float, float, float, int] | None = None
    dynamic_textures: tuple[tuple[str, float, float, float, float], ...] = ()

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
        if self.sprite_speed_deg is not None:
            need_num("sprite_speed_deg", 0.0, 5.0)
        need_int("supersample", 1, 4)
        check_param(
            isinstance(self.pan_direction, int | np.integer)
            and not isinstance(self.pan_direction, bool)
            and self.pan_direction in (1, -1),
            "pan_direction",
            "1 (right) or -1 (left)",
            self.pan_direction,
        )
        object.__setattr__(self, "pan_direction", int(self.pan_direction))
        lo_step, hi_step = self.pan_step_min_deg, self.pan_step_max_deg
        check_param(
            (lo_step is None) == (hi_step is None),
            "pan_step_min_deg, pan_step_max_deg",
            "both None or both set",
            (lo_step, hi_step),
        )
        if lo_step is not None:
            need_num("pan_step_min_deg", 0.0, self.pan_speed_deg, lo_open=True)
            need_num("pan_step_max_deg", self.pan_speed_deg, self.max_pan_deg_per_frame)
            check_param(
                self.pan_step_max_deg > self.pan_step_min_deg,
                "pan_step_max_deg",
                f"a number > pan_step_min_deg = {self.pan_step_min_deg}",
                self.pan_step_max_deg,
            )
        check_param(self.wobble in WOBBLES, "wobble", f"one of {WOBBLES}", self.wobble)
        for name, rng_name in (("tilt_return_deg", "tilt_deg"), ("roll_return_deg", "roll_deg")):
            if getattr(self, name) is None:
                continue
            check_param(
                self.wobble == "drift", name, 'None unless wobble="drift"', getattr(self, name)
            )
            lim = getattr(self, rng_name)
            need_num(name, -lim, lim)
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
        ch = self.scene_change
        if ch is not None:
            ok = isinstance(ch, list | tuple) and len(ch) == 5 and all(_is_number(v) for v in ch)
            ok = ok and -90 < ch[1] < 90 and 0 < ch[2] <= 90 and 0 < ch[3] <= 60 and ch[4] >= 0
            check_param(
                ok,
                "scene_change",
                "(lon_deg, lat_deg in (-90, 90), width_deg in (0, 90], height_deg in (0, 60], "
                "from_frame >= 0)",
                ch,
            )
            object.__setattr__(self, "scene_change", (*(float(v) for v in ch[:4]), int(ch[4])))
        boxes = []
        given = self.dynamic_textures
        for tex in given if isinstance(given, list | tuple) else [given]:
            ok = isinstance(tex, list | tuple) and len(tex) == 5 and tex[0] in TEXTURE_KINDS
            ok = ok and all(_is_number(v) for v in tex[1:])
            ok = ok and -90 < tex[2] < 90 and 0 < tex[3] <= 180 and 0 < tex[4] <= 90
            check_param(
                ok,
                "dynamic_textures",
                f"(kind in {TEXTURE_KINDS}, lon_deg, lat_deg in (-90, 90), "
                "width_deg in (0, 180], height_deg in (0, 90]) boxes",
                tex,
            )
            boxes.append((str(tex[0]), *(float(v) for v in tex[1:])))
        object.__setattr__(self, "dynamic_textures", tuple(boxes))

    @property
    def total_pan_deg(self) -> float:
        return self.pan_deg + self.overlap_deg

    def to_dict(self) -> dict:
        """All fields, JSON-ready (``zoom_segments`` as a list of lists)."""
        d = asdict(self)
        d["zoom_segments"] = [list(z) for z in self.zoom_segments]
        d["scene_change"] = None if self.scene_change is None else list(self.scene_change)
        d["dynamic_textures"] = [list(b) for b in self.dynamic_textures]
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
        if d.get("scene_change") is not None:
            d["scene_change"] = tuple(d["scene_change"])
        if "dynamic_textures" in d:
            d["dynamic_textures"] = tuple(tuple(b) for b in d["dynamic_textures"])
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


def _smooth_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """White noise smoothed by a Gaussian of ``sigma`` frames, shape (n,), unit-free.

    The noise is drawn with a margin of ``4 sigma`` on each side, so that the ends are
    smoothed like the middle.
    """
    half = max(1, math.ceil(4.0 * sigma))
    x = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= kernel.sum()
    return np.convolve(rng.standard_normal(n + 2 * half), kernel, mode="valid")


def _drift(
    rng: np.random.Generator,
    n: int,
    span: float,
    shake: float,
    close: int,
    end: float | None,
    name: str,
) -> np.ndarray:
    """A hand-held drift of peak-to-peak range ``span`` (degrees), shape (n,), mid-range 0.

    ``a * Y + end * t / close + S``: ``Y`` integrates smoothed noise (a random walk with
    smooth velocity), ``S`` is the shake; with ``end`` given, both are bridged to 0 at
    frames 0 and ``close`` so that the value at ``close`` minus the value at 0 is ``end``
    exactly. ``a >= 0`` is the largest scale whose range is ``span`` (the range is convex
    in ``a``; bisection). Raises :class:`ParameterError` naming ``name`` when ``span`` is
    smaller than the range without walk (the trend and the shake alone).
    """
    if n < 2 or span == 0.0:
        return np.zeros(n)
    v = _smooth_noise(rng, n, DRIFT_SMOOTH_FRAMES)
    walk = np.concatenate([[0.0], np.cumsum(v[1:])])
    u = rng.uniform(-1.0, 1.0, n + 2)
    sh = min(shake, span / 4.0) * (0.25 * u[:-2] + 0.5 * u[1:-1] + 0.25 * u[2:])
    t = np.arange(n, dtype=np.float64)
    if end is None:
        trend = np.zeros(n)
    else:
        frac = t / close
        walk = walk - frac * walk[close]
        sh = sh - sh[0] - frac * (sh[close] - sh[0])
        trend = end * frac
    base = trend + sh
    if np.ptp(base) > span + 1e-9:
        raise ParameterError(
            f"{name}: expected a drift range >= {np.ptp(base):.3f} (the return offset over "
            f"the sweep plus the shake), got {span!r}"
        )
    lo, hi = 0.0, 1.0
    while np.ptp(base + hi * walk) <= span:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.ptp(base + mid * walk) <= span:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    out = base + lo * walk
    return out - 0.5 * (out.max() + out.min())


def _step_range(rng: np.random.Generator, n: int, total: float, lo: float, hi: float) -> np.ndarray:
    """``n`` pan steps in ``[lo, hi]``, both ends reached, summing to ``total``.

    Smoothed noise ``u`` normalised to [0, 1] is mapped to ``lo + (hi - lo) u^p``, with
    the power ``p`` found by bisection so that the steps' mean is ``total / n``.
    """
    mean = total / n
    target = (mean - lo) / (hi - lo)
    g = _smooth_noise(rng, n, STEP_SMOOTH_FRAMES)
    feasible = n >= 3 and 1.0 / n < target < (n - 1.0) / n
    check_param(
        feasible,
        "pan_speed_deg",
        f"a mean step total / ceil(total / pan_speed_deg) strictly inside the step range "
        f"[{lo}, {hi}] (with at least 3 steps)",
        mean,
    )
    u = (g - g.min()) / np.ptp(g)
    a, b = -12.0, 12.0  # log p
    for _ in range(200):
        m = 0.5 * (a + b)
        if np.mean(u ** math.exp(m)) > target:
            a = m
        else:
            b = m
        if b - a < 1e-13:
            break
    w = u ** math.exp(0.5 * (a + b))
    # remove the bisection's last ~1e-13 of the mean, keeping the ends in place
    w = w * (target * n / w.sum())
    return lo + (hi - lo) * w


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
    if cfg.pan_step_min_deg is not None:
        steps = _step_range(r_speed, n_steps, total, cfg.pan_step_min_deg, cfg.pan_step_max_deg)
    else:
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
    swept = progress[np.array(pan_index)]
    yaw = start + swept if cfg.pan_direction == 1 else start - swept
    focal = cfg.focal_px * np.array(scale)
    if cfg.wobble == "drift":
        full = np.flatnonzero(swept >= 360.0 - 1e-9)
        close = int(full[0]) if len(full) else n_frames - 1
        pitch = cfg.base_pitch_deg + _drift(
            r_tilt, n_frames, cfg.tilt_deg, cfg.shake_deg, close, cfg.tilt_return_deg, "tilt_deg"
        )
        roll = _drift(
            r_roll, n_frames, cfg.roll_deg, cfg.shake_deg, close, cfg.roll_return_deg, "roll_deg"
        )
        pitch_bound = cfg.tilt_deg / 2.0
    else:
        pitch = cfg.base_pitch_deg + _wobble(r_tilt, n_frames, cfg.tilt_deg, cfg.shake_deg)
        roll = _wobble(r_roll, n_frames, cfg.roll_deg, cfg.shake_deg)
        pitch_bound = cfg.tilt_deg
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
                max_pitch_deg=half_v - pitch_bound - 1.0,
                base_pitch_deg=cfg.base_pitch_deg,
                speed_deg=cfg.sprite_speed_deg,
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


#: the shared panoramas the hard family cycles through (``../shared/data/panoramas``)
HARD_PANORAMAS = ("examplepano.jpg", "puydesancy.jpg", "test-sphere.jpg")


def hard_family(n: int = 24, seed0: int = 1000) -> list[SweepConfig]:
    """Seeded drifting hand-held 360° sweeps: the hard turn real users film.

    Sweep ``i`` (seed ``seed0 + i``) is 384 x 288 at focal 384 px, 246 frames of a
    360-370° pan (``overlap_deg`` 0-10°; 245 steps, mean about 1.5°/frame, each step
    0.5-4.5°), panning right for even ``i`` and left for odd ``i``, with a drifting
    tilt over a 14-15° range that returns 12-13.6° higher or lower after the full turn,
    and a drifting roll over an 8-9° range that returns 4-7.8° against frame 0 (the sign
    of each drawn from the seed). Noise, shake and the rest keep the defaults. Render
    sweep ``i`` from ``HARD_PANORAMAS[i % 3]`` to spread the family over the three
    shared panoramas.

    Parameters
    ----------
    n : int
        Number of sweeps (1-1000).
    seed0 : int
        Seed of the first sweep (>= 0).

    Returns
    -------
    list of SweepConfig
        Deterministic from ``(n, seed0)``; sweep ``i`` does not depend on ``n``.
    """
    check_param(
        isinstance(n, int | np.integer) and not isinstance(n, bool) and 1 <= n <= 1000,
        "n",
        "an integer in [1, 1000]",
        n,
    )
    check_param(
        isinstance(seed0, int | np.integer) and not isinstance(seed0, bool) and seed0 >= 0,
        "seed0",
        "an integer >= 0",
        seed0,
    )
    out = []
    for i in range(int(n)):
        seed = int(seed0) + i
        rng = np.random.default_rng([seed, 0x4A2D])
        overlap = float(rng.uniform(0.0, 10.0))
        tilt = float(rng.uniform(14.0, 15.0))
        roll = float(rng.uniform(8.0, 9.0))
        # the trend of the return continues over the overlap: keep ~1° of range for the walk
        tilt_back = float(rng.uniform(12.0, min(14.0, (tilt - 1.0) / 1.03)))
        roll_back = float(rng.uniform(4.0, min(8.0, (roll - 1.0) / 1.03)))
        signs = rng.choice([-1.0, 1.0], size=2)
        total = 360.0 + overlap
        out.append(
            SweepConfig(
                width=384,
                height=288,
                focal_px=384.0,
                pan_deg=360.0,
                overlap_deg=overlap,
                pan_speed_deg=total / 245.0 * (1.0 + 1e-9),  # 245 steps, 246 frames
                max_pan_deg_per_frame=4.5,
                pan_step_min_deg=0.5,
                pan_step_max_deg=4.5,
                pan_direction=1 if i % 2 == 0 else -1,
                wobble="drift",
                tilt_deg=tilt,
                roll_deg=roll,
                tilt_return_deg=float(signs[0]) * tilt_back,
                roll_return_deg=float(signs[1]) * roll_back,
                seed=seed,
            )
        )
    return out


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
        self._changed = (
            None
            if config.scene_change is None
            else Equirect(changed_panorama(panorama, config.scene_change), panorama.name)
        )
        # the boxes of the dynamic textures, their still pixels (of each scene), and the
        # scenes' copies that each frame's look is pasted into
        self._textures = []
        self._live: dict[int, Equirect] = {}
        if config.dynamic_textures:
            w, h = panorama.width, panorama.height
            for tex in config.dynamic_textures:
                box = texture_box(w, h, tex)
                stills = [cut(sc.image, box) for sc in (panorama, self._changed) if sc is not None]
                self._textures.append((tex[0], box, stills))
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
        scene = self.panorama
        which = 0
        if self._changed is not None and t >= cfg.scene_change[4]:
            scene, which = self._changed, 1
        if self._textures:
            if which not in self._live:
                self._live[which] = Equirect(scene.image.copy(), scene.name)
            scene = self._live[which]
            for kind, (x0, y0, _, _), stills in self._textures:
                scene.paste(x0, y0, animate(kind, stills[which], t, cfg.fps, cfg.seed))
        fine, rays = scene.render_fine(tr.R[t], tr.focal[t], cfg.width, cfg.height, s)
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


def change_box(panorama: Equirect, change: tuple) -> tuple[int, int, int, int]:
    """The equirect pixel box ``(x0, y0, x1, y1)`` (inclusive; x may wrap past the right
    edge) of a :attr:`SweepConfig.scene_change`."""
    lon, lat, wd, hd = change[:4]
    w, h = panorama.width, panorama.height
    cx = (lon / 360.0 + 0.5) * w - 0.5
    cy = (0.5 - lat / 180.0) * h - 0.5
    hw, hh = wd / 360.0 * w / 2, hd / 180.0 * h / 2
    return round(cx - hw), round(cy - hh), round(cx + hw), round(cy + hh)


def changed_panorama(panorama: Equirect, change: tuple) -> np.ndarray:
    """The panorama's image with the object of a :attr:`SweepConfig.scene_change` drawn
    in: a panel of bold colour stripes and a noise texture (something a change detector
    must see and a registration can lock onto), (Hp, Wp, 3) uint8."""
    img = panorama.image.copy()
    x0, y0, x1, y1 = change_box(panorama, change)
    bw, bh = x1 - x0 + 1, y1 - y0 + 1
    rng = np.random.default_rng(int(change[4]) + 17)
    yy, xx = np.mgrid[0:bh, 0:bw]
    stripes = ((xx * 6 // max(bw, 1)) + (yy * 3 // max(bh, 1))) % 3
    colours = np.array([[40, 40, 220], [40, 200, 240], [220, 120, 30]], np.float32)
    panel = colours[stripes] + rng.normal(0, 18, (bh, bw, 1)).astype(np.float32)
    panel = cv2.GaussianBlur(panel, (0, 0), 1.0)
    cols = np.arange(x0, x1 + 1) % panorama.width
    rows = np.clip(np.arange(y0, y1 + 1), 0, panorama.height - 1)
    img[np.ix_(rows, cols)] = np.clip(panel, 0, 255).astype(np.uint8)
    return img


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


def parse_bitrate(text: str | int | float) -> int:
    """Bits per second of a bit-rate such as ``"3.5M"``, ``"800k"`` or ``2500000``.

    Raises
    ------
    ParameterError
        Not a positive rate, or outside 10 kbit/s - 1 Gbit/s.
    """
    m = None
    if isinstance(text, str):
        m = re.fullmatch(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([kKmM]?)\s*", text)
    if _is_number(text):
        value = float(text)
    elif m is not None:
        value = float(m.group(1)) * {"": 1, "k": 1e3, "m": 1e6}[m.group(2).lower()]
    else:
        value = math.nan
    check_param(
        math.isfinite(value) and 1e4 <= value <= 1e9,
        "bitrate",
        "a bit-rate such as 3.5M or 800k, between 10k and 1000M bit/s",
        text,
    )
    return round(value)


class _FfmpegH264:
    """Raw BGR frames piped on stdin to ``ffmpeg -c:v libx264 -pix_fmt yuv420p``.

    Like a phone: High profile, 4:2:0, a key frame every second, the bit-rate held to
    ``bitrate`` (VBV buffer of two seconds' worth) or, without one, CRF 23.
    """

    def __init__(self, path: Path, fps: float, size: tuple[int, int], bitrate: int | None) -> None:
        exe = shutil.which(FFMPEG)
        if exe is None:
            raise OutputError(
                f"--video h264 needs ffmpeg with libx264 ({FFMPEG!r} not found on PATH; "
                "on Debian: apt install ffmpeg), or choose --video ffv1 or mp4v"
            )
        self.path = path
        rate = (
            ["-crf", str(H264_CRF)]
            if bitrate is None
            else ["-b:v", str(bitrate), "-maxrate", str(bitrate), "-bufsize", str(2 * bitrate)]
        )
        cmd = [
            exe, "-hide_banner", "-loglevel", "error", "-y",
            "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{size[0]}x{size[1]}",
            "-r", f"{fps:g}", "-i", "pipe:0",
            "-c:v", "libx264", "-preset", "medium", "-profile:v", "high",
            "-pix_fmt", "yuv420p", "-g", str(max(1, round(fps))), *rate,
            # one thread: x264's threaded rate control depends on the threads' timing, and
            # two encodes of one sweep differed in 54 of 246 frames (a seed must give one
            # video); it costs some 3 s a 246-frame sweep at 384 x 288
            "-threads", "1",
            "-movflags", "+faststart", "-f", "mp4", str(path),
        ]  # fmt: skip
        # ffmpeg's stderr, read on failure; closed by release() / abort()
        self._err = tempfile.TemporaryFile()  # noqa: SIM115
        try:
            self._proc = subprocess.Popen(
                cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self._err
            )
        except OSError as exc:
            self._err.close()
            raise OutputError(f"cannot run {exe!r} for --video h264: {exc}") from exc

    def _failure(self) -> OutputError:
        self._err.seek(0)
        lines = self._err.read().decode("utf-8", "replace").strip().splitlines()
        last = lines[-1] if lines else f"exit status {self._proc.returncode}"
        return OutputError(f"ffmpeg could not write H.264 video to {str(self.path)!r}: {last}")

    def write(self, image: np.ndarray) -> None:
        try:
            self._proc.stdin.write(np.ascontiguousarray(image).tobytes())
        except (BrokenPipeError, OSError):
            self._proc.wait()
            raise self._failure() from None

    def release(self) -> None:
        """Finish the file; raises :class:`OutputError` when ffmpeg failed."""
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        code = self._proc.wait()
        try:
            if code != 0:
                raise self._failure()
        finally:
            self._err.close()

    def abort(self) -> None:
        """Stop ffmpeg without finishing the file (the run is being abandoned)."""
        self._proc.kill()
        with contextlib.suppress(OSError):
            self._proc.stdin.close()
        self._proc.wait()
        self._err.close()


def _open_video(
    path: Path, codec: str, fps: float, size: tuple[int, int], bitrate: int | None = None
) -> cv2.VideoWriter | _FfmpegH264:
    if codec == "h264":
        return _FfmpegH264(path, fps, size, bitrate)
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
    bitrate: str | int | None = None,
    frames: bool = True,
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
    video : {"ffv1", "mp4v", "h264", "none"}
        Codec of ``sweep.mp4``. ``"ffv1"`` (default): lossless FFV1 in the MP4
        container, read back bit-exact by OpenCV/FFmpeg (about the size of the PNGs;
        not every desktop player plays it). ``"mp4v"``: MPEG-4 part 2, lossy, about
        34 dB on these textured, noisy frames (OpenCV's FFmpeg writer pins the
        quantiser at ``qmin = 3`` and converts to 4:2:0, which alone caps PSNR near
        39 dB); ~15x smaller. ``"h264"``: H.264 as a phone writes it (libx264, High
        profile, yuv420p, a key frame a second), through the ``ffmpeg`` executable
        (frames piped on stdin); CRF 23 unless ``bitrate`` is given. ``"none"``: no
        video.
    verify_video : bool
        Read the video back and record its frame count and PSNR against the PNGs
        (``psnr_db`` is the mean over frames, a bit-exact frame counting as 99 dB;
        ``lossless`` tells whether every frame came back bit-exact).
    cylinder : bool
        Also render ``cylinder.png``.
    frames : bool
        Also write every frame as ``frames/NNNNN.png`` (default). Without them (a 4K turn
        would keep 12 MB of PNG a frame) the video is not verified against them and
        ``truth.json`` says ``"frames_dir": null``.
    progress : callable(done, total), optional
        Called after each frame (``total`` counts frames plus one step for the cylinder).
    bitrate : str or int, optional
        H.264 only: the target bit-rate (``"3.5M"``, ``"800k"`` or bit/s), held with a
        two-second VBV buffer, instead of CRF 23.

    Returns
    -------
    Truth
        As loaded back from ``out_dir`` (``root`` set).

    Raises
    ------
    OutputError
        ``out_dir`` exists (without ``force``) or cannot be written; ``video="h264"``
        without an ``ffmpeg`` on PATH, or ffmpeg failed.
    """
    from dmpano.synth.cylinder import cylinder_geometry, render_cylinder
    from dmpano.synth.truth import load_truth

    check_param(video in VIDEO_CODECS, "video", f"one of {VIDEO_CODECS}", video)
    bps = None
    if bitrate is not None:
        check_param(video == "h264", "bitrate", 'None unless video="h264"', bitrate)
        bps = parse_bitrate(bitrate)
    if video == "h264" and config is not None and isinstance(config, SweepConfig):
        check_param(
            config.width % 2 == 0 and config.height % 2 == 0,
            "width, height",
            "even frame sizes for H.264 4:2:0 video",
            (config.width, config.height),
        )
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
        tmp.mkdir(parents=True)
        if frames:
            (tmp / "frames").mkdir()
        has_sprites = bool(sweep.truth.sprites)
        if has_sprites:
            (tmp / "masks").mkdir()
            (tmp / "sprite_ids").mkdir()
        writer = None
        if video != "none":
            writer = _open_video(
                tmp / "sweep.mp4", video, cfg.fps, (cfg.width, cfg.height), bitrate=bps
            )
        visible = []
        try:
            for fr in sweep:
                if frames:
                    _imwrite(tmp / "frames" / f"{fr.index:05d}.png", fr.image)
                if has_sprites:
                    _imwrite(tmp / "masks" / f"{fr.index:05d}.png", fr.mask)
                    _imwrite(tmp / "sprite_ids" / f"{fr.index:05d}.png", fr.ids)
                if writer is not None:
                    writer.write(fr.image)
                visible.append(fr.sprite_ids_visible)
                if progress is not None:
                    progress(fr.index + 1, total_steps)
        except BaseException:
            if isinstance(writer, _FfmpegH264):
                writer.abort()
                writer = None
            raise
        finally:
            if writer is not None:
                writer.release()
        video_info = None
        if video != "none":
            fourcc = {"ffv1": "FFV1", "mp4v": "mp4v", "h264": "avc1"}[video]
            video_info = {"file": "sweep.mp4", "fourcc": fourcc}
            if video == "h264":
                video_info.update(
                    {
                        "encoder": "libx264",
                        "pix_fmt": "yuv420p",
                        "bitrate": bps,
                        "crf": None if bps is not None else H264_CRF,
                    }
                )
            if verify_video and frames:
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
            json.dumps(truth.to_json_dict(frames), indent=1) + "\n", encoding="utf-8"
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
    "FFMPEG",
    "HARD_PANORAMAS",
    "MAX_ZOOM_STEP",
    "VIDEO_CODECS",
    "WOBBLES",
    "Sweep",
    "SweepConfig",
    "SweepFrame",
    "hard_family",
    "parse_bitrate",
    "plan_sweep",
    "psnr",
    "render_sweep",
    "video_psnr",
    "write_sweep",
]
