"""How well rotations of a clip's frames fit at each focal length: the evidence an open
pan's focal length is read from (:mod:`dmpano.cameras.perspective`).

Usage: python bench/focal_profile.py VIDEO [--gap N] [--pairs N]

Frames ``gap`` apart (default 60), ``pairs`` of them spread over the clip (default 20),
are matched with ORB (the RANSAC homography's inliers); for each focal length from half
to 30 frame widths, every pair's best rotation is fitted to the matches' rays, and the
trimmed RMS reprojection error printed, then the reading :func:`read_focal` makes of the
same matches. A sharp minimum is a wide lens measured; a cost that keeps falling or stays
flat towards long focal lengths is a long lens (or a flat scene sliding), whose focal
length the frames bound from below only. A measurement, not a test.
"""

from __future__ import annotations

import argparse
import math

import cv2
import numpy as np


def main() -> int:
    from dmpano.cameras.perspective import match_pair, read_focal, reprojection_cost

    ap = argparse.ArgumentParser(prog="bench/focal_profile.py")
    ap.add_argument("video")
    ap.add_argument("--gap", type=int, default=60)
    ap.add_argument("--pairs", type=int, default=20)
    a = ap.parse_args()
    cap = cv2.VideoCapture(a.video)
    frames = []
    while True:
        ok, im = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))
    h, w = frames[0].shape
    starts = np.linspace(0, len(frames) - 1 - a.gap, a.pairs).round().astype(int)
    features: dict = {}
    got = [match_pair(frames[t], frames[t + a.gap], features, t + a.gap, t) for t in starts]
    matches = [m for m in got if m is not None]
    print(f"{a.video}: {w}x{h}, {len(matches)} of {len(starts)} pairs {a.gap} frames apart")
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    for f in np.geomspace(0.5 * w, 30 * w, 13):
        hfov = math.degrees(2 * math.atan(w / (2 * f)))
        print(
            f"  f {f:7.0f} px ({hfov:5.1f}°): trimmed RMS {reprojection_cost(matches, f, c):.3f} px"
        )
    r = read_focal(matches, w, h)
    print(f"  reading: {r}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
