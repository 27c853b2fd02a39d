"""Score a build (or a ``motion.json``) against the truth of a synthetic sweep: the last
step of `make demo`; or build and score the hard hand-held family.

Usage: python bench/accuracy.py SWEEP_DIR BUNDLE_DIR_OR_MOTION_JSON
       python bench/accuracy.py --hard N [--seed0 S] [--video CODEC] [--bitrate RATE]
                                [--keep DIR [--reuse]] [--only I ...] [--no-objects]

Prints the registration error over the central band against the true motion and, for a
bundle, the panorama against the true cylinder (spread of local offsets, PSNR, wrap).
Exits non-zero when the registration targets (mean <= 0.1 px, p95 <= 0.3 px, max <= 3 px)
or the panorama bounds the tests hold it to (the turn closed, spread <= 2 px,
PSNR >= 25 dB, wrap within 1.5 px) are missed.

``--hard N`` renders the first N sweeps of :func:`dmpano.synth.hard_family` (drifting
tilt and roll, 0.5-4.5°/frame, 360-370°, alternately right and left; sweep i from
``HARD_PANORAMAS[i % 3]`` in ``../shared/data/panoramas``, the bundled copy standing in
for a missing examplepano.jpg), writes each as H.264 at 3.5 Mbit/s (``--video``,
``--bitrate``), runs :func:`dmpano.pipeline.run_pipeline` on the video and scores the
panorama against the true cylinder, and the vertical's error (:func:`level_error_deg`).
One line per sweep, then a summary against the issue's targets (every sweep closes
360°, median spread <= 0.5 px and none above 1 px, PSNR >= 30 dB, focal within 0.5 %);
exits non-zero when one is missed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from dmpano.mosaic.score import score_panorama
from dmpano.motion.score import score_motion_json
from dmpano.synth.truth import load_truth

SHARED_PANORAMAS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "panoramas"


def hard_panorama(i: int) -> Path:
    """The panorama of hard sweep ``i``: ``HARD_PANORAMAS[i % 3]`` of the shared data."""
    from dmpano.synth import HARD_PANORAMAS, bundled_panorama

    name = HARD_PANORAMAS[i % len(HARD_PANORAMAS)]
    path = SHARED_PANORAMAS / name
    if not path.is_file() and name == "examplepano.jpg":
        return bundled_panorama()
    if not path.is_file():
        raise SystemExit(f"accuracy: {path} not found (the shared panoramas live beside the repo)")
    return path


def level_error_deg(res, truth) -> float:
    """How far (degrees) the panorama's vertical is from the true one: the truth's up
    direction seen through every frame's true camera and brought into the panorama's world
    by its solved one, averaged (nan without the rotation model). The score's one global
    rotation of the sphere hides this tilt; the panorama shows it as a horizon that rises
    and falls once a turn."""
    model = res.geometry.rotations
    if model is None:
        return float("nan")
    index = np.array([m.index for m in res.motions])
    up = np.array([0.0, -1.0, 0.0])
    seen = np.einsum("kij,kj->ki", np.asarray(model.v), np.asarray(truth.R)[index] @ up)
    mean = seen.mean(axis=0)
    return float(np.degrees(np.arccos(np.clip(mean @ up / np.linalg.norm(mean), -1.0, 1.0))))


def hard(argv: list[str]) -> int:
    """``--hard N``: build and score the hard family (see the module docstring)."""
    from dmpano.io import open_frames
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import hard_family, write_sweep

    ap = argparse.ArgumentParser(prog="bench/accuracy.py --hard")
    ap.add_argument("--hard", type=int, required=True, metavar="N")
    ap.add_argument("--seed0", type=int, default=1000)
    ap.add_argument("--video", choices=("h264", "mp4v", "ffv1"), default="h264")
    ap.add_argument("--bitrate", default="3.5M", help="with --video h264 (default 3.5M)")
    ap.add_argument("--keep", type=Path, help="keep the sweeps and panoramas here")
    ap.add_argument(
        "--reuse",
        action="store_true",
        help="with --keep: build the sweeps already rendered there instead of rendering again",
    )
    ap.add_argument("--only", type=int, nargs="+", metavar="I", help="only these sweeps")
    ap.add_argument(
        "--no-objects",
        action="store_true",
        help="moving-object stage off (the family has no movers: what it finds is false)",
    )
    a = ap.parse_args(argv)
    family = hard_family(a.hard, seed0=a.seed0)
    work = a.keep or Path(tempfile.mkdtemp(prefix="dmpano-hard-"))
    rows = []
    for i, cfg in enumerate(family):
        if a.only and i not in a.only:
            continue
        pano = hard_panorama(i)
        d = work / f"hard-{i:02d}"
        t0 = time.perf_counter()
        bitrate = a.bitrate if a.video == "h264" else None
        if a.reuse and a.keep and (d / "truth.json").is_file():
            truth = load_truth(d)
        else:
            truth = write_sweep(pano, d, cfg, force=True, video=a.video, bitrate=bitrate)
        t1 = time.perf_counter()
        cfg_build = BuildConfig()
        if a.no_objects:
            cfg_build = replace(cfg_build, objects=replace(cfg_build.objects, enabled=False))
        res = run_pipeline(open_frames(d / "sweep.mp4"), cfg_build)
        t2 = time.perf_counter()
        geo = res.geometry
        n = int(np.flatnonzero(np.abs(truth.yaw_deg - truth.yaw_deg[0]) >= 360.0 - 1e-9)[0])
        row = {
            "i": i,
            "panorama": pano.name,
            "dir": "R" if cfg.pan_direction == 1 else "L",
            "pan": abs(float(truth.yaw_deg[-1] - truth.yaw_deg[0])),
            "dtilt": float(truth.pitch_deg[n] - truth.pitch_deg[0]),
            "droll": float(truth.roll_deg[n] - truth.roll_deg[0]),
            "wraps": bool(geo.wraps),
            "focal_err": float(geo.focal / truth.focal[0] - 1.0),
            "spread": float("nan"),
            "psnr": float("nan"),
            "level": level_error_deg(res, truth),
        }
        if geo.wraps:
            s = score_panorama(res.panorama, cv2.imread(str(d / "cylinder.png")))
            row["spread"], row["psnr"] = s.spread, s.psnr_db
        if a.keep:
            cv2.imwrite(str(d / "panorama.jpg"), res.panorama)
        rows.append(row)
        print(
            f"hard {i:2d} {row['panorama']:16s} {row['dir']} pan {row['pan']:.1f}° "
            f"return tilt {row['dtilt']:+.1f}° roll {row['droll']:+.1f}°: "
            f"{'closed' if row['wraps'] else 'OPEN'}, focal {100 * row['focal_err']:+.2f} %, "
            f"spread {row['spread']:.2f} px, PSNR {row['psnr']:.1f} dB, "
            f"level {row['level']:.2f}° "
            f"(synth {t1 - t0:.0f} s, build {t2 - t1:.1f} s)",
            flush=True,
        )
    closed = [r for r in rows if r["wraps"]]
    spreads = np.array([r["spread"] for r in closed])
    checks = {
        "every sweep closes 360°": len(closed) == len(rows),
        "median spread <= 0.5 px": bool(len(closed)) and float(np.median(spreads)) <= 0.5,
        "no spread above 1 px": bool(len(closed)) and float(spreads.max()) <= 1.0,
        "PSNR >= 30 dB": bool(len(closed)) and min(r["psnr"] for r in closed) >= 30.0,
        "focal within 0.5 %": all(abs(r["focal_err"]) <= 0.005 for r in rows),
    }
    print(f"hard family: {len(closed)}/{len(rows)} closed ({a.video}, seed0 {a.seed0})")
    levels = np.array([r["level"] for r in rows])
    if np.isfinite(levels).any():
        # reported, not held to a target (the issue sets none): the vertical's error
        print(
            f"  the vertical's error: median {np.nanmedian(levels):.2f}°, "
            f"max {np.nanmax(levels):.2f}°"
        )
    for name, ok in checks.items():
        print(f"  {name}: {'OK' if ok else 'MISSED'}")
    return 0 if all(checks.values()) else 1


def main(argv: list[str]) -> int:
    if argv and argv[0].startswith("--hard"):
        return hard(argv)
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[3], file=sys.stderr)
        return 2
    truth = load_truth(Path(argv[0]))
    target = Path(argv[1])
    bundle = target.is_dir()
    doc = json.loads((target / "manifest.json" if bundle else target).read_text())
    score = score_motion_json(doc, truth.to_prev, truth.width, truth.height)
    ok = score.meets()
    print(f"registration vs truth (central band): {score.summary()} -> {'OK' if ok else 'MISSED'}")
    if not bundle:
        return 0 if ok else 1
    pano = doc["panorama"]
    span = f"{pano['span_deg']:.1f}°"
    print(f"panorama: {pano['width']}x{pano['height']}, {'closed 360°' if pano['wraps'] else span}")
    if not pano["wraps"]:
        return 1
    ours = cv2.imread(str(target / pano["image"]))
    # the JPEG leaves the uncovered black a few levels above 0
    s = score_panorama(ours, cv2.imread(str(truth.cylinder_path())), black_level=16)
    good = s.spread <= 2.0 and s.psnr_db >= 25.0 and max(abs(s.wrap_dx), abs(s.wrap_dy)) <= 1.5
    print(f"panorama vs true cylinder: {s.summary()} -> {'OK' if good else 'MISSED'}")
    return 0 if ok and good else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
