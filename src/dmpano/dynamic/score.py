"""The moving-object stage scored against true masks: a main object's (DAVIS-style footage,
where only the main object is annotated) and a synthetic sweep's (every mover masked): the
tests' and ``bench/objects.py``'s measures.

Objects that overlap no annotated pixel are other movers (or parallax) and are counted
apart, not as false positives of the main object; the confusion matrix is summed over the
frames, as CDnet's tools do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dmpano.dynamic.stage import ObjectsResult, find_objects
from dmpano.mosaic.accumulate import estimate_focal
from dmpano.motion import MotionConfig, estimate_motion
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
    # every frame registered (no frame stride): the masks are scored frame by frame
    every = MotionConfig(stride_frac=0.0)
    motions = [FrameMotion(m.index, m.result) for m in estimate_motion(frames, every)]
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


def sweep_scores(
    masks_dir: Path, mask_of: Callable[[int], np.ndarray | None], n: int, shape: tuple[int, int]
) -> tuple[float, float, float]:
    """Detected masks against a synthetic sweep's true ones (``masks_dir/NNNNN.png``; a
    missing file: no mover in that frame) over frames 0 .. n-1.

    ``mask_of(t)`` gives frame t's detected pixels, (H, W) bool, or None. Returns the pixel
    F-measure (confusion matrix summed over the frames with a true mover, as CDnet's tools
    do), the mean IoU over those frames (nan: none) and the share of pixels flagged in the
    frames with no true mover.
    """
    tp = fp = fn = flagged = total = 0
    ious = []
    for t in range(n):
        path = Path(masks_dir) / f"{t:05d}.png"
        gt = np.zeros(shape, bool)
        if path.is_file():
            gt = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 127
        m = mask_of(t)
        m = np.zeros(gt.shape, bool) if m is None else m
        if gt.any():
            tp += (m & gt).sum()
            fp += (m & ~gt).sum()
            fn += (~m & gt).sum()
            ious.append((m & gt).sum() / (m | gt).sum())
        else:
            flagged += m.sum()
            total += m.size
    f = 2 * tp / max(2 * tp + fp + fn, 1)
    return f, float(np.mean(ious)) if ious else float("nan"), flagged / max(total, 1)
