"""The objects checked against the cameras' one solve (stage 3c).

The detection (§4 step 1) compensates the camera's motion with the pairs' similarities,
before the cameras are solved. Where a pair is poorly held (a sparse scene: a grid of
thin lines on smooth gradients, a pair seeing only a horizontal line), its 1-3 px error
makes the scene's own lines differ from frame to frame, and they are taken for movers:
cut out of the median background (the lines erased) and kept as sprites. Once the
cameras are solved over the pairs, the long links and the closure, the frames align to
a fraction of a pixel; an object whose difference vanishes under them was the pairs'
error, not a mover, and is dropped. A mover differs under any compensation.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import cv2
import numpy as np

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.detect import difference_image, find_regions, texture
from dmpano.dynamic.stage import ObjectsResult, shrink_matrix

#: both frames blurred by this much (px) before the difference: a thin line that the
#: bilinear warp of a neighbour blurs by up to half its contrast (a sub-pixel shift)
#: would still differ where the cameras align it exactly
_BLUR_PX = 1.0


def confirm_objects(
    result: ObjectsResult,
    frames: Iterable[tuple[int, np.ndarray]],
    homography: Callable[[int, int], np.ndarray | None],
    gain: Callable[[int, int], float],
    config: ObjectsConfig = ObjectsConfig(),
) -> int:
    """Drop the objects that the solved cameras explain; return how many were dropped.

    Each frame with objects is differenced again (:func:`difference_image`, the frames
    t-1 and t+1, then t-2 and t+2 for its edges) with the cameras' homographies, and
    its regions found again (:func:`find_regions`, the detection's thresholds). An
    object keeps its place when at least ``config.confirm_overlap`` of its area lies
    within ``result.margin`` px of a region found again.

    Parameters
    ----------
    result : ObjectsResult
        Changed in place: ``frames`` loses the objects not confirmed.
    frames : iterable of (int, ndarray (H, W, 3) uint8)
        Frames by position, in increasing order, as read: at least those with objects
        and their neighbours (a window of five is kept, shrunk as the detection did).
    homography : callable (s, t) -> ndarray (3, 3) or None
        Pixel homography frame s -> frame t of the solved cameras (full-size pixels);
        None when the cameras cannot say (a zoomed frame): frame t keeps its objects.
    gain : callable (s, t) -> float
        Factor bringing frame s's values to frame t's exposure.
    config : ObjectsConfig
    """
    if not result.frames:
        return 0
    k = max(1, -(-max(result.width, result.height) // config.work_side))
    size = (result.width // k, result.height // k)
    s_mat = shrink_matrix(k)
    s_inv = np.linalg.inv(s_mat)
    grow = cv2.getStructuringElement(
        cv2.MORPH_ELLIPSE, (2 * result.margin + 1, 2 * result.margin + 1)
    )
    window: dict[int, np.ndarray] = {}
    todo = sorted(result.frames)
    dropped = 0

    def check(t: int) -> int:
        others = []
        for s in (t - 1, t + 1, t - 2, t + 2):
            h = homography(s, t) if s in window else None
            if h is not None:
                others.append((window[s], s_mat @ h @ s_inv, gain(s, t)))
        if len(others) < 2 or t not in window:
            return 0
        cur = window[t]
        diff = difference_image(cur, others, config.shift_tolerance_px)
        regions, _ = find_regions(diff, config, lambda: texture(cur))
        found = np.zeros(diff.shape, np.uint8)
        for reg in regions:
            reg.paint(found)
        found = cv2.dilate(found, grow) > 0
        kept, before = [], len(result.frames[t])
        for obj in result.frames[t]:
            mask = np.zeros((result.height, result.width), bool)
            obj.region.paint(mask)
            if k > 1:
                mask = mask[k // 2 :: k, k // 2 :: k][: size[1], : size[0]]
            area = int(mask.sum())
            if area == 0 or (found & mask).sum() >= config.confirm_overlap * area:
                kept.append(obj)
        if kept:
            result.frames[t] = kept
        else:
            del result.frames[t]
        return before - len(kept)

    for pos, image in frames:
        if not todo:
            break
        small = image if k == 1 else cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        window[pos] = cv2.GaussianBlur(small, (0, 0), _BLUR_PX)
        while todo and todo[0] + 2 <= pos:
            dropped += check(todo.pop(0))
        for old in [p for p in window if p < pos - 4]:
            del window[old]
    while todo:
        dropped += check(todo.pop(0))
    result.unconfirmed += dropped
    return dropped
