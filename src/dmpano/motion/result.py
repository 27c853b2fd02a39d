"""Result types of the motion stage."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from dmpano.geometry import Similarity


class PairStatus(StrEnum):
    """Why a pair was (or was not) registered; the stage after motion decides what to do."""

    OK = "ok"
    FIRST = "first"  #: the first frame: nothing to register against
    LOW_TEXTURE = "low_texture"  #: too few textured blocks (blank or flat frames)
    NO_OVERLAP = "no_overlap"  #: matches do not agree on any motion (too little overlap)


@dataclass(frozen=True)
class PairResult:
    """Registration of one frame pair.

    Attributes
    ----------
    theta : Similarity
        Motion current -> reference in centred coordinates (identity when not OK).
    to_prev : ndarray, shape (3, 3), float64
        The same motion in pixel coordinates (current pixel -> reference pixel).
    status : PairStatus
    confidence : float
        Mean initial weight (eq. 8) of the blocks that kept their weight, in [0, 1].
    residual_sad : float
        Mean absolute grey difference (0-255) between the reference and the warped current
        frame over their overlap, after the final motion.
    corrected : bool
        Whether match correction (§3.1, Fig. 5) fired.
    gain : float
        Exposure ratio reference / current over the overlap (mean grey levels), 1 when not
        registered; the mosaic uses it to bring every frame to frame 0's exposure.
    reason : str
        Human-readable explanation when ``status`` is not OK, else ``""``.
    diagnostics : dict
        Per-stage details for the debug images and the report (block vectors, weights ...).
    """

    theta: Similarity
    to_prev: np.ndarray
    status: PairStatus = PairStatus.OK
    confidence: float = 0.0
    residual_sad: float = 0.0
    corrected: bool = False
    gain: float = 1.0
    reason: str = ""
    diagnostics: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def ok(self) -> bool:
        return self.status is PairStatus.OK


@dataclass(frozen=True)
class FrameMotion:
    """One entry of ``motion.json``: the motion of input frame ``index`` to its predecessor.

    ``frame`` is the frame as prepared for matching (see :func:`dmpano.motion.pair.prepare`),
    for callers that register it again (long-range links), and ``image`` the frame as read
    ((H, W[, 3]) uint8); neither is serialised. ``skipped``: the input frames between the
    frame registered before this one and this one that the frame stride left out (their
    cameras are interpolated, see :func:`dmpano.cameras.between.frames_between`).
    """

    index: int
    result: PairResult
    frame: object = field(default=None, compare=False, repr=False)
    image: object = field(default=None, compare=False, repr=False)
    skipped: tuple[int, ...] = ()
