"""Score a build (or a ``motion.json``) against the truth of a synthetic sweep: the last
step of `make demo`.

Usage: python bench/accuracy.py SWEEP_DIR BUNDLE_DIR_OR_MOTION_JSON

Prints the registration error over the central band against the true motion and, for a
bundle, the panorama against the true cylinder (spread of local offsets, PSNR, wrap).
Exits non-zero when the registration targets (mean <= 0.1 px, p95 <= 0.3 px, max <= 3 px)
or the panorama bounds the tests hold it to (the turn closed, spread <= 2 px,
PSNR >= 25 dB, wrap within 1.5 px) are missed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2

from dmpano.mosaic.score import score_panorama
from dmpano.motion.score import score_motion_json
from dmpano.synth.truth import load_truth


def main(argv: list[str]) -> int:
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
