"""Scoring estimated motion against ground truth (used by tests, ``bench/`` and the demo).

The score of a frame is the mean distance, in pixels, between the points of its central
column band (:data:`dmpano.geometry.BAND_FRAC` of the width, full height) carried to the
previous frame by the estimated ``to_prev`` and by the true one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmpano.geometry import BAND_FRAC, apply_homography, central_band_points


@dataclass(frozen=True)
class MotionScore:
    """Per-frame band errors and their summary.

    Attributes
    ----------
    errors : ndarray, shape (N - 1,), float64
        Band error of every frame pair (frame 1 onwards), pixels.
    failed : int
        Pairs the estimator reported as not registered.
    """

    errors: np.ndarray
    failed: int = 0

    @property
    def mean(self) -> float:
        return float(self.errors.mean())

    @property
    def p95(self) -> float:
        return float(np.percentile(self.errors, 95))

    @property
    def max(self) -> float:
        return float(self.errors.max())

    def meets(self, mean: float = 0.1, p95: float = 0.3, worst: float = 3.0) -> bool:
        """The registration targets (defaults: the registration issue's)."""
        return self.mean <= mean and self.p95 <= p95 and self.max <= worst

    def summary(self) -> str:
        return (
            f"mean {self.mean:.3f} px, p95 {self.p95:.3f} px, max {self.max:.3f} px "
            f"over {len(self.errors)} pairs ({self.failed} not registered)"
        )


def band_errors(
    est: np.ndarray, true: np.ndarray, width: int, height: int, band_frac: float = BAND_FRAC
) -> np.ndarray:
    """Band error of every pair.

    Parameters
    ----------
    est, true : ndarray, shape (N, 3, 3)
        ``to_prev`` of every frame (frame 0's is ignored).

    Returns
    -------
    ndarray, shape (N - 1,)
    """
    pts = central_band_points(width, height, band_frac)
    out = np.empty(len(est) - 1)
    for t in range(1, len(est)):
        d = apply_homography(est[t], pts) - apply_homography(true[t], pts)
        out[t - 1] = np.hypot(d[:, 0], d[:, 1]).mean()
    return out


def score_motion(
    est: np.ndarray, true: np.ndarray, width: int, height: int, failed: int = 0
) -> MotionScore:
    """Score estimated ``to_prev`` matrices (N, 3, 3) against the truth (N, 3, 3)."""
    return MotionScore(errors=band_errors(est, true, width, height), failed=failed)


def score_motion_json(doc: dict, true: np.ndarray, width: int, height: int) -> MotionScore:
    """Score a ``motion.json`` document against the truth (N, 3, 3), every input frame's
    ``to_prev``.

    The document's frames are the registered ones, each with its input ``index``: when the
    frame stride skipped some, a frame's ``to_prev`` spans the skipped ones, and so does
    the truth it is scored against (the true steps in between, composed). A document
    without indices is taken as every frame in order."""
    frames = doc["frames"]
    est = np.array([f["to_prev"] for f in frames], dtype=np.float64)
    failed = sum(f["status"] not in ("ok", "first") for f in frames)
    index = [int(f.get("index", k)) for k, f in enumerate(frames)]
    spans = np.empty_like(est)
    spans[0] = np.eye(3)
    for k in range(1, len(index)):
        m = np.eye(3)
        for t in range(index[k - 1] + 1, index[k] + 1):
            m = m @ true[t]  # frame t -> t - 1, composed back to the previous registered
        spans[k] = m
    return score_motion(est, spans, width, height, failed)
