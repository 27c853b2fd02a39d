"""The ORB + RANSAC baseline of the motion benchmarks (``bench/motion.py``, in process, and
``bench/motion_process.py``, a fresh process on the file), written once.

Importing it changes no thread setting: each benchmark sets its own.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

#: features per frame (OpenCV's ORB)
ORB_FEATURES = 1000


def orb_motions(frames: Iterable[np.ndarray]) -> tuple[list[np.ndarray], int]:
    """ORB features + Hamming cross-check matching + RANSAC similarity of every pair.

    Features are detected and described once per frame (kept for the next pair), as
    dmpano prepares each frame once. ``estimateAffinePartial2D(cur_pts, prev_pts)`` maps
    current points onto previous ones: it is ``to_prev`` directly.

    Parameters
    ----------
    frames : iterable of ndarray (H, W, 3), uint8, BGR
        The frames in order (read one at a time).

    Returns
    -------
    (list of ndarray (3, 3) float64, int)
        ``to_prev`` of every frame (the identity for frame 0 and for a failed pair), and
        the number of failed pairs (too few matches, no RANSAC model, or ``cv2.error``).
    """
    orb = cv2.ORB_create(nfeatures=ORB_FEATURES)
    matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    est: list[np.ndarray] = []
    failed = 0
    prev = None
    for image in frames:
        kp, des = orb.detectAndCompute(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), None)
        cur = (np.array([k.pt for k in kp], np.float32).reshape(-1, 2), des)
        m = None
        if prev is not None:
            try:
                if cur[1] is not None and prev[1] is not None:
                    matches = matcher.match(cur[1], prev[1])
                    if len(matches) >= 3:
                        src = cur[0][[mt.queryIdx for mt in matches]]
                        dst = prev[0][[mt.trainIdx for mt in matches]]
                        m, _ = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC)
            except cv2.error:
                m = None
            failed += m is None
        est.append(np.eye(3) if m is None else np.vstack([m, [0.0, 0.0, 1.0]]))
        prev = cur
    return est, failed
