"""Open partial pans: the focal length, the turn and the span a build reports against the
truth.

Usage: python bench/open_pans.py [--work DIR]

Five pans of the bundled panorama that never close (90° and 120° and 180° right, 260° and
300° left), drifting tilt (8°) and roll (5°), pan steps of 0.5-3°, H.264 at 3.5 Mbit/s,
built with the objects stage off. Printed: the focal length's error; the turn between the
first and the last camera, solved and true (the sum of the angles between consecutive
optical axes); and the panorama's span beside a rule of thumb for it, the pan plus two
thirds of the field of view (the panorama holds each frame's central part, and more of
the first and the last frame: the rule is no truth, the turn and the focal length are).
The issue's target: both within 5 %. A measurement, not a test.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

CASES = ((90, 1, 0), (120, 1, 1), (180, 1, 2), (260, -1, 3), (300, -1, 4))


def main() -> int:
    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
    from dmpano.synth.truth import load_truth

    ap = argparse.ArgumentParser(prog="bench/open_pans.py")
    ap.add_argument("--work", type=Path, help="keep (and reuse) the sweeps here")
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-open-"))
    for pan, direction, seed in CASES:
        d = work / f"open_{pan}_{seed}"
        if not (d / "truth.json").is_file():
            cfg = SweepConfig(
                pan_deg=pan,
                overlap_deg=0,
                wobble="drift",
                tilt_deg=8.0,
                roll_deg=5.0,
                pan_direction=direction,
                seed=seed,
                pan_step_min_deg=0.5,
                pan_step_max_deg=3.0,
                max_pan_deg_per_frame=3.0,
            )
            write_sweep(bundled_panorama(), d, cfg, video="h264", bitrate="3.5M", force=True)
        truth = load_truth(d)
        res = run_pipeline(
            open_frames(d / "sweep.mp4"), BuildConfig(objects=ObjectsConfig(enabled=False))
        )
        geo = res.geometry
        hfov = math.degrees(2 * math.atan(truth.width / (2 * truth.focal[0])))
        span = abs(truth.yaw_deg[-1] - truth.yaw_deg[0]) + 2 / 3 * hfov
        # the turn between the first and the last camera, solved and true: the sum of the
        # angles between consecutive optical axes (the span's truth above is a rule of thumb)
        idx = [m.index for m in res.motions]
        solved = _turn(geo.rotations.v[:, :, 2])
        true = _turn(np.array([truth.R[i][2] for i in idx]))
        print(
            f"pan {pan}° {'R' if direction == 1 else 'L'}: wraps {geo.wraps}, focal "
            f"{100 * (geo.focal / truth.focal[0] - 1):+.2f} %, turn {solved:.1f}° vs "
            f"{true:.1f}° ({100 * (solved / true - 1):+.1f} %), span {geo.span_deg:.1f}° (rule of "
            f"thumb {span:.1f}°); {geo.extra['focal_source']}",
            flush=True,
        )
    return 0


def _turn(axes: np.ndarray) -> float:
    """Degrees turned along a sequence of optical axes (N, 3): the sum of the angles
    between consecutive ones."""
    dots = np.clip(np.sum(axes[1:] * axes[:-1], axis=1), -1.0, 1.0)
    return float(np.degrees(np.arccos(dots)).sum())


if __name__ == "__main__":
    raise SystemExit(main())
