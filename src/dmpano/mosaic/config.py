"""Configuration of the mosaic stage (§3.2-3.4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class MosaicConfig:
    """Parameters of the strip mosaic, the head-tail closure and the background.

    The paper fixes none of these numbers; the defaults are dmpano's, chosen on the
    synthetic sweeps of ``tests/test_build.py``.
    """

    strip_blend: int = _f(4, "feathered overlap (px) on each side of a frame's strip (§3.2)")
    closure_min_widths: float = _f(
        2.0, "closing candidates: frames after the pan has covered this many frame widths"
    )
    closure_candidates: int = _f(5, "candidates matched in full against frame 0 (§3.3)")
    closure_max_residual: float = _f(
        4.0, "a closing match whose residual exceeds this many times the median pair's fails"
    )
    rectify: str = _f(
        "rotations",
        "'cone': the paper's unfolded cone (§3.3); 'rotations': the cameras' rotations, "
        "levelled (exact for a wobbling tilt)",
    )
    background: str = _f(
        "median", "panorama pixels: 'median' of the co-registered frames (§3.4) or 'strips'"
    )
    median_frac: float = _f(
        0.7, "central fraction of each frame's width that feeds the median background"
    )
    median_stack: int = _f(31, "most frames in one pixel's median (evenly subsampled beyond)")
    median_step_frac: float = _f(
        0.05,
        "a frame feeds the median only once its centre moved this fraction of the frame "
        "width since the last one that did (0: every frame)",
    )
    band: int = _f(128, "panorama columns per band of the median (bounds memory)")
    gain_compensation: bool = _f(True, "bring every frame to frame 0's exposure first")
    links: bool = _f(
        True, "also register each frame to an earlier one and solve the chain as a whole"
    )
    # every 3rd frame: spread 0.35 / 0.50 / 0.75 / 1.39 px on the 246-frame, sprite, drift
    # and 1280x720 sweeps, against 0.54 / 0.58 / 0.85 / 1.42 px with every 2nd (the links
    # overlap less), and a third fewer registrations
    link_every: int = _f(3, "register every n-th frame's long links (1: every frame)")
    link_fracs: tuple[float, ...] = _f(
        (0.2,), "how far back the long links reach, in frame widths of pan (one link each)"
    )
    link_max: int = _f(40, "most frames a long link may span (bounds the frames kept)")
    # 1280x720 sweeps (bundled, puydesancy): spread 0.79 / 1.48 px with the links alone
    # measured again once (by block matching), 0.61 / 0.56 px with the pairs too; by the
    # direct refinement 0.29 / 0.13 px once and 0.49 / 0.34 px twice; on the 14 hard
    # 384x288 sweeps, median / max 0.39 / 0.65 px once and 0.23 / 0.41 px twice
    remeasure_rounds: int = _f(
        2,
        "times the pairs and long links are measured again as rotations from the solved "
        "cameras, each time followed by the solve (rectify 'rotations'; 0: never)",
    )
    # after the cameras' homography the remainder is their error, a small rotation: a
    # similarity over the whole overlap, where the centre band sees no vertical structure
    # on a grid over smooth gradients (hard sweep 8 of test-sphere: cameras off by a
    # median 0.59° with the pairs' 6 % band, 0.06° over the whole overlap; the natural
    # sweeps 0.05° both ways), on a level small enough to cost what the band did
    remeasure_band_frac: float = _f(
        1.0,
        "width of the band the pairs and links are measured again on, as a fraction of "
        "the frame's (its centre-column weight half as wide)",
    )
    remeasure_side: int = _f(
        256,
        "the pairs and links are measured again on the finest pyramid level of the "
        "working frames whose longer side is at most this (px) ...",
    )
    remeasure_max_level: int = _f(
        2,
        "... and at most this many octaves below the working frames (a 1280-px frame's "
        "pairs measured at 160 px bent the panorama by up to 0.66 px, at 320 px 0.47)",
    )
    # the hard drifting sweeps: the optical axes' plane 1.5-7° off the true vertical; on
    # test-sphere's grid the lines give it within 0.01° (puydesancy's and examplepano's
    # landscapes show too few verticals: left as they were)
    vertical_lines: bool = _f(
        True,
        "level the panorama on the scene's vertical lines where enough of them show "
        "(rectify 'rotations'); else, and without, on the plane the optical axes sweep",
    )
    assumed_hfov_deg: float = _f(
        55.0, "horizontal field of view assumed for a pan that never closes the circle"
    )

    def assumed_focal(self, width: int) -> float:
        """The focal length (px) of ``assumed_hfov_deg`` across ``width`` pixels, for a
        pan whose own focal length could not be measured."""
        return width / (2.0 * math.tan(math.radians(self.assumed_hfov_deg) / 2.0))

    def remeasure_level(self, side: int) -> int:
        """The pyramid level the pairs and links are measured again on, for working frames
        whose longer side is ``side`` px: the finest at most ``remeasure_side`` long, and
        at most ``remeasure_max_level`` octaves down."""
        level = 0
        while side / 2**level > self.remeasure_side and level < self.remeasure_max_level:
            level += 1
        return level

    def __post_init__(self) -> None:
        check_param(self.strip_blend >= 0, "strip_blend", "an integer >= 0", self.strip_blend)
        check_param(
            self.rectify in ("cone", "rotations"), "rectify", "'cone' or 'rotations'", self.rectify
        )
        check_param(
            self.background in ("median", "strips"),
            "background",
            "'median' or 'strips'",
            self.background,
        )
        check_param(
            0.05 <= self.median_frac <= 1.0,
            "median_frac",
            "a fraction in [0.05, 1]",
            self.median_frac,
        )
        check_param(self.median_stack >= 1, "median_stack", "an integer >= 1", self.median_stack)
        check_param(
            0.0 <= self.median_step_frac <= 0.5,
            "median_step_frac",
            "a number in [0, 0.5]",
            self.median_step_frac,
        )
        check_param(self.link_every >= 1, "link_every", "an integer >= 1", self.link_every)
        check_param(
            isinstance(self.remeasure_rounds, int) and self.remeasure_rounds >= 0,
            "remeasure_rounds",
            "an integer >= 0",
            self.remeasure_rounds,
        )
        check_param(
            0.0 < self.remeasure_band_frac <= 1.0,
            "remeasure_band_frac",
            "a fraction in (0, 1]",
            self.remeasure_band_frac,
        )
        check_param(
            isinstance(self.remeasure_side, int) and self.remeasure_side >= 64,
            "remeasure_side",
            "an integer >= 64",
            self.remeasure_side,
        )
        check_param(
            isinstance(self.remeasure_max_level, int) and self.remeasure_max_level >= 0,
            "remeasure_max_level",
            "an integer >= 0",
            self.remeasure_max_level,
        )
        check_param(self.band >= 8, "band", "an integer >= 8", self.band)
        check_param(
            5.0 <= self.assumed_hfov_deg <= 170.0,
            "assumed_hfov_deg",
            "degrees in [5, 170]",
            self.assumed_hfov_deg,
        )

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
