"""The moving-object stage scored against a main object's true masks (DAVIS-style footage,
where only the main object is annotated): the tests' and ``bench/objects.py``'s measure.

Objects that overlap no annotated pixel are other movers (or parallax) and are counted
apart, not as false positives of the main object; the confusion matrix is summed over the
frames, as CDnet's tools do.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dmpano.dynamic.stage import ObjectsResult, find_objects
from dmpano.mosaic.accumulate import estimate_focal
from dmpano.motion import estimate_motion
from dmpano.motion.result import FrameMotion


@dataclass(frozen=True)
class MainObjectScore:
    """Pixel precision, recall and F-measure of the main object; ``other``: detected
    objects that touch no annotated pixel."""

    precision: float
    recall: float
    f: float
    other: int


def read_davis(root: Path, seq: str, scale: float = 0.5) -> tuple[list, list]:
    """A DAVIS clip's frames (BGR uint8, resized by ``scale``) and its main object's masks
    ((H, W) bool, nearest-neighbour resized to the frames)."""
    jpgs = sorted((Path(root) / "JPEGImages" / seq).glob("*.jpg"))
    frames = [
        cv2.resize(cv2.imread(str(p)), None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        for p in jpgs
    ]
    h, w = frames[0].shape[:2]
    masks = [
        cv2.resize(
            cv2.imread(str(Path(root) / "Annotations" / seq / (p.stem + ".png")), 0),
            (w, h),
            interpolation=cv2.INTER_NEAREST,
        )
        > 127
        for p in jpgs
    ]
    return frames, masks


def objects_of(frames: list) -> ObjectsResult:
    """The stage on a list of frames with their estimated motion (focal length from the
    pairs, else the frame width)."""
    motions = [FrameMotion(m.index, m.result) for m in estimate_motion(frames)]
    h, w = frames[0].shape[:2]
    to_prev = np.array([m.result.to_prev for m in motions])
    ok = np.array([m.result.ok for m in motions])
    res, _ = find_objects(frames, motions, estimate_focal(to_prev, ok, w, h) or float(w))
    return res


def score_main_object(result: ObjectsResult, masks: list) -> MainObjectScore:
    """Score the objects of ``result`` against the main object's masks, one per frame."""
    h, w = masks[0].shape
    tp = fp = fn = other = 0
    for t, gt in enumerate(masks):
        main = np.zeros((h, w), bool)
        for o in result.frames.get(t, []):
            full = np.zeros((h, w), bool)
            o.region.paint(full)
            if (full & gt).any():
                main |= full
            else:
                other += 1
        tp += int((main & gt).sum())
        fp += int((main & ~gt).sum())
        fn += int((~main & gt).sum())
    return MainObjectScore(
        precision=tp / max(tp + fp, 1),
        recall=tp / max(tp + fn, 1),
        f=2 * tp / max(2 * tp + fp + fn, 1),
        other=other,
    )
