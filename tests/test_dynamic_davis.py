"""Moving objects on real footage: the DAVIS 2016 clips of ../shared/data/davis.

Only each clip's main object is annotated; detected objects that overlap no annotated
pixel are other movers (or parallax) and are counted apart, not as false positives of the
main object. Frames are halved (427x240) to keep the run short. The bounds are the
present figures less a margin, above the issue's target (F >= 0.7) on its three clips.
bmx-trees (a camera moving through trees, a thin rider partly occluded by them) is the
hardest of those: its false pixels are mostly the background inside the wheels and
between the rider's arms and body, which the outline encloses.

Two more clips of the folder, never tuned on, are held to their present figures only:
dance-twirl (a dancer turning on the spot; recall 0.63) and soapbox (the camera
follows a cart that grows to fill half the frame: by the end the cart is missed and the
background flagged, as the pair motions follow the cart; outside what a panning camera
assumes).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dmpano.dynamic import find_objects
from dmpano.mosaic.accumulate import estimate_focal
from dmpano.motion import estimate_motion
from dmpano.motion.result import FrameMotion

from conftest import shared_path

#: the issue's target: F-measure of the main object on every clip
TARGET = 0.7
#: sequence -> least F-measure of the main object (present figure less a margin)
BOUNDS = {"scooter-black": 0.8, "car-shadow": 0.79, "bmx-trees": 0.72}
#: clips outside the issue's target: least F-measure (present figure less a margin)
HELD_OUT = {"dance-twirl": 0.68, "soapbox": 0.33}


def _score(seq: str) -> tuple[float, float, float, int]:
    root = shared_path("davis")
    jpgs = sorted((root / "JPEGImages" / seq).glob("*.jpg"))
    frames = [
        cv2.resize(cv2.imread(str(p)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
        for p in jpgs
    ]
    h, w = frames[0].shape[:2]
    gts = [
        cv2.resize(
            cv2.imread(str(root / "Annotations" / seq / (p.stem + ".png")), cv2.IMREAD_GRAYSCALE),
            (w, h),
            interpolation=cv2.INTER_NEAREST,
        )
        > 127
        for p in jpgs
    ]
    motions = [FrameMotion(m.index, m.result) for m in estimate_motion(frames)]
    to_prev = np.array([m.result.to_prev for m in motions])
    ok = np.array([m.result.ok for m in motions])
    res, _ = find_objects(frames, motions, estimate_focal(to_prev, ok, w, h) or float(w))
    tp = fp = fn = other = 0
    for t, gt in enumerate(gts):
        main = np.zeros((h, w), bool)
        for o in res.frames.get(t, []):
            full = np.zeros((h, w), bool)
            o.region.paint(full)
            if (full & gt).any():
                main |= full
            else:
                other += 1
        tp += int((main & gt).sum())
        fp += int((main & ~gt).sum())
        fn += int((~main & gt).sum())
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1), 2 * tp / max(2 * tp + fp + fn, 1), other


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("seq", list(BOUNDS) + list(HELD_OUT))
def test_main_object_f_measure(seq):
    p, r, f, other = _score(seq)
    print(f"{seq}: P {p:.3f} R {r:.3f} F {f:.3f}; {other} other objects (unlabelled)")
    least = max(BOUNDS[seq], TARGET) if seq in BOUNDS else HELD_OUT[seq]
    assert f >= least, (p, r, f)
