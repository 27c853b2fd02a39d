"""Head-tail closure (§3.3, §3.3.1): find the frame that returns to the first view.

While the frames stream past, every frame whose accumulated pan exceeds a few frame
widths is compared cheaply with frame 0 at 1/8 resolution (phase correlation, then the
mean absolute difference at the found shift); the best few are kept. Each of them is then
matched against frame 0 with the same pyramid matching as the pairs, after histogram
specification of the candidate to frame 0 (illumination changes between head and tail);
the smallest difference wins and gives ``M_E1`` of eq. 22.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import cv2
import numpy as np

from dmpano.motion import MotionConfig, register_pair

_THUMB = 8  # thumbnail reduction factor


def match_histogram(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Histogram specification of ``src`` to ``ref``, per channel (uint8 images, same depth)."""
    if src.ndim == 2:
        return _match_channel(src, ref)
    return np.dstack([_match_channel(src[..., c], ref[..., c]) for c in range(src.shape[2])])


def _match_channel(src: np.ndarray, ref: np.ndarray) -> np.ndarray:
    hs = np.bincount(src.ravel(), minlength=256).cumsum() / src.size
    hr = np.bincount(ref.ravel(), minlength=256).cumsum() / ref.size
    lut = np.searchsorted(hr, hs, side="left").clip(0, 255).astype(np.uint8)
    return lut[src]


def _thumb(image: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    h, w = grey.shape
    t = cv2.resize(grey, (max(8, w // _THUMB), max(8, h // _THUMB)), interpolation=cv2.INTER_AREA)
    t = t.astype(np.float32)
    return (t - t.mean()) / max(float(t.std()), 1.0)


@dataclass(frozen=True)
class Closure:
    """The closing match.

    Attributes
    ----------
    frame : int
        Position (0-based, in the selected sequence) of the frame E that returns to frame 0.
    m_e1 : ndarray, shape (3, 3)
        Pixel motion frame 0 -> frame E (eq. 22).
    residual_sad : float
        Mean absolute grey difference of the match (after histogram specification).
    candidates : tuple of (int, float)
        Every fully matched candidate with its residual, best first.
    image : ndarray
        Frame E as read (before histogram specification).
    """

    frame: int
    m_e1: np.ndarray
    residual_sad: float
    candidates: tuple
    image: np.ndarray


class ClosureSearch:
    """Streaming search for the closing frame (bounded memory: a few candidate frames)."""

    def __init__(self, first: np.ndarray, width: int, min_widths: float, keep: int) -> None:
        self.first = first
        self._thumb0 = _thumb(first)
        self._window = cv2.createHanningWindow(self._thumb0.shape[::-1], cv2.CV_32F)
        self.min_pan = min_widths * width
        self.keep = keep
        self._heap: list = []  # (-score, position, image)

    def offer(self, position: int, image: np.ndarray, pan_px: float) -> None:
        """Consider a frame whose centre lies ``pan_px`` from frame 0's along the pan."""
        if abs(pan_px) < self.min_pan:
            return
        t = _thumb(image)
        (dx, dy), _ = cv2.phaseCorrelate(self._thumb0, t, self._window)
        h, w = t.shape
        score = np.inf
        for sign in (1.0, -1.0):  # the peak's sign convention does not matter: try both
            m = np.float32([[1, 0, sign * dx], [0, 1, sign * dy]])
            warped = cv2.warpAffine(t, m, (w, h), borderValue=np.nan, flags=cv2.INTER_LINEAR)
            valid = np.isfinite(warped)
            if valid.mean() >= 0.4:
                score = min(score, float(np.abs(warped[valid] - self._thumb0[valid]).mean()))
        if not np.isfinite(score):
            return
        item = (-score, position, image)
        if len(self._heap) < self.keep:
            heapq.heappush(self._heap, item)
        elif item[0] > self._heap[0][0]:
            heapq.heapreplace(self._heap, item)

    def resolve(self, config: MotionConfig, max_residual: float) -> Closure | None:
        """Match the kept candidates in full and return the best, or None when none is good
        (``residual_sad`` above ``max_residual``): the pan never closed the circle."""
        tried = []
        for _, position, image in sorted(self._heap, key=lambda it: -it[0]):
            spec = match_histogram(image, self.first)
            r = register_pair(spec, self.first, config)  # frame 0 pixel -> frame E pixel
            if r.ok:
                tried.append((r.residual_sad, position, r.to_prev, image))
        if not tried:
            return None
        tried.sort(key=lambda it: it[0])
        best = tried[0]
        if best[0] > max_residual:
            return None
        return Closure(
            frame=best[1],
            m_e1=best[2],
            residual_sad=best[0],
            candidates=tuple((p, s) for s, p, _, _ in tried),
            image=best[3],
        )
