"""Benchmark of inter-frame motion: dmpano against OpenCV baselines on the same frame pairs.

Usage
-----
::

    python bench/motion.py [--quick] [--out bench/results/motion.md] [--video {ffv1,mp4v}]
                           [--repeats N] [--max-repeat-seconds S]

What it does, in one process
----------------------------
1. Renders synthetic hand-held sweeps with :mod:`dmpano.synth` (pan about 2 deg a frame, at
   most 2.5, tilt and roll wobble 1.5 deg, sensor noise sigma 2, one sprite) from the
   bundled panorama and, when present, from ``../shared/data/panoramas/puydesancy.jpg``, at
   384x288 (f = 384) and 1280x720 (f = 1280, the same field of view), writes each to a
   temporary folder with :func:`dmpano.synth.write_sweep` and reads the frames back from
   its ``sweep.mp4`` through :func:`dmpano.io.open_frames`, as a user's video would be.
2. Registers every consecutive pair with dmpano (default, the paper baseline, and each
   improvement switch toggled on its own) and with OpenCV baselines (phase correlation,
   ORB + RANSAC similarity, ECC affine from the identity and from phase correlation).
   Every method yields a 3x3 ``to_prev`` per pair (current -> previous pixel), scored with
   :func:`dmpano.motion.score.score_motion` (central-band error) against the exact truth.
   A baseline pair that raises ``cv2.error`` or yields no motion counts as failed, gets the
   identity, and stays in the error statistics.
3. Checks that dmpano's memory stays flat: :func:`dmpano.motion.estimate_motion` over a
   lazily rendered generator of N and of 4N frames (tracemalloc peak and peak RSS).
4. Prints a rich table per frame size and writes the Markdown report to ``--out``.

Timing is single-core: ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` are set to 1 before
numpy is imported and ``cv2.setNumThreads(1)``. Each method's time is the best of up to
``--repeats`` runs over the whole sequence (frames already decoded, in memory); a method
whose single run exceeds ``--max-repeat-seconds`` is not repeated. Nothing here asserts
on time: this is a measurement, not a test.
"""

# ruff: noqa: E402  (the thread limits must be set before numpy is imported)
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import dataclasses
import gc
import hashlib
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from dmpano.io import open_frames
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.motion.score import MotionScore, band_errors, score_motion
from dmpano.synth import (
    Equirect,
    SweepConfig,
    SweepFrame,
    bundled_panorama,
    load_panorama,
    render_sweep,
    write_sweep,
)
from orb import ORB_FEATURES, orb_motions  # bench/orb.py (this script's folder)

cv2.setNumThreads(1)

REPO = Path(__file__).resolve().parents[1]
SHARED_PANORAMAS = REPO.parent / "shared/data/panoramas"
DEFAULT_OUT = REPO / "bench/results/motion.md"

#: (width, height, focal) of the two frame sizes: the same field of view
SIZES = ((384, 288, 384.0), (1280, 720, 1280.0))
#: frames per sweep at each size, normal and --quick
FRAMES = {384: 120, 1280: 60}
QUICK_FRAMES = {384: 40, 1280: 20}
#: the registration issue's conditions
PAN_SPEED_DEG = 2.0
ISSUE = dict(
    pan_speed_deg=PAN_SPEED_DEG,
    max_pan_deg_per_frame=2.5,
    tilt_deg=1.5,
    roll_deg=1.5,
    noise_sigma=2.0,
    n_sprites=1,
    overlap_deg=0.0,
)
#: dmpano's switches, each flipped on its own (to the paper's value, or on for predict)
SWITCHES = (
    ("predict", True),
    ("subpixel", False),
    ("hard_reject", False),
    ("direct_refine", False),
    ("aperture", False),
    ("inherit_textured", False),
    ("refine_cycles", 2),
    ("match_finest_level", 0),
)
ECC_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-5)
ECC_GAUSS = 5
#: a dmpano pair whose band error exceeds this is listed in the report
BAD_PAIR_PX = 1.0


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class Source:
    """A panorama to render sweeps from.

    Attributes
    ----------
    name : str
    path : Path
    seed : int
        Seed of the camera path (the same path at both sizes).
    """

    name: str
    path: Path
    seed: int


@dataclass
class Clip:
    """Decoded frames of one sweep and their exact motion.

    Attributes
    ----------
    name : str
        ``"<panorama>@<W>x<H>"``.
    frames : list of ndarray, shape (H, W, 3), uint8 BGR
    truth : ndarray, shape (N, 3, 3)
        True ``to_prev`` of every frame (frame 0's is the identity).
    width, height : int
    """

    name: str
    frames: list[np.ndarray]
    truth: np.ndarray
    width: int
    height: int

    @property
    def pairs(self) -> int:
        return len(self.frames) - 1


def sources() -> list[Source]:
    """The bundled panorama and, when the shared data is there, puydesancy.jpg."""
    out = [Source("examplepano", bundled_panorama(), seed=1)]
    puy = SHARED_PANORAMAS / "puydesancy.jpg"
    if puy.is_file():
        out.append(Source("puydesancy", puy, seed=2))
    return out


def sweep_config(width: int, height: int, focal: float, n_frames: int, seed: int) -> SweepConfig:
    """A sweep of exactly ``n_frames`` frames under the issue's conditions."""
    return SweepConfig(
        width=width,
        height=height,
        focal_px=focal,
        pan_deg=(n_frames - 1) * PAN_SPEED_DEG,
        seed=seed,
        **ISSUE,
    )


def load_sequence(
    src: Source, size: tuple[int, int, float], n_frames: int, tmp: Path, video: str
) -> Clip:
    """Write a sweep to ``tmp`` and read its frames back from ``sweep.mp4``.

    Parameters
    ----------
    src : Source
    size : (width, height, focal)
    n_frames : int
    tmp : Path
        Scratch folder (the sweep folder is created inside it).
    video : {"ffv1", "mp4v"}
        Codec of the video (lossless FFV1 or lossy MPEG-4 part 2).

    Returns
    -------
    Clip
    """
    w, h, f = size
    out = tmp / f"{src.name}-{w}x{h}"
    cfg = sweep_config(w, h, f, n_frames, src.seed)
    truth = write_sweep(src.path, out, cfg, video=video, verify_video=False, cylinder=False)
    with open_frames(out / "sweep.mp4") as frames:
        images = [fr.image for fr in frames]
    if len(images) != truth.n_frames:
        raise RuntimeError(f"{out}/sweep.mp4 gave {len(images)} frames, truth has {truth.n_frames}")
    return Clip(f"{src.name}@{w}x{h}", images, np.asarray(truth.to_prev), w, h)


# --------------------------------------------------------------------------- methods

#: a method maps the frames of a sequence to (to_prev of every frame (N, 3, 3), failed pairs)
Runner = Callable[[Sequence[np.ndarray]], tuple[np.ndarray, int]]


@dataclass(frozen=True)
class Method:
    """A registration method under test.

    Attributes
    ----------
    name : str
    run : Runner
    dmpano : bool
        Whether it is a dmpano configuration (its bad pairs are listed in the report).
    """

    name: str
    run: Runner
    dmpano: bool = False


def _grey(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _affine3(m: np.ndarray) -> np.ndarray:
    """A 2x3 affine as a 3x3 float64 matrix."""
    return np.vstack([np.asarray(m, np.float64).reshape(2, 3), [0.0, 0.0, 1.0]])


def _translation(dx: float, dy: float) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def dmpano_runner(config: MotionConfig) -> Runner:
    """The whole streaming :func:`estimate_motion` call (each frame prepared once)."""

    def run(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
        motions = list(estimate_motion(frames, config))
        est = np.array([m.result.to_prev for m in motions], dtype=np.float64)
        return est, sum(not m.result.ok for m in motions[1:])

    return run


def phase_shift(prev: np.ndarray, cur: np.ndarray, window: np.ndarray) -> tuple[np.ndarray, float]:
    """``to_prev`` as a pure translation from ``cv2.phaseCorrelate(prev, cur)``.

    OpenCV returns the shift ``d`` of ``src2`` relative to ``src1``: ``cur(x) ~ prev(x - d)``,
    so a current pixel ``x`` is at ``x - d`` in the previous frame: ``to_prev = T(-d)``.
    Verified against the truth on the first pair of every sequence (see :func:`sign_checks`):
    panning right moves the content left, ``d_x < 0``, and ``T(-d)`` is the one that fits.

    Returns
    -------
    (ndarray (3, 3), float)
        The motion and the peak response in [0, 1].
    """
    (dx, dy), response = cv2.phaseCorrelate(prev, cur, window)
    return _translation(-dx, -dy), float(response)


def phase_runner(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """Phase correlation of grey float32 frames with a Hanning window (translation only).

    Each frame is converted once; the window is built once per sequence.
    """
    h, w = frames[0].shape[:2]
    window = cv2.createHanningWindow((w, h), cv2.CV_32F)
    est = np.tile(np.eye(3), (len(frames), 1, 1))
    failed = 0
    prev = None
    for t, image in enumerate(frames):
        cur = _grey(image).astype(np.float32)
        if prev is not None:
            try:
                est[t] = phase_shift(prev, cur, window)[0]
            except cv2.error:
                failed += 1
        prev = cur
    return est, failed


def orb_runner(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """ORB features + Hamming cross-check matching + RANSAC similarity (``bench/orb.py``)."""
    est, failed = orb_motions(frames)
    return np.array(est, np.float64), failed


def ecc_warp(prev: np.ndarray, cur: np.ndarray, init: np.ndarray) -> np.ndarray:
    """``cv2.findTransformECC`` (MOTION_AFFINE, full resolution, no pyramid).

    ECC maximises the correlation of ``template(x)`` with ``input(W x)``: its warp maps
    template pixels to input pixels. With the current frame as template and the previous
    as input, ``W`` maps current -> previous, i.e. it is ``to_prev`` (verified on the first
    pair of every sequence, see :func:`sign_checks`).

    Parameters
    ----------
    prev, cur : ndarray, float32 grey
    init : ndarray, shape (3, 3)
        Initial ``to_prev``.

    Raises
    ------
    cv2.error
        When ECC does not converge.
    """
    warp = np.asarray(init, np.float32)[:2].copy()
    _, warp = cv2.findTransformECC(
        cur, prev, warp, cv2.MOTION_AFFINE, ECC_CRITERIA, None, ECC_GAUSS
    )
    return _affine3(warp)


def ecc_runner(init_from_phase: bool) -> Runner:
    """ECC affine from the identity or from the phase-correlation translation."""

    def run(frames: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
        h, w = frames[0].shape[:2]
        window = cv2.createHanningWindow((w, h), cv2.CV_32F) if init_from_phase else None
        est = np.tile(np.eye(3), (len(frames), 1, 1))
        failed = 0
        prev = None
        for t, image in enumerate(frames):
            cur = _grey(image).astype(np.float32)
            if prev is not None:
                try:
                    init = phase_shift(prev, cur, window)[0] if init_from_phase else np.eye(3)
                    est[t] = ecc_warp(prev, cur, init)
                except cv2.error:
                    failed += 1
            prev = cur
        return est, failed

    return run


def methods() -> list[Method]:
    """Every method, in table order."""
    # every pair is scored against the truth's pair: no frame stride (the pipeline's
    # default, which registers a slow pan every few frames)
    default = MotionConfig(stride_frac=0.0)
    out = [
        Method("dmpano default", dmpano_runner(default), dmpano=True),
        Method("dmpano paper baseline", dmpano_runner(MotionConfig.paper()), dmpano=True),
    ]
    for name, value in SWITCHES:
        cfg = dataclasses.replace(default, **{name: value})
        out.append(Method(f"dmpano default, {name}={value}", dmpano_runner(cfg), dmpano=True))
    out += [
        Method("cv2.phaseCorrelate (Hanning, translation)", phase_runner),
        Method(f"ORB {ORB_FEATURES} + BF Hamming + RANSAC similarity", orb_runner),
        Method("cv2.findTransformECC affine, identity init", ecc_runner(False)),
        Method("cv2.findTransformECC affine, phaseCorrelate init", ecc_runner(True)),
    ]
    return out


# --------------------------------------------------------------------------- measuring


@dataclass
class Run:
    """One method on one sequence.

    Attributes
    ----------
    seconds : float
        Best wall time over the repeats.
    repeats : int
    errors : ndarray, shape (N - 1,)
        Band error of every pair, pixels.
    failed : int
    """

    seconds: float
    repeats: int
    errors: np.ndarray
    failed: int


def measure(method: Method, seq: Clip, repeats: int, max_repeat_seconds: float) -> Run:
    """Time ``method`` on ``seq`` (best of up to ``repeats``) and score its last run."""
    best = float("inf")
    done = 0
    est, failed = None, 0
    while done < repeats:
        t0 = time.perf_counter()
        est, failed = method.run(seq.frames)
        dt = time.perf_counter() - t0
        best = min(best, dt)
        done += 1
        if dt > max_repeat_seconds:
            break
    score = score_motion(est, seq.truth, seq.width, seq.height, failed)
    return Run(best, done, score.errors, failed)


@dataclass
class SignCheck:
    """Band error on the first pair of a sequence under both readings of a baseline."""

    sequence: str
    method: str
    used: float
    opposite: float

    @property
    def ok(self) -> bool:
        return self.used < self.opposite


def sign_checks(seq: Clip) -> list[SignCheck]:
    """Score the chosen and the opposite convention of phaseCorrelate and ECC on pair 1.

    phaseCorrelate: ``T(-d)`` (used) against ``T(+d)``. ECC: ``W`` as ``to_prev`` (used)
    against ``W^-1``; ECC is started from phase correlation so that it converges at
    either size.
    """
    prev, cur = (_grey(seq.frames[i]).astype(np.float32) for i in (0, 1))
    window = cv2.createHanningWindow((seq.width, seq.height), cv2.CV_32F)

    def err(m: np.ndarray) -> float:
        return float(band_errors(np.stack([np.eye(3), m]), seq.truth[:2], seq.width, seq.height)[0])

    pc, _ = phase_shift(prev, cur, window)
    out = [SignCheck(seq.name, "phaseCorrelate", err(pc), err(np.linalg.inv(pc)))]
    try:
        w = ecc_warp(prev, cur, pc)
        out.append(SignCheck(seq.name, "findTransformECC", err(w), err(np.linalg.inv(w))))
    except cv2.error:
        out.append(SignCheck(seq.name, "findTransformECC", float("nan"), float("nan")))
    return out


@dataclass
class MemoryRun:
    """dmpano's memory over a lazily rendered sweep of ``frames`` frames.

    Attributes
    ----------
    frames : int
    tracemalloc_peak_mib : float
        Peak of Python and numpy allocations traced during the run.
    rss_start_mib, rss_peak_mib : float or None
        Resident set size before the run and its high-water mark during the run (the
        mark is reset through ``/proc/self/clear_refs`` first; None where that fails).
    mean_px : float
        Mean band error of the run (it did register the frames).
    failed : int
    """

    frames: int
    tracemalloc_peak_mib: float
    rss_start_mib: float | None
    rss_peak_mib: float | None
    mean_px: float
    failed: int


def _status_mib(key: str) -> float | None:
    """A ``kB`` field of ``/proc/self/status`` in MiB (None when unavailable)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _reset_peak_rss() -> bool:
    """Reset this process's RSS high-water mark (Linux: write 5 to /proc/self/clear_refs)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def memory_run(panorama: Equirect, n_frames: int, seed: int = 1) -> MemoryRun:
    """Run :func:`estimate_motion` over a generator of ``n_frames`` rendered frames.

    The panorama is loaded and the camera path planned before measuring; frames are
    rendered one at a time as the generator is consumed and nothing is kept but running
    sums, so what is measured is what registration (and rendering one frame) needs.
    """
    w, h, f = SIZES[0]
    sweep = render_sweep(panorama, sweep_config(w, h, f, n_frames, seed))
    truth = sweep.truth.to_prev

    def frames() -> Iterator[SweepFrame]:
        for t in range(len(sweep)):
            yield sweep[t]

    total, count, failed = 0.0, 0, 0
    gc.collect()
    rss_start = _status_mib("VmRSS")
    reset = _reset_peak_rss()
    tracemalloc.start()
    try:
        for fm in estimate_motion(frames(), MotionConfig(stride_frac=0.0)):
            if fm.index == 0:
                continue
            pair = np.stack([np.eye(3), fm.result.to_prev])
            total += float(band_errors(pair, np.stack([np.eye(3), truth[fm.index]]), w, h)[0])
            count += 1
            failed += not fm.result.ok
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    rss_peak = _status_mib("VmHWM") if reset else None
    return MemoryRun(len(sweep), peak / 2**20, rss_start, rss_peak, total / max(1, count), failed)


# --------------------------------------------------------------------------- reporting


@dataclass
class Row:
    """A method's results pooled over the sequences of one size."""

    method: Method
    runs: dict[str, Run] = field(default_factory=dict)

    def pooled(self) -> tuple[float, MotionScore, int]:
        """(pairs per second, score over all pairs, largest repeat count)."""
        errors = np.concatenate([r.errors for r in self.runs.values()])
        seconds = sum(r.seconds for r in self.runs.values())
        failed = sum(r.failed for r in self.runs.values())
        rep = max(r.repeats for r in self.runs.values())
        return len(errors) / seconds, MotionScore(errors, failed), rep


HEADER = ("method", "pairs/s", "mean px", "p95 px", "max px", "failed pairs")


def _cells(pps: float, score: MotionScore) -> list[str]:
    return [
        f"{pps:.1f}",
        f"{score.mean:.3f}",
        f"{score.p95:.3f}",
        f"{score.max:.3f}",
        f"{score.failed} / {len(score.errors)}",
    ]


def markdown_table(rows: list[tuple[str, list[str]]]) -> str:
    """A Markdown table of ``(method, cells)`` rows under :data:`HEADER`."""
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "|".join(["---"] + ["---:"] * 5) + "|"]
    lines += ["| " + " | ".join([name, *cells]) + " |" for name, cells in rows]
    return "\n".join(lines)


def rich_table(title: str, rows: list[tuple[str, list[str]]]) -> Table:
    """The same rows as a rich table."""
    table = Table(title=title)
    table.add_column(HEADER[0])
    for col in HEADER[1:]:
        table.add_column(col, justify="right")
    for name, cells in rows:
        table.add_row(name, *cells)
    return table


#: the sources whose content the measurement depends on (relative to src/dmpano)
MEASURED_CODE = ("motion", "synth", "io", "geometry.py", "errors.py")


def code_fingerprint() -> str:
    """Git HEAD, uncommitted changes, and a hash of the measured dmpano sources.

    dmpano is imported when this script starts, so the hash of :data:`MEASURED_CODE`
    (taken at the same time) identifies the code that was measured even while the tree
    is being edited.
    """
    src = REPO / "src/dmpano"
    digest = hashlib.sha256()
    paths = []
    for name in MEASURED_CODE:
        p = src / name
        paths += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    for path in paths:
        if path.is_file():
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
    specs = [f"src/dmpano/{name}" for name in MEASURED_CODE]
    dirty = " + uncommitted changes" if git("status", "--porcelain", "--", *specs) else ""
    where = "src/dmpano/{" + ",".join(MEASURED_CODE) + "}"
    return f"git {head}{dirty}; sha256 of {where} {digest.hexdigest()[:12]}"


def machine_facts() -> list[str]:
    """CPU, core count, load and library versions, one fact a line."""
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
        f"CPU: {cpu} ({os.cpu_count()} logical cores visible; load average {load} at start)",
        "Threads: one core: OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=1 set before numpy import, "
        f"cv2.setNumThreads(1) (cv2.getNumThreads() = {cv2.getNumThreads()})",
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}",
    ]


MEMORY_HEADER = (
    "frames",
    "tracemalloc peak MiB",
    "RSS before MiB",
    "peak RSS during run MiB",
    "mean px",
    "failed pairs",
)


def memory_cells(m: MemoryRun) -> list[str]:
    """The cells of a memory row under :data:`MEMORY_HEADER`."""

    def mib(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.0f}"

    return [
        str(m.frames),
        f"{m.tracemalloc_peak_mib:.1f}",
        mib(m.rss_start_mib),
        mib(m.rss_peak_mib),
        f"{m.mean_px:.3f}",
        str(m.failed),
    ]


def bad_pairs(seq_name: str, run: Run, limit: int = 12) -> str | None:
    """One line listing the pairs of a dmpano run whose error exceeds :data:`BAD_PAIR_PX`."""
    idx = np.flatnonzero(run.errors > BAD_PAIR_PX)
    if not len(idx):
        return None
    worst = idx[np.argsort(-run.errors[idx])][:limit]
    items = ", ".join(f"{t + 1}: {run.errors[t]:.2f}" for t in sorted(worst))
    more = f" (and {len(idx) - len(worst)} more)" if len(idx) > len(worst) else ""
    return f"{seq_name}: {len(idx)} pairs > {BAD_PAIR_PX:g} px, frame: px = {items}{more}"


# --------------------------------------------------------------------------- main


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer frames and repeats")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="Markdown report path")
    p.add_argument(
        "--video",
        choices=("ffv1", "mp4v"),
        default="ffv1",
        help="codec of the sweep video the frames are read back from (ffv1 = lossless)",
    )
    p.add_argument("--repeats", type=int, default=None, help="timing repeats (default 3, quick 2)")
    p.add_argument(
        "--max-repeat-seconds",
        type=float,
        default=20.0,
        help="do not repeat a method whose single run took longer than this",
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit status (0 unless something crashed)."""
    args = parse_args(argv)
    console = Console(width=None if sys.stdout.isatty() else 132)
    t_start = time.perf_counter()
    repeats = args.repeats or (2 if args.quick else 3)
    n_frames = QUICK_FRAMES if args.quick else FRAMES
    facts = machine_facts()
    for fact in facts:
        console.print(fact)

    # memory first, while the process is small
    mem_n = 20 if args.quick else 60
    console.print(f"[bold]memory[/] estimate_motion over {mem_n} and {4 * mem_n} lazy frames")
    panorama = load_panorama(bundled_panorama())
    memory = [memory_run(panorama, mem_n), memory_run(panorama, 4 * mem_n)]
    del panorama

    srcs = sources()
    all_methods = methods()
    tables: list[tuple[str, list[tuple[str, list[str]]]]] = []
    details: list[tuple[str, list[tuple[str, list[str]]]]] = []
    checks: list[SignCheck] = []
    bad: list[tuple[str, str]] = []
    with tempfile.TemporaryDirectory(prefix="dmpano-bench-") as tmp:
        for size in SIZES:
            w, h, f = size
            rows = [Row(m) for m in all_methods]
            for src in srcs:
                t0 = time.perf_counter()
                seq = load_sequence(src, size, n_frames[w], Path(tmp), args.video)
                console.print(
                    f"[bold]{seq.name}[/]: {len(seq.frames)} frames from sweep.mp4 "
                    f"({args.video}) in {time.perf_counter() - t0:.1f} s"
                )
                checks += sign_checks(seq)
                seq_rows = []
                for row in rows:
                    run = measure(row.method, seq, repeats, args.max_repeat_seconds)
                    row.runs[seq.name] = run
                    score = MotionScore(run.errors, run.failed)
                    seq_rows.append((row.method.name, _cells(seq.pairs / run.seconds, score)))
                    console.print(
                        f"  {row.method.name}: {run.seconds:.2f} s (best of {run.repeats}), "
                        f"{score.summary()}"
                    )
                    if row.method.dmpano and (line := bad_pairs(seq.name, run)):
                        bad.append((row.method.name, line))
                details.append((seq.name, seq_rows))
                del seq
            title = f"{w}x{h}, f = {f:g} px, {len(srcs)} sweep(s) x {n_frames[w] - 1} pairs"
            table_rows = []
            for row in rows:
                pps, score, _ = row.pooled()
                table_rows.append((row.method.name, _cells(pps, score)))
            tables.append((title, table_rows))
            console.print(rich_table(title, table_rows))

    elapsed = time.perf_counter() - t_start
    mem_table = Table(title="memory: estimate_motion over a lazily rendered 384x288 sweep")
    for col in MEMORY_HEADER:
        mem_table.add_column(col, justify="right")
    for m in memory:
        mem_table.add_row(*memory_cells(m))
    console.print(mem_table)
    for c in checks:
        verdict = "confirmed" if c.ok else "[red]WRONG[/]"
        console.print(
            f"sign check {c.sequence} {c.method}: used {c.used:.3f} px, "
            f"opposite {c.opposite:.3f} px -> {verdict}"
        )
    for name, line in bad:
        console.print(f"[yellow]{name}[/] {line}")
    console.print(f"total {elapsed:.0f} s")

    report = Report(facts, repeats, n_frames, srcs, tables, details, memory, checks, bad, elapsed)
    write_report(report, args)
    console.print(f"wrote {args.out}")
    return 0


@dataclass
class Report:
    """Everything the Markdown report shows."""

    facts: list[str]
    repeats: int
    n_frames: dict[int, int]
    sources: list[Source]
    tables: list[tuple[str, list[tuple[str, list[str]]]]]
    details: list[tuple[str, list[tuple[str, list[str]]]]]
    memory: list[MemoryRun]
    checks: list[SignCheck]
    bad: list[tuple[str, str]]
    elapsed: float


def write_report(r: Report, args: argparse.Namespace) -> None:
    """Write the Markdown report to ``args.out``."""
    md = ["# Motion benchmark", ""]
    md += [f"- {fact}" for fact in r.facts]
    md += [
        f"- Command: `{' '.join(['python bench/motion.py', *sys.argv[1:]])}`",
        f"- Sweeps: {', '.join(s.name for s in r.sources)}; pan {PAN_SPEED_DEG:g} deg/frame on "
        "average (at most 2.5), tilt and roll wobble 1.5 deg, noise sigma 2, one sprite; "
        f"frames read back from sweep.mp4 ({args.video}); "
        + ", ".join(f"{n} frames at width {w}" for w, n in r.n_frames.items()),
        f"- Timing: best of up to {r.repeats} runs over each whole sequence (frames decoded in "
        f"memory; grey conversion and per-frame preparation included), single run only when "
        f"it took more than {args.max_repeat_seconds:g} s; pairs/s = all pairs / sum of best "
        "times over the sweeps. Errors: central-band error (dmpano.motion.score) of every "
        "pair, pooled over the sweeps; failed pairs get the identity and count in the stats.",
        "- ORB: features detected and described once per frame and cached for the next pair "
        "(as dmpano prepares each frame once). ECC: MOTION_AFFINE at full resolution, "
        "criteria (COUNT|EPS, 50, 1e-5), gaussFiltSize 5; the phaseCorrelate-initialised row "
        "includes the phase correlation's time.",
        f"- Total run time: {r.elapsed:.0f} s",
        "",
    ]
    for title, rows in r.tables:
        md += [f"## {title}", "", markdown_table(rows), ""]
    md += ["## Memory flatness (dmpano default, 384x288, frames rendered lazily)", ""]
    md += ["| " + " | ".join(MEMORY_HEADER) + " |", "|" + "|".join(["---:"] * 6) + "|"]
    md += ["| " + " | ".join(memory_cells(m)) + " |" for m in r.memory]
    md += ["", "## Sign checks (band error on the first pair, px)", ""]
    md += ["| sequence | baseline | used convention | opposite | verdict |"]
    md += ["|---|---|---:|---:|---|"]
    md += [
        f"| {c.sequence} | {c.method} | {c.used:.3f} | {c.opposite:.3f} | "
        f"{'confirmed' if c.ok else 'WRONG'} |"
        for c in r.checks
    ]
    md += ["", f"## dmpano pairs with band error > {BAD_PAIR_PX:g} px", ""]
    md += [f"- {name}: {line}" for name, line in r.bad] or ["- none"]
    md += ["", "## Per sweep", ""]
    for name, rows in r.details:
        md += [f"### {name}", "", markdown_table(rows), ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(md), encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main())
