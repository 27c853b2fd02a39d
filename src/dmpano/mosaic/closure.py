"""Head-tail closure (§3.3, §3.3.1): find the frame that returns to the first view.

While the frames stream past, every frame whose accumulated pan exceeds a few frame
widths is compared cheaply with frame 0 at 1/8 resolution (phase correlation, then the
mean absolute difference at the found shift); the best few are kept. Each of them is then
matched against frame 0 with the same pyramid matching as the pairs, after histogram
specification of the candidate to frame 0 (illumination changes between head and tail);
the smallest difference wins and gives ``M_E1`` of eq. 22. The paper's videos make one
turn; of several, the first return closes (see :class:`ClosureSearch`).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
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
    """Streaming search for the closing frame (bounded memory: a few candidate frames).

    The first return wins: a video of several turns closes on the frame that returns to
    frame 0 the first time. Once the pan has moved one frame width past the best thumbnail
    match so far, that return is over; its candidates are matched in full and, when one
    passes, the search stops (later turns match frame 0 just as well and would multiply
    the focal length the closure measures). A return that fails raises the bar: only a
    better thumbnail match is tried again.

    Parameters
    ----------
    first : ndarray, shape (H, W) or (H, W, 3), uint8
        Frame 0 as read.
    width : int
        Frame width W (px).
    min_widths : float
        Frames are candidates once the pan has covered this many frame widths.
    keep : int
        Candidates kept (and matched in full) per return.
    config : MotionConfig
        The pyramid matching used for the full match.
    max_residual : callable () -> float
        The largest full-match residual (mean absolute grey difference) that passes; called
        when a return is matched, so that it can follow the pairs seen so far.
    """

    def __init__(
        self,
        first: np.ndarray,
        width: int,
        min_widths: float,
        keep: int,
        config: MotionConfig,
        max_residual: Callable[[], float],
    ) -> None:
        self.first = first
        self._thumb0 = _thumb(first)
        self._window = cv2.createHanningWindow(self._thumb0.shape[::-1], cv2.CV_32F)
        self.width = width
        self.min_pan = min_widths * width
        self.keep = keep
        self.config = config
        self.max_residual = max_residual
        self._heap: list = []  # (-score, position, |pan|, image)
        self._best: tuple[float, float] | None = None  # (score, |pan|) of the best thumbnail
        self._bar = np.inf  # thumbnails must beat this to be tried after a failed return
        self.closure: Closure | None = None  # set once a return has matched

    def _thumb_score(self, image: np.ndarray) -> float:
        """Mean absolute difference to frame 0's thumbnail at the phase-correlation shift."""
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
        return score

    def offer(self, position: int, image: np.ndarray, pan_px: float) -> None:
        """Consider a frame whose centre lies ``pan_px`` from frame 0's along the pan."""
        pan = abs(pan_px)
        if self.closure is not None or pan < self.min_pan:
            return
        score = self._thumb_score(image)
        if not np.isfinite(score):
            return
        item = (-score, position, pan, image)
        if len(self._heap) < self.keep:
            heapq.heappush(self._heap, item)
        elif item[0] > self._heap[0][0]:
            heapq.heapreplace(self._heap, item)
        if score < self._bar and (self._best is None or score < self._best[0]):
            self._best = (score, pan)
        if self._best is not None and pan - self._best[1] > self.width:
            self._settle(self._best)

    def _settle(self, best: tuple[float, float]) -> None:
        """Match the candidates of the return around ``best`` in full; stop on a pass."""
        near = [it for it in self._heap if abs(it[2] - best[1]) <= self.width]
        found = self._match(near, self.max_residual())
        self._best = None
        if found is not None:
            self.closure = found
            self._heap = []  # the frames are no longer needed
            return
        self._bar = best[0]
        self._heap = [it for it in self._heap if abs(it[2] - best[1]) > self.width]
        heapq.heapify(self._heap)

    def _match(self, items: list, max_residual: float) -> Closure | None:
        tried = []
        for _, position, _, image in sorted(items, key=lambda it: -it[0]):
            spec = match_histogram(image, self.first)
            r = register_pair(spec, self.first, self.config)  # frame 0 pixel -> frame E pixel
            if r.ok:
                tried.append((r.residual_sad, position, r.to_prev, image))
        tried.sort(key=lambda it: it[0])
        if not tried or tried[0][0] > max_residual:
            return None
        best = tried[0]
        return Closure(
            frame=best[1],
            m_e1=best[2],
            residual_sad=best[0],
            candidates=tuple((p, s) for s, p, _, _ in tried),
            image=best[3],
        )

    def resolve(self) -> Closure | None:
        """The closing match, or None when no candidate passed: the pan never closed the
        circle. Call once the frames have all been offered."""
        if self.closure is None and self._heap:
            self.closure = self._match(self._heap, self.max_residual())
            self._heap = []
        return self.closure
