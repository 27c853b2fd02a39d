"""Inter-frame motion (§2, §3.1 of the paper): pyramid block matching, robust similarity fit,
warp-and-rematch refinement and match correction.

Public API
----------
MotionConfig : frozen dataclass of every parameter (defaults are the paper's values).
register_pair(ref, cur, config) -> PairResult : one pair of grey frames.
estimate_motion(frames, config) -> iterator of FrameMotion : a whole sequence, streaming.
motion_to_json(motions, source) -> dict : the ``motion.json`` document.
"""

from dmpano.motion.config import MotionConfig
from dmpano.motion.pair import register_pair
from dmpano.motion.result import FrameMotion, PairResult, PairStatus
from dmpano.motion.sequence import estimate_motion, motion_to_json

__all__ = [
    "FrameMotion",
    "MotionConfig",
    "PairResult",
    "PairStatus",
    "estimate_motion",
    "motion_to_json",
    "register_pair",
]
