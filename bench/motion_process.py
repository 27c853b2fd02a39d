"""``dmpano motion`` against ORB + RANSAC, each as a user runs it: a fresh process on the file.

Usage
-----
::

    python bench/motion_process.py [--work DIR] [--repeats 3]
                                   [--out bench/results/motion_process.md]

What it does
------------
Renders (or reuses, in ``--work``) the 247-frame 384x288 turn of the bundled panorama that
``dmpano synth bundled --pan 360 --overlap 9 --pan-speed 1.5`` writes (246 pairs, the
paper's Library length), as FFV1 and as H.264 at 3.5 Mbit/s, and times on each file, best
of ``--repeats``, each run in a fresh Python process (start-up, imports and decoding
included):

* decoding alone (OpenCV's reader over every frame);
* ``dmpano motion sweep.mp4 -o motion.json -q``;
* ORB + RANSAC (``bench/orb.py``, as in ``bench/motion.py``): OpenCV's reader, ORB
  (1000 features) detected once a frame, brute-force Hamming matching with cross-check and
  ``cv2.estimateAffinePartial2D(..., cv2.RANSAC)`` for each pair's similarity, written to
  a JSON file of ``to_prev`` matrices (this file run with ``--orb VIDEO OUT``).

Both motions are scored against the truth (mean and 95th percentile of the central-band
error, :func:`dmpano.motion.score.score_motion`). Both processes use OpenCV's default
threads. Nothing here asserts on time: it is a measurement, not a test.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_OUT = REPO / "bench/results/motion_process.md"

_DECODE = (
    "import sys, cv2\n"
    "cap = cv2.VideoCapture(sys.argv[1], cv2.CAP_FFMPEG)\n"
    "while cap.read()[0]:\n"
    "    pass\n"
)


def orb_motion(video: str, out: str) -> None:
    """The ORB + RANSAC pass over ``video`` (``bench/orb.py``), decoded by OpenCV's
    reader; ``to_prev`` of every frame written to ``out``."""
    import cv2

    from orb import orb_motions  # bench/orb.py (this script's folder)

    def frames():
        cap = cv2.VideoCapture(video, cv2.CAP_FFMPEG)
        while True:
            ok, image = cap.read()
            if not ok:
                return
            yield image

    est, failed = orb_motions(frames())
    Path(out).write_text(json.dumps({"to_prev": [m.tolist() for m in est], "failed": failed}))


def _best(cmd: list[str], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        best = min(best, time.perf_counter() - t)
    return best


def _sweep(work: Path, video: str) -> Path:
    d = work / f"library_{video}"
    if not (d / "truth.json").is_file():
        cmd = [sys.executable, "-m", "dmpano", "synth", "bundled", "-o", str(d), "--force"]
        cmd += ["--pan", "360", "--overlap", "9", "--pan-speed", "1.5", "--quiet"]
        cmd += ["--video", video] + (["--bitrate", "3.5M"] if video == "h264" else [])
        subprocess.run(cmd, check=True)
    return d


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/motion_process.py")
    ap.add_argument("--work", type=Path, help="keep (and reuse) the sweeps here")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--orb", nargs=2, metavar=("VIDEO", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.orb:
        orb_motion(*a.orb)
        return 0
    import numpy as np

    from dmpano.motion.score import score_motion, score_motion_json
    from dmpano.synth.truth import load_truth

    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-motion-process-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for video in ("ffv1", "h264"):
        d = _sweep(work, video)
        mp4 = str(d / "sweep.mp4")
        truth = load_truth(d / "truth.json")
        true = np.asarray(truth.to_prev)
        w, h = truth.width, truth.height
        dec = _best([sys.executable, "-c", _DECODE, mp4], a.repeats)
        mj = work / f"motion_{video}.json"
        # every pair, as ORB registers them (on this 1.5°-a-frame turn the frame stride
        # registers every frame anyway; said, so that a slower turn stays like for like)
        cmd = [sys.executable, "-m", "dmpano", "motion", mp4, "-o", str(mj), "-q"]
        ours = _best([*cmd, "--stride-frac", "0"], a.repeats)
        oj = work / f"orb_{video}.json"
        orb = _best([sys.executable, __file__, "--orb", mp4, str(oj)], a.repeats)
        s_ours = score_motion_json(json.loads(mj.read_text()), true, w, h)
        o = json.loads(oj.read_text())
        s_orb = score_motion(np.array(o["to_prev"]), true, w, h, o["failed"])
        pairs = len(true) - 1
        rows.append((video, pairs, dec, ours, orb, s_ours, s_orb))
        print(
            f"{video}: {pairs} pairs; decode {dec:.2f} s; dmpano motion {ours:.2f} s "
            f"({pairs / ours:.0f} pairs/s, {s_ours.mean:.3f} px mean); ORB + RANSAC {orb:.2f} s "
            f"({pairs / orb:.0f} pairs/s, {s_orb.mean:.3f} px mean); dmpano is "
            f"{orb / ours:.2f}x ORB's speed",
            flush=True,
        )
    lines = [
        "# `dmpano motion` against ORB + RANSAC, fresh processes on the file "
        "(`python bench/motion_process.py`)",
        "",
        "| sweep | pairs | decoding alone (s) | dmpano motion (s) | pairs/s | mean / p95 px | "
        "ORB + RANSAC (s) | pairs/s | mean / p95 px | speed vs ORB |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for video, pairs, dec, ours, orb, so, sb in rows:
        lines.append(
            f"| 384x288 {video} | {pairs} | {dec:.2f} | {ours:.2f} | {pairs / ours:.0f} | "
            f"{so.mean:.3f} / {so.p95:.3f} | {orb:.2f} | {pairs / orb:.0f} | "
            f"{sb.mean:.3f} / {sb.p95:.3f} | {orb / ours:.2f}x |"
        )
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
