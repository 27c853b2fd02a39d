"""Automatic travel links between two bundles: the proposal, its time, and a picture.

Usage: python bench/autolink.py BUNDLE_A BUNDLE_B [OUT.png]

Prints the proposal of the link A -> B with each detector (direction in A and in B,
scale, score, agreeing matches, seconds) and, given OUT.png, writes both panoramas one
above the other with the matched direction drawn in red, to check by eye that the two
lines mark the same place. For example, the two real clips of one viewpoint on two days:

    dmpano build ../shared/data/videos/winter.mp4 -o w --step 2
    dmpano build ../shared/data/videos/sample-cut.mp4 -o c --step 2
    python bench/autolink.py w c autolink.png
"""

from __future__ import annotations

import sys
import time

import cv2
import numpy as np

from dmpano.bundle import Bundle
from dmpano.bundle.autolink import AutolinkConfig, match_bundles
from dmpano.bundle.yaw import yaw_to_x


def main(argv: list[str]) -> int:
    if len(argv) not in (2, 3):
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    a, b = Bundle.open(argv[0]), Bundle.open(argv[1])
    first = None
    for detector in ("sift", "orb"):
        t0 = time.perf_counter()
        p = match_bundles(a, b, AutolinkConfig(detector=detector))
        dt = time.perf_counter() - t0
        if p.accepted:
            print(
                f"{detector}: link, yaw {p.yaw_deg:.2f}° in A -> {p.target_yaw_deg:.2f}° in B, "
                f"scale {p.scale:.3f}, {p.reason}, {dt:.1f} s"
            )
        else:
            print(f"{detector}: no link, {p.reason}, {dt:.1f} s")
        first = first or p
    if len(argv) == 3 and first.accepted:
        images = []
        for bundle, yaw in ((a, first.yaw_deg), (b, first.target_yaw_deg)):
            img = bundle.panorama_image().copy()
            x = round(yaw_to_x(bundle.manifest["panorama"], yaw))
            cv2.line(img, (x, 0), (x, img.shape[0] - 1), (0, 0, 255), 3)
            images.append(img)
        width = max(im.shape[1] for im in images)
        rows = [cv2.copyMakeBorder(im, 0, 4, 0, width - im.shape[1], 0) for im in images]
        cv2.imwrite(argv[2], np.vstack(rows))
        print(f"wrote {argv[2]}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
