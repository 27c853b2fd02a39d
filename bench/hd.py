"""Build a 1280x720 synthetic sweep and score its panorama against the true cylinder.

Usage: python bench/hd.py [PANORAMA|bundled] [--seed S] [--rounds N] [--work DIR]

Renders the sweep of ``bench/build.py``'s 1280x720 case (f = 1280, 3° a frame, at most 4°,
131 frames, bounded wobble ±1.5°, FFV1) from PANORAMA (default: the bundled
examplepano.jpg), builds it with the objects stage off (on: ``--objects``) and
``remeasure_rounds`` N
(default: the build's), and prints the focal length and
:func:`dmpano.mosaic.score.score_panorama`'s summary. A measurement, not a test.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2


def main() -> int:
    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.mosaic.score import score_panorama
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    ap = argparse.ArgumentParser(prog="bench/hd.py")
    ap.add_argument("panorama", nargs="?", default="bundled")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=None, help="remeasure_rounds")
    ap.add_argument("--work", type=Path, help="keep (and reuse) the sweep here")
    ap.add_argument(
        "--objects", action="store_true", help="with the objects stage (the default build)"
    )
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-hd-"))
    name = "bundled" if a.panorama == "bundled" else Path(a.panorama).stem
    d = work / f"hd_{name}_{a.seed}"
    if not (d / "truth.json").is_file():
        src = bundled_panorama() if a.panorama == "bundled" else a.panorama
        sweep = SweepConfig(
            width=1280,
            height=720,
            focal_px=1280.0,
            pan_speed_deg=3.0,
            max_pan_deg_per_frame=4.0,
            seed=a.seed,
        )
        write_sweep(src, d, sweep, force=True)
    cfg = BuildConfig(objects=ObjectsConfig(enabled=a.objects))
    if a.rounds is not None:
        cfg = replace(cfg, mosaic=replace(cfg.mosaic, remeasure_rounds=a.rounds))
    t = time.perf_counter()
    res = run_pipeline(open_frames(d / "sweep.mp4"), cfg)
    score = score_panorama(res.panorama, cv2.imread(str(d / "cylinder.png")))
    print(
        f"{d.name}: wraps {res.wraps}, focal {res.geometry.focal:.2f} px (true 1280); "
        f"{score.summary()} ({time.perf_counter() - t:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
