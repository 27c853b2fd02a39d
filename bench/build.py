"""End-to-end benchmark of ``dmpano build`` against OpenCV's and Hugin's stitchers.

Usage
-----
::

    python bench/build.py [--quick] [--out bench/results/build.md] [--video {ffv1,mp4v}]
                          [--repeats N] [--max-repeat-seconds S] [--peer-timeout S]
                          [--keep DIR]

What it does
------------
1. Renders synthetic hand-held 360° sweeps with :mod:`dmpano.synth` (default camera path:
   pan 390° in total, tilt and roll wobble 1.5°, noise sigma 2) from the bundled panorama
   and, when present, from ``/work/shared/data/panoramas/puydesancy.jpg``: 384x288 with
   f = 384 (218 frames, and 246 frames like the paper's Library sequence, whose target is
   under 3 s) and 1280x720 with f = 1280 (3° a frame, 131 frames). ``--quick`` keeps the
   bundled panorama, the 218-frame 384x288 sweep and a 99-frame 1280x720 sweep.
2. Times :func:`dmpano.pipeline.run_pipeline` on each sweep read back from its
   ``sweep.mp4`` through :func:`dmpano.io.open_frames` (wall time of the whole call,
   decoding included; best of ``--repeats``), reports the seconds of each stage,
   whether the panorama closed the 360° (``geometry.wraps``) and its score against the true
   cylinder (:func:`dmpano.mosaic.score.score_panorama`: spread of the local offsets and
   PSNR). Peak memory comes from a separate run in a child process (tracemalloc peak, and
   ``getrusage`` max RSS of that process), also on the two-turn sweep (``pan_deg=720``,
   about twice the frames), with the default frame cache (which keeps decoded frames up
   to its budget) and without it (``frame_cache_mb=0``), to show that what is left does
   not grow with the video's length.
3. Runs the peers on the same sweeps subsampled to 24 frames (the PNGs of the sweep's
   ``frames/`` folder nearest to 0°, 15°, ..., 345° of true pan), each in child processes
   under ``--peer-timeout``:

   * OpenCV ``cv2.Stitcher_create(cv2.Stitcher_PANORAMA)`` (spherical warper);
   * Hugin's command-line chain (Debian ``hugin-tools``; skipped with a printed reason when
     absent): ``pto_gen -p 0 -f HFOV`` -> ``cpfind --multirow`` -> ``cpclean`` ->
     ``autooptimiser -a -m -l -s`` -> ``pano_modify --projection=1 --fov=AUTO
     --canvas=AUTO`` -> ``nona -m TIFF``; and the same with a second matching pass
     (``cpfind --prealigned`` -> ``cpclean`` -> ``autooptimiser -a -m -l -s``) before
     ``pano_modify``, which finds the image pairs across the seam once the positions are
     known.

   A peer "closed the 360°" when its output covers 360° (OpenCV: width >= 98 % of
   ``2 pi f`` at its own median focal; Hugin: ``pano_modify --fov=AUTO`` gives 360°) and
   the ring has no break: the offsets of its 128-px column tiles against the true cylinder
   (:func:`ring_offsets`) never step by more than :data:`SEAM_TOL_DEG` between neighbours,
   the wrap from the last tile to the first included (the *step* figure, also given for
   dmpano). An open loop breaks where its chain was cut, which for Hugin is the middle of
   its output, not its ends. Outputs that cover 360° are scored like dmpano's.
4. Prints rich tables and writes a Markdown report to ``--out`` (``--keep DIR`` also
   keeps every output panorama and true cylinder).

Threads are left at each tool's defaults (what a user gets; 2 cores here). Nothing here
asserts on time: it is a measurement, not a test.
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import math
import os
import platform
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from dmpano.dynamic import ObjectsConfig
from dmpano.io import open_frames
from dmpano.mosaic.score import PanoramaScore, score_panorama
from dmpano.pipeline import BuildConfig, BuildResult, run_pipeline
from dmpano.synth import SweepConfig, Truth, bundled_panorama, write_sweep
from dmpano.synth.truth import yaw_progress_deg

REPO = Path(__file__).resolve().parents[1]
SHARED_PANORAMAS = REPO.parent / "shared/data/panoramas"
DEFAULT_OUT = REPO / "bench/results/build.md"

#: frames given to the peers, evenly spaced in true pan over the first turn
PEER_FRAMES = 24
#: largest offset step between neighbouring tiles of a closed panorama, as an angle
#: (3.4 px on the 384-px cylinder, 11.2 px on the 1280-px one)
SEAM_TOL_DEG = 0.5
#: width of the column tiles of the ring check (truth pixels)
SEAM_TILE = 128
#: the paper's Library sequence: 246 frames in under 3 s
LIBRARY_FRAMES = 246
LIBRARY_SECONDS = 3.0
HUGIN_TOOLS = ("pto_gen", "cpfind", "cpclean", "autooptimiser", "pano_modify", "nona")
MIB = 2.0**20


# --------------------------------------------------------------------------- sweeps


@dataclass(frozen=True)
class Source:
    """A panorama to render sweeps from (``seed`` sets the camera path)."""

    name: str
    path: Path
    seed: int


@dataclass(frozen=True)
class SweepSpec:
    """A kind of sweep.

    Attributes
    ----------
    label : str
    width, height : int
    focal : float
        Focal length (px).
    pan_speed : float
        Mean pan per frame (deg); the frame count follows (390° in total).
    max_pan : float
        Largest pan per frame (deg).
    pan_deg : float
        Pan before the 30° closure overlap (720 = two turns).
    peers : bool
        Whether OpenCV and Hugin run on it too.
    """

    label: str
    width: int
    height: int
    focal: float
    pan_speed: float = 1.8
    max_pan: float = 2.5
    pan_deg: float = 360.0
    peers: bool = True

    def config(self, seed: int) -> SweepConfig:
        """The sweep's :class:`SweepConfig` (other parameters at their defaults)."""
        return SweepConfig(
            width=self.width,
            height=self.height,
            focal_px=self.focal,
            pan_speed_deg=self.pan_speed,
            max_pan_deg_per_frame=self.max_pan,
            pan_deg=self.pan_deg,
            seed=seed,
        )

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view ``2 atan(W / 2f)``."""
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.focal)))


#: ceil(390 / speed) + 1 = 246 frames
_LIBRARY_SPEED = 390.0 / (LIBRARY_FRAMES - 1.5)
SPECS = (
    SweepSpec("384x288", 384, 288, 384.0),
    SweepSpec("384x288, Library length", 384, 288, 384.0, _LIBRARY_SPEED, peers=False),
    SweepSpec("1280x720", 1280, 720, 1280.0, pan_speed=3.0, max_pan=4.0),
)
QUICK_SPECS = (
    SweepSpec("384x288", 384, 288, 384.0),
    SweepSpec("1280x720", 1280, 720, 1280.0, pan_speed=4.0, max_pan=5.0, peers=False),
)
#: the memory check: the first spec over one turn and over two
TWO_TURNS = 720.0
#: memory is measured with the default frame cache and without one (the cache holds up to
#: its budget of decoded frames; without it, what is left does not grow with the video)
MEMORY_CACHES = (BuildConfig.frame_cache_mb, 0.0)


@dataclass
class Clip:
    """A sweep written to disk.

    Attributes
    ----------
    name : str
        ``"<panorama> <spec label>"``.
    spec : SweepSpec
    folder : Path
    truth : Truth
    """

    name: str
    spec: SweepSpec
    folder: Path
    truth: Truth

    @property
    def video(self) -> Path:
        return self.folder / "sweep.mp4"

    @property
    def frames(self) -> int:
        return self.truth.n_frames

    def cylinder(self) -> np.ndarray:
        """The true cylindrical panorama (BGR uint8)."""
        image = cv2.imread(str(self.truth.cylinder_path()), cv2.IMREAD_COLOR)
        if image is None:
            raise RuntimeError(f"cannot read {self.truth.cylinder_path()}")
        return image


def sources(quick: bool) -> list[Source]:
    """The bundled panorama and, unless ``quick`` and when present, puydesancy.jpg."""
    out = [Source("examplepano", bundled_panorama(), seed=1)]
    puy = SHARED_PANORAMAS / "puydesancy.jpg"
    if not quick and puy.is_file():
        out.append(Source("puydesancy", puy, seed=2))
    return out


def make_clip(src: Source, spec: SweepSpec, tmp: Path, video: str) -> Clip:
    """Render ``spec`` from ``src`` into a new folder of ``tmp`` (frames, video, cylinder)."""
    slug = re.sub(r"[^A-Za-z0-9]+", "-", f"{src.name}-{spec.label}-{spec.pan_deg:g}").strip("-")
    folder = tmp / slug
    truth = write_sweep(src.path, folder, spec.config(src.seed), video=video, verify_video=False)
    return Clip(f"{src.name} {spec.label}", spec, folder, truth)


def peer_frames(truth: Truth, n: int = PEER_FRAMES) -> list[Path]:
    """The ``n`` frames nearest in true pan to ``0, 360/n, ..., 360 (n-1)/n`` degrees."""
    yaw = yaw_progress_deg(truth)  # in the pan's direction, left pans too
    picks = [int(np.argmin(np.abs(yaw - k * 360.0 / n))) for k in range(n)]
    return [truth.frame_path(t) for t in picks]


# --------------------------------------------------------------------------- processes


@dataclass
class Limited:
    """A child process run under a time limit.

    Attributes
    ----------
    returncode : int or None
        None when it was killed at the time limit.
    seconds : float
        Wall time from start to exit.
    maxrss_mib : float
        Its peak resident set size (``ru_maxrss``; NaN when unknown, 0 when not run).
    """

    returncode: int | None
    seconds: float
    maxrss_mib: float

    @property
    def ok(self) -> bool:
        return self.returncode == 0


#: run by ``python -I -S``: spawn argv[2:], wait for it, write its ru_maxrss (KiB) to argv[1]
_LAUNCHER = """
import os, sys
try:
    pid = os.posix_spawnp(sys.argv[2], sys.argv[2:], os.environ)
except OSError as exc:
    print(exc, file=sys.stderr)
    open(sys.argv[1], "w").write("-1")
    sys.exit(127)
_, status, usage = os.wait4(pid, 0)
open(sys.argv[1], "w").write(str(usage.ru_maxrss))
sys.exit(os.waitstatus_to_exitcode(status))
"""


def run_limited(cmd: list[str], timeout: float, log: Path, cwd: Path | None = None) -> Limited:
    """Run ``cmd`` with stdout and stderr appended to ``log``; kill it after ``timeout`` s.

    ``cmd`` is started by a minimal launcher (``python -I -S``, about 9 MiB), which reports
    its ``ru_maxrss``: on Linux a process's ``ru_maxrss`` starts from the high-water mark of
    the memory image it was forked from and kept across ``execve``, so a command started
    straight from this (large) process would report at least this process's RSS. At the
    time limit the launcher's process group (the launcher and the command) is killed.
    """
    with tempfile.NamedTemporaryFile(prefix="maxrss-", suffix=".txt", delete=False) as f:
        rss_file = Path(f.name)
    with open(log, "ab") as out:
        out.write(f"$ {' '.join(cmd)}\n".encode())
        out.flush()
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-I", "-S", "-c", _LAUNCHER, str(rss_file), *cmd],
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=cwd,
            start_new_session=True,
        )
    killed = False
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        killed = True
    seconds = time.perf_counter() - t0
    try:
        maxrss = max(0.0, float(rss_file.read_text() or 0)) * 1024 / MIB
    except (OSError, ValueError):
        maxrss = float("nan")
    rss_file.unlink(missing_ok=True)
    return Limited(None if killed else proc.returncode, seconds, maxrss)


def _status_mib(key: str) -> float | None:
    """A ``kB`` field of ``/proc/self/status`` in MiB (None when unavailable)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def bench_config(frame_cache_mb: float = BuildConfig.frame_cache_mb) -> BuildConfig:
    """What the timed runs build with: the defaults, or the moving-object stage off with
    ``--no-objects`` (passed to the child processes through the environment)."""
    on = os.environ.get("DMPANO_BENCH_OBJECTS", "1") != "0"
    return BuildConfig(objects=ObjectsConfig(enabled=on), frame_cache_mb=frame_cache_mb)


def child_memory(video: Path, out_json: Path, cache_mb: float) -> None:
    """Child process: one traced :func:`run_pipeline` on ``video`` with a frame cache of
    ``cache_mb`` MiB; results to ``out_json``."""
    gc.collect()
    rss_before = _status_mib("VmRSS")
    tracemalloc.start()
    t0 = time.perf_counter()
    with open_frames(video) as source:
        result = run_pipeline(source, bench_config(cache_mb))
    seconds = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    doc = {
        "frames": len(result.motions),
        "tracemalloc_peak_mib": peak / MIB,
        "rss_before_mib": rss_before,
        "maxrss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "wraps": bool(result.geometry.wraps),
        "seconds": seconds,
    }
    out_json.write_text(json.dumps(doc))


def child_opencv(out_json: Path, out_png: Path, frames: list[Path]) -> None:
    """Child process: ``cv2.Stitcher`` (PANORAMA) on ``frames``; results to ``out_json``."""
    images = [cv2.imread(str(p), cv2.IMREAD_COLOR) for p in frames]
    stitcher = cv2.Stitcher_create(cv2.Stitcher_PANORAMA)
    t0 = time.perf_counter()
    status, pano = stitcher.stitch(images)
    seconds = time.perf_counter() - t0
    names = {
        cv2.Stitcher_OK: "OK",
        cv2.Stitcher_ERR_NEED_MORE_IMGS: "ERR_NEED_MORE_IMGS",
        cv2.Stitcher_ERR_HOMOGRAPHY_EST_FAIL: "ERR_HOMOGRAPHY_EST_FAIL",
        cv2.Stitcher_ERR_CAMERA_PARAMS_ADJUST_FAIL: "ERR_CAMERA_PARAMS_ADJUST_FAIL",
    }
    doc = {"status": int(status), "status_name": names.get(status, str(status))}
    doc["seconds"] = seconds
    if status == cv2.Stitcher_OK and pano is not None:
        cv2.imwrite(str(out_png), pano)
        doc["shape"] = list(pano.shape)
        # the cameras are at the registration scale; the output is at full resolution
        doc["focal"] = float(np.median([c.focal for c in stitcher.cameras()]))
        doc["work_scale"] = float(stitcher.workScale())
        doc["images_used"] = len(stitcher.component())
    out_json.write_text(json.dumps(doc))


# --------------------------------------------------------------------------- scoring


@dataclass
class Quality:
    """A panorama against the true cylinder.

    Attributes
    ----------
    score : PanoramaScore
    offsets : ndarray, shape (K, 2)
        Residual offset (x, y, truth px) of each column tile around the ring, from
        :func:`ring_offsets` (NaN where a tile is not covered enough).
    tol_px : float
        :data:`SEAM_TOL_DEG` in truth pixels.
    """

    score: PanoramaScore
    offsets: np.ndarray
    tol_px: float

    def _steps(self) -> np.ndarray:
        """Offset differences between consecutive located tiles, the wrap included."""
        ok = np.flatnonzero(np.isfinite(self.offsets).all(axis=1))
        if len(ok) < 2:
            return np.zeros((0, 2))
        o = self.offsets[ok]
        return np.roll(o, -1, axis=0) - o

    @property
    def step_px(self) -> float:
        """Largest offset step between neighbouring tiles (x or y): a break in the ring."""
        st = self._steps()
        return float(np.abs(st).max()) if len(st) else float("nan")

    @property
    def step_at(self) -> float:
        """Where that step is, as a fraction of the panorama's width (tile boundary)."""
        st = self._steps()
        ok = np.flatnonzero(np.isfinite(self.offsets).all(axis=1))
        if not len(st):
            return float("nan")
        k = int(np.argmax(np.abs(st).max(axis=1)))
        return float(((ok[k] + 1) % len(self.offsets)) / len(self.offsets))

    @property
    def joined(self) -> bool:
        """No step larger than :data:`SEAM_TOL_DEG` anywhere around the ring."""
        return math.isfinite(self.step_px) and self.step_px <= self.tol_px

    def describe(self) -> str:
        return (
            f"largest step between neighbouring {SEAM_TILE}-px tiles {self.step_px:.2f} px at "
            f"{self.step_at:.2f} of the width ({int(np.isfinite(self.offsets[:, 0]).sum())}/"
            f"{len(self.offsets)} tiles located)"
        )


def true_focal(truth: np.ndarray) -> float:
    """Radius (px) of a true 360° cylinder image: its width over 2 pi."""
    return truth.shape[1] / (2.0 * math.pi)


def _grey(image: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    return g.astype(np.float32)


def _peak_subpixel(res: np.ndarray) -> tuple[float, float]:
    """Location of the maximum of a ``matchTemplate`` response, refined by parabolas."""
    _, _, _, (x, y) = cv2.minMaxLoc(res)

    def refine(a: float, b: float, c: float) -> float:
        d = a - 2.0 * b + c
        return 0.0 if d >= 0 else 0.5 * (a - c) / d

    fx = refine(*res[y, x - 1 : x + 2]) if 0 < x < res.shape[1] - 1 else 0.0
    fy = refine(*res[y - 1 : y + 2, x]) if 0 < y < res.shape[0] - 1 else 0.0
    return x + fx, y + fy


def _longest_run(flags: np.ndarray) -> tuple[int, int] | None:
    """``(start, stop)`` of the longest run of True in a 1-D boolean array (None if none)."""
    padded = np.concatenate([[False], flags, [False]]).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    if not len(edges):
        return None
    starts, stops = edges[0::2], edges[1::2]
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])


def ring_offsets(
    ours: np.ndarray, truth: np.ndarray, score: PanoramaScore, tile: int = SEAM_TILE
) -> np.ndarray:
    """Residual offset of every column tile of a 360° panorama against the true cylinder.

    ``ours`` is scaled to the truth's width and placed with the global offset of
    ``score``; each ``tile``-column band (its longest run of covered rows) is then located
    in the truth, wrapped around, by template matching within max(64 px, 2.5 % of the
    width) of that placement.
    A panorama that closes has offsets that change smoothly all the way round, the wrap
    from the last tile to the first included; an open loop shows a step where it broke
    (not necessarily at the image's ends: Hugin centres its output on the first image).

    Returns
    -------
    ndarray, shape (K, 2), float64
        ``(x, y)`` of each tile in truth pixels; NaN where fewer than 32 rows are covered.
    """
    wt, ht = truth.shape[1], truth.shape[0]
    ours_s = cv2.resize(
        ours, (wt, max(1, round(ours.shape[0] * score.scale))), interpolation=cv2.INTER_AREA
    )
    go, gt = _grey(ours_s), _grey(np.concatenate([truth, truth, truth], axis=1))
    cover = ours_s.max(axis=2) > 0 if ours_s.ndim == 3 else ours_s > 0
    dx, dy = score.offset
    margin = max(64, round(0.025 * wt))
    out = np.full((wt // tile, 2), np.nan)
    for k in range(len(out)):
        c0 = k * tile
        run = _longest_run(cover[:, c0 : c0 + tile].mean(axis=1) >= 0.99)
        if run is None:
            continue
        r0, r1 = run
        if r1 - r0 > ht - 16:  # the template must fit in the truth with some room
            cut = (r1 - r0 - (ht - 16) + 1) // 2
            r0, r1 = r0 + cut, r1 - cut
        if r1 - r0 < 32:
            continue
        # ours (c, r) sits at truth (c - dx, r - dy) after the global alignment
        tx, ty = wt + c0 - dx, r0 - dy
        x0 = round(tx) - margin
        y0 = max(0, round(ty) - margin)
        y1 = min(ht, round(ty) + (r1 - r0) + margin)
        if y1 - y0 < r1 - r0 + 2:
            y0, y1 = 0, ht
        region = gt[y0:y1, x0 : x0 + tile + 2 * margin]
        res = cv2.matchTemplate(region, go[r0:r1, c0 : c0 + tile], cv2.TM_CCOEFF_NORMED)
        px, py = _peak_subpixel(res)
        out[k] = (x0 + px - tx, y0 + py - ty)
    return out


def assess(ours: np.ndarray, truth: np.ndarray, focal: float) -> Quality:
    """Score a 360° panorama (BGR, black = not covered) against the true cylinder.

    ``focal`` is the truth's radius in pixels (its width is ``2 pi focal``).
    """
    score = score_panorama(ours, truth)
    return Quality(score, ring_offsets(ours, truth, score), focal * math.radians(SEAM_TOL_DEG))


# --------------------------------------------------------------------------- results


@dataclass
class Row:
    """One method on one sweep, as the tables show it.

    Attributes
    ----------
    method : str
    frames : int
    seconds : float or None
        None when it did not finish.
    peak_mib : float or None
    closed : str
        ``"yes"``, ``"no"`` or ``"skipped"``, with the reason in brackets.
    quality : Quality or None
        None when the output does not cover 360° (no score).
    notes : list of str
    image : Path or None
        The output panorama on disk (for ``--keep``).
    """

    method: str
    frames: int
    seconds: float | None
    peak_mib: float | None
    closed: str
    quality: Quality | None = None
    image: Path | None = None
    notes: list[str] = field(default_factory=list)

    def cells(self) -> list[str]:
        def num(x: float | None, fmt: str) -> str:
            return "-" if x is None or not math.isfinite(x) else format(x, fmt)

        fps = None if not self.seconds else self.frames / self.seconds
        q = self.quality
        return [
            self.method,
            str(self.frames),
            num(self.seconds, ".2f"),
            num(fps, ".1f"),
            num(self.peak_mib, ".0f"),
            self.closed,
            num(None if q is None else q.score.spread, ".2f"),
            num(None if q is None else q.score.psnr_db, ".1f"),
        ]


HEADER = (
    "method",
    "frames",
    "seconds",
    "frames/s",
    "peak MB",
    "closed 360°",
    "spread px",
    "PSNR dB",
)


@dataclass
class Stages:
    """dmpano's timing on one sweep.

    Attributes
    ----------
    clip : str
    frames : int
    decode : float
        Best time of one decoding pass over the video.
    stages : dict
        ``BuildResult.seconds`` of the fastest run.
    total : float
        Fastest wall time of the whole :func:`run_pipeline` call (opening included).
    repeats : int
    wraps : bool
    span_deg, focal, true_focal : float
    size : (int, int)
        Panorama width and height.
    """

    clip: str
    frames: int
    decode: float
    stages: dict
    total: float
    repeats: int
    wraps: bool
    span_deg: float
    focal: float
    true_focal: float
    size: tuple[int, int]


@dataclass
class Memory:
    """Peak memory of one traced dmpano run in a child process (MiB)."""

    clip: str
    cache_mb: float
    frames: int
    tracemalloc_peak: float
    rss_before: float | None
    maxrss: float
    wraps: bool


# --------------------------------------------------------------------------- dmpano


def decode_seconds(video: Path, repeats: int) -> float:
    """Best time of reading every frame of ``video`` once through :func:`open_frames`."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        with open_frames(video) as source:
            for _frame in source:
                pass
        best = min(best, time.perf_counter() - t0)
    return best


def time_dmpano(clip: Clip, repeats: int, max_repeat_seconds: float) -> tuple[Stages, BuildResult]:
    """Best wall time of ``run_pipeline(open_frames(sweep.mp4))`` over up to ``repeats`` runs.

    Returns
    -------
    (Stages, BuildResult)
        The timing and the fastest run's result.
    """
    best, result, done = float("inf"), None, 0
    while done < repeats:
        gc.collect()
        t0 = time.perf_counter()
        with open_frames(clip.video) as source:
            res = run_pipeline(source, bench_config())
        dt = time.perf_counter() - t0
        done += 1
        if dt < best:
            best, result = dt, res
        del res
        if dt > max_repeat_seconds:
            break
    geo = result.geometry
    stages = Stages(
        clip=clip.name,
        frames=len(result.motions),
        decode=decode_seconds(clip.video, min(repeats, 2)),
        stages=dict(result.seconds),
        total=best,
        repeats=done,
        wraps=bool(geo.wraps),
        span_deg=float(geo.span_deg),
        focal=float(geo.focal),
        true_focal=clip.spec.focal,
        size=(int(result.panorama.shape[1]), int(result.panorama.shape[0])),
    )
    return stages, result


def measure_memory(clip: Clip, work: Path, timeout: float, cache_mb: float) -> Memory | None:
    """One traced dmpano run on ``clip`` in a fresh child process (None if it failed)."""
    out = work / f"memory-{clip.folder.name}-{cache_mb:g}.json"
    log = work / f"memory-{clip.folder.name}-{cache_mb:g}.log"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "memory", str(clip.video)]
    run = run_limited([*cmd, str(out), str(cache_mb)], timeout, log)
    if not run.ok or not out.is_file():
        return None
    doc = json.loads(out.read_text())
    return Memory(
        clip.name,
        cache_mb,
        doc["frames"],
        doc["tracemalloc_peak_mib"],
        doc["rss_before_mib"],
        doc["maxrss_mib"],
        doc["wraps"],
    )


def dmpano_row(
    stages: Stages, result: BuildResult, memory: Memory | None, truth: np.ndarray
) -> Row:
    """The dmpano row of a sweep (scored only when it wraps)."""
    quality = assess(result.panorama, truth, true_focal(truth)) if stages.wraps else None
    if stages.wraps:
        closed = f"yes (step {quality.step_px:.1f} px)"
    else:
        closed = f"no (partial, {stages.span_deg:.0f}°)"
    row = Row(
        "dmpano",
        stages.frames,
        stages.total,
        None if memory is None else memory.maxrss,
        closed,
        quality,
    )
    if quality is not None:
        row.notes.append(f"dmpano: {quality.score.summary()}; {quality.describe()}")
    return row


# --------------------------------------------------------------------------- peers


def run_opencv(
    clip: Clip, frames: list[Path], work: Path, timeout: float, repeats: int, max_repeat: float
) -> Row:
    """OpenCV's PANORAMA stitcher on ``frames`` in child processes (best of ``repeats``)."""
    work.mkdir(parents=True, exist_ok=True)
    out_json, out_png, log = work / "opencv.json", work / "opencv.png", work / "opencv.log"
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "opencv"]
    cmd += [str(out_json), str(out_png), *map(str, frames)]
    name = "OpenCV Stitcher (PANORAMA)"
    best, peak, doc, done = None, None, None, 0
    while done < repeats:
        out_json.unlink(missing_ok=True)
        run = run_limited(cmd, timeout, log)
        done += 1
        if run.returncode is None:
            return Row(name, len(frames), None, run.maxrss_mib, f"no (timeout {timeout:g} s)")
        if not run.ok or not out_json.is_file():
            return Row(
                name, len(frames), None, run.maxrss_mib, f"no (crashed, exit {run.returncode})"
            )
        doc = json.loads(out_json.read_text())
        if best is None or doc["seconds"] < best:
            best, peak = doc["seconds"], run.maxrss_mib
        if doc["seconds"] > max_repeat:
            break
    row = Row(name, len(frames), best, peak, "no")
    row.notes.append(f"OpenCV: status {doc['status_name']}, best of {done}")
    if doc["status"] != 0:
        row.closed = f"no (status {doc['status_name']})"
        row.seconds = None
        return row
    h, w = doc["shape"][:2]
    f_est = doc["focal"] / doc["work_scale"]
    full_true, full_est = 2 * math.pi * clip.spec.focal, 2 * math.pi * f_est
    row.notes.append(
        f"OpenCV: output {w}x{h}, {doc['images_used']}/{len(frames)} images used; "
        f"2 pi f = {full_true:.0f} px (true f), {full_est:.0f} px (its median focal "
        f"{f_est:.1f} at full resolution, work scale {doc['work_scale']:.3f}); "
        f"width / 2 pi f_est = {w / full_est:.3f}"
    )
    if w < 0.98 * full_est:
        row.closed = f"no (covers {360 * w / full_est:.0f}°)"
        return row
    pano = cv2.imread(str(out_png), cv2.IMREAD_COLOR)
    row.image = out_png
    truth = clip.cylinder()
    row.quality = assess(pano, truth, true_focal(truth))
    row.closed = _closed_by_steps(row.quality)
    row.notes.append(
        f"OpenCV: {row.quality.score.summary()}; {row.quality.describe()} (spherical output "
        "vs the cylindrical truth: rows away from the horizon differ by up to a few %)"
    )
    return row


def _closed_by_steps(quality: Quality) -> str:
    """``"yes (step x px)"`` when the ring has no break above :data:`SEAM_TOL_DEG`."""
    if not math.isfinite(quality.step_px):
        return "no (not enough coverage to check)"
    return f"{'yes' if quality.joined else 'no'} (step {quality.step_px:.1f} px)"


def hugin_available() -> str | None:
    """None when every Hugin tool is on PATH, else the reason to skip."""
    missing = [t for t in HUGIN_TOOLS if shutil.which(t) is None]
    if missing:
        return f"Hugin tools not found on PATH: {', '.join(missing)} (apt-get install hugin-tools)"
    return None


def hugin_version() -> str | None:
    """Hugin's version as ``nona`` reports it."""
    if shutil.which("nona") is None:
        return None
    try:
        out = subprocess.run(["nona", "--help"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    m = re.search(r"version\s+(\S+)", out.stdout + out.stderr)
    return m.group(1) if m else None


@dataclass
class Pto:
    """The facts of a Hugin project file the report needs."""

    hfov_out: float | None
    canvas: tuple[int, int] | None
    hfov_in: float | None
    images: int
    links: list[tuple[int, int]]

    def seam_points(self) -> int:
        """Control points between images more than half the ring apart (across the seam)."""
        return sum(1 for a, b in self.links if abs(a - b) > self.images / 2)


def read_pto(path: Path) -> Pto:
    """Parse the ``p``, ``i`` and ``c`` lines of a Hugin project."""
    hfov_out = canvas = hfov_in = None
    images, links = 0, []
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("p "):
            if m := re.search(r" v([0-9.]+)", line):
                hfov_out = float(m.group(1))
            w, h = re.search(r" w(\d+)", line), re.search(r" h(\d+)", line)
            if w and h:
                canvas = (int(w.group(1)), int(h.group(1)))
        elif line.startswith("i "):
            if images == 0 and (m := re.search(r" v([0-9.]+)", line)):
                hfov_in = float(m.group(1))
            images += 1
        elif line.startswith("c ") and (m := re.search(r" n(\d+) N(\d+)", line)):
            links.append((int(m.group(1)), int(m.group(2))))
    return Pto(hfov_out, canvas, hfov_in, images, links)


def run_hugin(clip: Clip, frames: list[Path], work: Path, timeout: float) -> list[Row]:
    """Hugin's command-line chain on ``frames``: one matching pass, then a second one.

    Both rows share the first stages; each one's time is the sum of the tools it needs.
    The whole chain gets ``timeout`` seconds.
    """
    names = ("Hugin (cpfind --multirow)", "Hugin + cpfind --prealigned pass")
    reason = hugin_available()
    if reason is not None:
        return [
            Row(n, len(frames), None, None, "skipped (no Hugin)", notes=[reason]) for n in names
        ]
    work.mkdir(parents=True, exist_ok=True)
    images = []
    for k, p in enumerate(frames):
        dst = work / f"f{k:02d}.png"
        shutil.copyfile(p, dst)
        images.append(dst.name)
    log = work / "hugin.log"
    t_end = time.perf_counter() + timeout
    hfov = f"{clip.spec.hfov_deg:.4f}"

    def tool(*cmd: str) -> Limited:
        left = t_end - time.perf_counter()
        if left <= 0:
            return Limited(None, 0.0, 0.0)
        return run_limited(list(cmd), left, log, cwd=work)

    optimise = ("autooptimiser", "-a", "-m", "-l", "-s")
    common = [
        ("pto_gen", "-o", "a.pto", "-p", "0", "-f", hfov, *images),
        ("cpfind", "--multirow", "-o", "b.pto", "a.pto"),
        ("cpclean", "-o", "c.pto", "b.pto"),
        (*optimise, "-o", "d.pto", "c.pto"),
    ]
    tail = {
        names[0]: [
            (
                "pano_modify",
                "--projection=1",
                "--fov=AUTO",
                "--canvas=AUTO",
                "-o",
                "e1.pto",
                "d.pto",
            ),
            ("nona", "-m", "TIFF", "-o", "out1", "e1.pto"),
        ],
        names[1]: [
            ("cpfind", "--prealigned", "-o", "f.pto", "d.pto"),
            ("cpclean", "-o", "g.pto", "f.pto"),
            (*optimise, "-o", "h.pto", "g.pto"),
            (
                "pano_modify",
                "--projection=1",
                "--fov=AUTO",
                "--canvas=AUTO",
                "-o",
                "e2.pto",
                "h.pto",
            ),
            ("nona", "-m", "TIFF", "-o", "out2", "e2.pto"),
        ],
    }

    def chain(steps: list[tuple[str, ...]]) -> tuple[float, float, str | None, list[str]]:
        """Run ``steps`` in turn: (seconds, peak MiB, error or None, per-tool times)."""
        total, top, times = 0.0, 0.0, []
        for step in steps:
            run = tool(*step)
            total += run.seconds
            top = max(top, run.maxrss_mib)
            times.append(f"{step[0]} {run.seconds:.1f} s")
            if run.returncode is None:
                return total, top, f"timeout {timeout:g} s in {step[0]}", times
            if not run.ok:
                return total, top, f"{step[0]} failed, exit {run.returncode}", times
        return total, top, None, times

    seconds, peak, error, common_times = chain(common)
    rows = []
    truth = clip.cylinder()
    for name, steps in tail.items():
        extra, top, err, times = (0.0, 0.0, error, []) if error else chain(steps)
        row = Row(name, len(frames), seconds + extra, max(peak, top), "no")
        row.notes.append(f"{name}: " + ", ".join(common_times + times))
        if err:
            row.closed, row.seconds = f"no ({err})", None
            rows.append(row)
            continue
        pto = read_pto(work / ("e1.pto" if name == names[0] else "e2.pto"))
        out = work / ("out1.tif" if name == names[0] else "out2.tif")
        row.notes.append(
            f"{name}: output fov {pto.hfov_out}°, canvas {pto.canvas}, optimised input hfov "
            f"{pto.hfov_in}° (true {clip.spec.hfov_deg:.2f}°), {len(pto.links)} control points, "
            f"{pto.seam_points()} across the seam"
        )
        if pto.hfov_out is None or pto.hfov_out < 359.5:
            row.closed = f"no (covers {pto.hfov_out}°)"
        else:
            pano = _read_tiff(out)
            row.image = out
            if pano is None:
                row.closed = "no (no output image)"
            else:
                row.quality = assess(pano, truth, true_focal(truth))
                row.closed = _closed_by_steps(row.quality)[:-1] + f"; {pto.seam_points()} seam cps)"
                row.notes.append(f"{name}: {row.quality.score.summary()}; {row.quality.describe()}")
        rows.append(row)
    return rows


def _read_tiff(path: Path) -> np.ndarray | None:
    """nona's TIFF as BGR uint8, pixels outside every image (alpha 0) black."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    if image.dtype != np.uint8:
        image = cv2.convertScaleAbs(image, alpha=255.0 / float(np.iinfo(image.dtype).max))
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    bgr = np.ascontiguousarray(image[..., :3])
    if image.shape[2] == 4:
        bgr[image[..., 3] == 0] = 0
    return bgr


# --------------------------------------------------------------------------- report


def code_fingerprint() -> str:
    """Git HEAD, whether src/ has uncommitted changes, and a hash of src/dmpano at start."""
    digest = hashlib.sha256()
    src = REPO / "src/dmpano"
    for path in sorted(src.rglob("*.py")):
        digest.update(path.relative_to(src).as_posix().encode() + b"\0" + path.read_bytes())

    def git(*cmd: str) -> str:
        try:
            res = subprocess.run(
                ["git", "-C", str(REPO), *cmd], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.SubprocessError):
            return ""
        return res.stdout.strip() if res.returncode == 0 else ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = " + uncommitted changes" if git("status", "--porcelain", "--", "src") else ""
    return f"git {head}{dirty}; sha256 of src/dmpano/**/*.py {digest.hexdigest()[:12]}"


def machine_facts() -> list[str]:
    """CPU, cores, load and tool versions, one fact a line."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return [
        f"dmpano code: {code_fingerprint()}",
        f"CPU: {cpu} ({os.cpu_count()} logical cores; load average {load} at start)",
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__} "
        f"(cv2.getNumThreads() = {cv2.getNumThreads()}), Hugin {hugin_version() or 'absent'}",
    ]


def markdown_table(header: tuple[str, ...] | list[str], rows: list[list[str]]) -> str:
    """A Markdown table, first column left-aligned, the others right-aligned."""
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|",
    ]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def rich_table(title: str, header: tuple[str, ...] | list[str], rows: list[list[str]]) -> Table:
    """The same rows as a rich table."""
    table = Table(title=title)
    table.add_column(header[0])
    for col in header[1:]:
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(*r)
    return table


STAGE_HEADER = (
    "sweep",
    "frames",
    "decode 1 pass s",
    "motion s",
    "closure s",
    "mosaic s",
    "total s",
    "frames/s",
    "wraps",
    "focal px (true)",
    "panorama",
)


def stage_cells(s: Stages) -> list[str]:
    """A row of the dmpano stage table."""
    st = s.stages
    return [
        s.clip,
        str(s.frames),
        f"{s.decode:.2f}",
        f"{st.get('motion', float('nan')):.2f}",
        f"{st.get('closure', float('nan')):.2f}",
        f"{st.get('mosaic', float('nan')):.2f}",
        f"{s.total:.2f} (best of {s.repeats})",
        f"{s.frames / s.total:.1f}",
        "yes" if s.wraps else f"no ({s.span_deg:.0f}°)",
        f"{s.focal:.1f} ({s.true_focal:g})",
        f"{s.size[0]}x{s.size[1]}",
    ]


MEMORY_HEADER = (
    "sweep",
    "frame cache MiB",
    "frames",
    "tracemalloc peak MiB",
    "RSS before run MiB",
    "max RSS MiB",
    "wraps",
)


def memory_cells(m: Memory) -> list[str]:
    """A row of the memory table."""
    before = "n/a" if m.rss_before is None else f"{m.rss_before:.0f}"
    return [
        m.clip,
        f"{m.cache_mb:g}",
        str(m.frames),
        f"{m.tracemalloc_peak:.1f}",
        before,
        f"{m.maxrss:.0f}",
        "yes" if m.wraps else "no",
    ]


@dataclass
class Report:
    """Everything the Markdown report shows."""

    facts: list[str]
    args: argparse.Namespace
    clips: list[Clip]
    tables: list[tuple[str, list[Row]]]
    stages: list[Stages]
    memory: list[Memory]
    skipped: list[str]
    elapsed: float


def write_report(r: Report) -> None:
    """Write the Markdown report to ``r.args.out``."""
    a = r.args
    md = ["# Build benchmark (end to end)", ""]
    md += [f"- {fact}" for fact in r.facts]
    md += [
        f"- Command: `{' '.join(['python bench/build.py', *sys.argv[1:]])}`",
        f"- Total run time: {r.elapsed:.0f} s",
        "- Sweeps (dmpano.synth, default camera path: 390° pan, tilt/roll wobble 1.5°, noise "
        f"sigma 2, no sprites), read back from sweep.mp4 ({a.video}): "
        + "; ".join(f"{c.name}: {c.frames} frames" for c in r.clips),
        "- dmpano: wall time of `run_pipeline(open_frames(sweep.mp4), BuildConfig("
        + ("objects=ObjectsConfig(enabled=False)" if a.no_objects else "")
        + "))`, decoding included (the frame cache keeps up to "
        f"{BuildConfig.frame_cache_mb:g} MiB of decoded frames for the later passes, the "
        f"rest are decoded again), best of up to {a.repeats} (once when a run exceeds "
        f"{a.max_repeat_seconds:g} s). Peak MB: max RSS (getrusage) of a separate child "
        "process making one traced run (interpreter and imports included, MiB). Every child "
        "is started through a minimal launcher and its own `ru_maxrss` reported (a process "
        "forked straight from the benchmark would inherit the benchmark's high-water mark).",
        f"- Peers: {PEER_FRAMES} PNG frames nearest to every {360 / PEER_FRAMES:g}° of true pan, "
        f"in child processes limited to {a.peer_timeout:g} s each; OpenCV's time is its "
        "`stitch()` call (best of the same repeats), Hugin's is the sum of its tools' wall "
        "times; peak MB is the largest max RSS of the processes involved. Tools use their "
        "default threads.",
        f"- Closed 360°: dmpano's `geometry.wraps`; a peer closes when its output covers 360° "
        f"and the offsets of its {SEAM_TILE}-px column tiles against the true cylinder never "
        f"step by more than {SEAM_TOL_DEG:g}° ({SEAM_TOL_DEG * math.pi / 180 * 384:.1f} px at "
        f"f = 384, {SEAM_TOL_DEG * math.pi / 180 * 1280:.1f} px at f = 1280) between "
        "neighbours, the wrap included (the "
        "*step* figure, also measured for dmpano; an open loop shows a step where it broke). "
        "'seam cps' counts Hugin's control points between images more than half the ring "
        "apart. Spread / PSNR: `score_panorama` against the true cylinder, only for outputs "
        "covering 360°.",
        "",
    ]
    for title, rows in r.tables:
        md += [f"## {title}", "", markdown_table(HEADER, [row.cells() for row in rows]), ""]
    md += ["## dmpano seconds per stage", ""]
    md += [markdown_table(STAGE_HEADER, [stage_cells(s) for s in r.stages]), ""]
    lib = [s for s in r.stages if s.frames == LIBRARY_FRAMES]
    for s in lib:
        verdict = "met" if s.total < LIBRARY_SECONDS else "missed"
        md += [
            f"Paper's Library sequence ({LIBRARY_FRAMES} frames in under {LIBRARY_SECONDS:g} s): "
            f"{s.clip} took {s.total:.2f} s -> {verdict}.",
            "",
        ]
    md += ["## dmpano peak memory: one turn vs two turns", ""]
    md += [markdown_table(MEMORY_HEADER, [memory_cells(m) for m in r.memory]), ""]
    md += ["## Notes", ""]
    for title, rows in r.tables:
        for row in rows:
            md += [f"- {title}: {n}" for n in row.notes]
    md += [f"- {s}" for s in r.skipped]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(md) + "\n", encoding="utf-8")


def keep_images(folder: Path, clip: Clip, rows: list[Row]) -> None:
    """Copy the output panoramas of ``rows`` (and the true cylinder) into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(clip.truth.cylinder_path(), folder / f"{clip.folder.name}-truth.png")
    for row in rows:
        if row.image is not None and row.image.is_file():
            slug = re.sub(r"[^A-Za-z0-9]+", "-", row.method).strip("-").lower()
            shutil.copyfile(row.image, folder / f"{clip.folder.name}-{slug}{row.image.suffix}")


# --------------------------------------------------------------------------- main


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="one panorama, fewer sweeps and repeats")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="Markdown report path")
    p.add_argument(
        "--video",
        choices=("ffv1", "mp4v"),
        default="ffv1",
        help="codec of sweep.mp4 (ffv1 = lossless, mp4v = lossy MPEG-4)",
    )
    p.add_argument("--repeats", type=int, default=None, help="timing repeats (default 3, quick 2)")
    p.add_argument(
        "--max-repeat-seconds",
        type=float,
        default=30.0,
        help="do not repeat a run that took longer than this",
    )
    p.add_argument("--peer-timeout", type=float, default=600.0, help="time limit of each peer")
    p.add_argument(
        "--keep", type=Path, default=None, help="copy every output panorama into this folder"
    )
    p.add_argument(
        "--no-objects",
        action="store_true",
        help="time the build without its moving-object stage (§4), as before it existed",
    )
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def run_child(spec: list[str]) -> int:
    """Entry point of the child processes (``--child memory VIDEO JSON`` or ``opencv ...``)."""
    kind, *rest = spec
    if kind == "memory":
        child_memory(Path(rest[0]), Path(rest[1]), float(rest[2]))
    elif kind == "opencv":
        child_opencv(Path(rest[0]), Path(rest[1]), [Path(x) for x in rest[2:]])
    else:
        raise SystemExit(f"unknown child {kind!r}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit status (0 unless something crashed)."""
    args = parse_args(argv)
    if args.no_objects:
        os.environ["DMPANO_BENCH_OBJECTS"] = "0"
    if args.child:
        return run_child(args.child)
    args.repeats = args.repeats or (2 if args.quick else 3)
    console = Console(width=None if sys.stdout.isatty() else 140)
    t_start = time.perf_counter()
    facts = machine_facts()
    for fact in facts:
        console.print(fact)
    skipped = []
    if (reason := hugin_available()) is not None:
        skipped.append(f"Hugin skipped: {reason}")
        console.print(f"[yellow]Hugin skipped[/]: {reason}")

    specs = QUICK_SPECS if args.quick else SPECS
    clips: list[Clip] = []
    tables: list[tuple[str, list[Row]]] = []
    stages: list[Stages] = []
    memory: list[Memory] = []
    with tempfile.TemporaryDirectory(prefix="dmpano-bench-build-") as tmp_name:
        tmp = Path(tmp_name)
        for n_src, src in enumerate(sources(args.quick)):
            for n_spec, spec in enumerate(specs):
                t0 = time.perf_counter()
                clip = make_clip(src, spec, tmp, args.video)
                clips.append(clip)
                console.print(
                    f"[bold]{clip.name}[/]: {clip.frames} frames rendered in "
                    f"{time.perf_counter() - t0:.0f} s"
                )
                st, result = time_dmpano(clip, args.repeats, args.max_repeat_seconds)
                stages.append(st)
                console.print(
                    f"  dmpano {st.total:.2f} s (best of {st.repeats}), "
                    f"{st.frames / st.total:.1f} frames/s, stages "
                    + ", ".join(f"{k} {v:.2f}" for k, v in st.stages.items())
                    + f", wraps {st.wraps}"
                )
                mem = None
                for cache_mb in MEMORY_CACHES:
                    m = measure_memory(clip, tmp, args.peer_timeout * 2, cache_mb)
                    if m is not None:
                        memory.append(m)
                        mem = mem or m  # the default's RSS goes in the sweep's table
                truth = clip.cylinder()
                rows = [dmpano_row(st, result, mem, truth)]
                if args.keep:
                    rows[0].image = tmp / f"{clip.folder.name}-dmpano.png"
                    cv2.imwrite(str(rows[0].image), result.panorama)
                del result, truth
                console.print(f"  dmpano closed {rows[0].closed}")
                if spec.peers:
                    frames = peer_frames(clip.truth)
                    work = tmp / f"peers-{clip.folder.name}"
                    rows.append(
                        run_opencv(
                            clip,
                            frames,
                            work / "opencv",
                            args.peer_timeout,
                            args.repeats,
                            args.max_repeat_seconds,
                        )
                    )
                    console.print(
                        f"  {rows[-1].method}: {rows[-1].cells()[2]} s, {rows[-1].closed}"
                    )
                    rows += run_hugin(clip, frames, work / "hugin", args.peer_timeout)
                    for row in rows[-2:]:
                        console.print(f"  {row.method}: {row.cells()[2]} s, {row.closed}")
                title = (
                    f"{clip.name} (f = {spec.focal:g} px, hfov {spec.hfov_deg:.2f}°, "
                    f"{clip.frames} frames)"
                )
                tables.append((title, rows))
                if args.keep:
                    keep_images(args.keep, clip, rows)
                console.print(rich_table(title, HEADER, [r.cells() for r in rows]))
                for row in rows:
                    for note in row.notes:
                        console.print(f"  [dim]{note}[/]")
                gc.collect()
                # one turn vs two: the first spec of the bundled panorama only
                if n_src == 0 and n_spec == 0:
                    two = replace(spec, label=f"{spec.label}, two turns", pan_deg=TWO_TURNS)
                    t0 = time.perf_counter()
                    clip2 = make_clip(src, two, tmp, args.video)
                    console.print(
                        f"[bold]{clip2.name}[/]: {clip2.frames} frames rendered in "
                        f"{time.perf_counter() - t0:.0f} s (memory check)"
                    )
                    for cache_mb in MEMORY_CACHES:
                        mem2 = measure_memory(clip2, tmp, args.peer_timeout * 2, cache_mb)
                        if mem2 is not None:
                            memory.append(mem2)
                    shutil.rmtree(clip2.folder, ignore_errors=True)
                shutil.rmtree(clip.folder / "frames", ignore_errors=True)

    console.print(
        rich_table("dmpano seconds per stage", STAGE_HEADER, [stage_cells(s) for s in stages])
    )
    console.print(
        rich_table("dmpano peak memory", MEMORY_HEADER, [memory_cells(m) for m in memory])
    )
    elapsed = time.perf_counter() - t_start
    console.print(f"total {elapsed:.0f} s")
    write_report(Report(facts, args, clips, tables, stages, memory, skipped, elapsed))
    console.print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
