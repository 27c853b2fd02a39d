"""Phone-sized video, built the way a user builds it: whole process, from the H.264 file.

Usage
-----
::

    python bench/phone.py [--work DIR] [--sizes 1080 2160] [--fps 30 60] [--objects]
                          [--frames N] [--out bench/results/phone.md]

What it does
------------
For each frame size (1920x1080, 3840x2160) and frame rate (30, 60 fps) it renders a
hand-held turn of the bundled panorama with :mod:`dmpano.synth` (f = the frame width,
a 55.6° lens; 390° of pan at 3°/frame at 30 fps and 1.5°/frame at 60 fps, i.e. the same
turn in the same 4.3 s, or with ``--frames N`` the turn over N frames, a slow pan whose
memory shows what the video's length costs; bounded wobble ±1.5°; H.264 at a phone's bit
rate, 16 Mbit/s at 1080p and 45 Mbit/s at 4K; no PNG frames,
``write_sweep(frames=False)``), then, in the same run and each in a fresh process:

* decoding alone: ``ffmpeg -threads 0 -i sweep.mp4 -f null -`` (Debian's ffmpeg, every
  core), and OpenCV's reader (``cv2.VideoCapture.read`` over every frame, what dmpano's
  reader costs before it shrinks the frames);
* ``dmpano build sweep.mp4 -o OUT --quiet`` (``--no-objects`` unless ``--objects``), timed
  with its peak resident memory (``getrusage`` of the child);

and scores the panorama against the true cylinder shrunk to the panorama's width (the build
reads frames of more than ``frame_max_side`` = 1600 px shrunk, so its panorama has that
resolution): the spread of the local offsets in panorama pixels and in the motion stage's
working pixels (frames of 1600 px are registered at 800), and the PSNR. The sweeps are kept
in ``--work`` (rendering a 4K turn takes minutes) and reused when present. Nothing here
asserts on time: it is a measurement, not a test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "bench/results/phone.md"
SIZES = {1080: (1920, 1080, "16M"), 2160: (3840, 2160, "45M")}
#: degrees of pan a frame at each frame rate: the same turn in the same time
PAN_STEP = {30: 3.0, 60: 1.5}


def _sweep(work: Path, size: int, fps: int, frames: int | None = None) -> Path:
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    w, h, rate = SIZES[size]
    d = work / (f"phone_{size}p{fps}" + (f"_{frames}f" if frames else ""))
    if not (d / "truth.json").is_file():
        # 390° of pan (SweepConfig's default) over the frames asked for
        step = PAN_STEP[fps] if frames is None else 390.0 / (frames - 1)
        cfg = SweepConfig(
            width=w,
            height=h,
            focal_px=float(w),
            fps=float(fps),
            pan_speed_deg=step,
            max_pan_deg_per_frame=step * 4 / 3,
            seed=3,
        )
        t = time.perf_counter()
        # no PNG frames: a 4K turn would keep 12 MB of them a frame
        write_sweep(
            bundled_panorama(), d, cfg, video="h264", bitrate=rate, force=True, frames=False
        )
        print(f"rendered {d.name} in {time.perf_counter() - t:.0f} s", flush=True)
    return d


def _wall(cmd: list[str]) -> float:
    """Run ``cmd`` in a fresh process; its wall time (s)."""
    t = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {p.stderr.strip()[-500:]}")
    return wall


_OPENCV_DECODE = (
    "import sys, cv2\n"
    "cap = cv2.VideoCapture(sys.argv[1])\n"
    "n = 0\n"
    "while cap.read()[0]:\n"
    "    n += 1\n"
    "print(n)\n"
)


def _score(bundle: Path, sweep: Path) -> dict:
    from dmpano.mosaic.score import score_panorama

    m = json.loads((bundle / "manifest.json").read_text(encoding="utf-8"))
    pano = cv2.imread(str(bundle / "panorama.jpg"))
    truth = cv2.imread(str(sweep / "cylinder.png"))
    k = pano.shape[1] / truth.shape[1]
    size = (pano.shape[1], round(truth.shape[0] * k))
    truth = cv2.resize(truth, size, interpolation=cv2.INTER_AREA)
    # a JPEG's uncovered black is not exactly 0 (as bench/accuracy.py)
    s = score_panorama(pano, truth, black_level=16)
    src = m["source"]
    return {
        "wraps": m["panorama"]["wraps"],
        "panorama": f"{pano.shape[1]}x{pano.shape[0]}",
        "read": f"{src['width']}x{src['height']}",
        "spread": s.spread,
        "psnr": s.psnr_db,
        "stages": m["build"]["seconds_per_stage"],
        "read_width": src["width"],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/phone.py")
    ap.add_argument("--work", type=Path, help="keep (and reuse) the sweeps here")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1080, 2160], choices=SIZES)
    ap.add_argument("--fps", type=int, nargs="+", default=[30, 60], choices=PAN_STEP)
    ap.add_argument("--objects", action="store_true", help="moving-object stage on")
    ap.add_argument(
        "--frames", type=int, help="the turn over this many frames (a slower pan), e.g. 900"
    )
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    from dmpano.motion import MotionConfig
    from dmpano.motion.pair import working_size

    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-phone-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for size in a.sizes:
        for fps in a.fps:
            d = _sweep(work, size, fps, a.frames)
            video = d / "sweep.mp4"
            frames = len(json.loads((d / "truth.json").read_text())["frames"])
            ff = _wall(
                ["ffmpeg", "-v", "error", "-threads", "0", "-i", str(video), "-f", "null", "-"]
            )
            ocv = _wall([sys.executable, "-c", _OPENCV_DECODE, str(video)])
            out = work / f"{d.name}_bundle"
            cmd = [sys.executable, "-m", "dmpano", "build", str(video), "-o", str(out)]
            cmd += ["--force", "--quiet"] + ([] if a.objects else ["--no-objects"])
            # the peak of this child alone: getrusage's children maximum only grows, so
            # each build runs under a fresh Python that reports its own
            wrapped = [
                sys.executable,
                "-c",
                "import resource, subprocess, sys\n"
                "subprocess.run(sys.argv[1:], check=True)\n"
                "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)",
                *cmd,
            ]
            t = time.perf_counter()
            p = subprocess.run(wrapped, capture_output=True, text=True, check=False)
            wall = time.perf_counter() - t
            if p.returncode != 0:
                raise RuntimeError(f"dmpano build failed: {p.stderr.strip()[-800:]}")
            peak_mb = int(p.stdout.split()[-1]) / 1024.0
            s = _score(out, d)
            rw = s["read_width"]
            work_w = working_size(rw, rw, MotionConfig().work_max_side, whole=True)[0]
            row = {
                "sweep": f"{size}p{fps}",
                "frames": frames,
                "ffmpeg_s": ff,
                "opencv_s": ocv,
                "build_s": wall,
                "fps": frames / wall,
                "vs_decode": wall / ocv,
                "peak_mb": peak_mb,
                "spread_work": s["spread"] * work_w / rw,
                **s,
            }
            rows.append(row)
            stages = ", ".join(f"{k} {v:.1f}" for k, v in s["stages"].items())
            print(
                f"{row['sweep']}: {frames} frames, decode {ff:.2f} s (ffmpeg) / {ocv:.2f} s "
                f"(OpenCV), build {wall:.1f} s = {row['fps']:.1f} frames/s "
                f"({row['vs_decode']:.1f}x OpenCV's decode), peak {peak_mb:.0f} MiB; "
                f"read at {s['read']}, panorama {s['panorama']}, closed {s['wraps']}, "
                f"spread {s['spread']:.2f} px ({row['spread_work']:.2f} working px), "
                f"PSNR {s['psnr']:.1f} dB [{stages}]",
                flush=True,
            )
    lines = [
        "# Phone-sized H.264 sweeps, whole process (`python bench/phone.py`)",
        "",
        "| sweep | frames | decode: ffmpeg / OpenCV (s) | dmpano build (s) | frames/s | "
        "x OpenCV decode | peak MiB | panorama | spread px (working px) | PSNR dB |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sweep']} | {r['frames']} | {r['ffmpeg_s']:.2f} / {r['opencv_s']:.2f} | "
            f"{r['build_s']:.1f} | {r['fps']:.1f} | {r['vs_decode']:.1f} | "
            f"{r['peak_mb']:.0f} | {r['panorama']} | {r['spread']:.2f} "
            f"({r['spread_work']:.2f}) | {r['psnr']:.1f} |"
        )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
