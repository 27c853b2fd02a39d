"""Configuration of the motion stage. Defaults are the paper's values where it gives one."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class MotionConfig:
    """Parameters of inter-frame registration (§2.2 and §3.1).

    Paper values: 16x16 blocks, kappa = 8 (eq. 8), epsilon = 1e-3 and MaxK = 20 (step 4),
    a coarsest level about twice the block size with a search window about half of it.
    The paper gives no sigma for eq. 12; 0.08 of the width was best for its method in
    ``bench/motion.py``.

    The pipeline switches default to dmpano's measured improvements: sub-pixel peaks, hard
    rejection of non-dominant blocks, and a direct refinement on the centre band that
    replaces the paper's two warp-and-rematch cycles and its finest matching octave
    (same accuracy, about twice as fast). :meth:`paper` gives the faithful baseline.
    """

    block_size: int = _f(16, "side of the non-overlapping matching blocks at every level (px)")
    kappa: float = _f(8.0, "kappa of the match confidence, eq. 8")
    epsilon: float = _f(1e-3, "epsilon of the robust fit's stopping test, step (4) of §2.2")
    max_iter: int = _f(20, "MaxK, most re-weighting iterations of the robust fit")
    coarse_size_factor: float = _f(
        2.0, "coarsest level: smallest side at least this many block sizes (§2.2 step 1)"
    )
    coarse_search_frac: float = _f(
        0.5, "search window at the coarsest level as a fraction of that level's size"
    )
    fine_radius: int = _f(2, "search radius (px) at the finer levels")
    refine_cycles: int = _f(
        0, "warp-and-rematch cycles of §3.1, eq. 14-18 (the paper: about 2; dmpano: 0, see above)"
    )
    refine_start_level: int = _f(1, "pyramid level where a re-match starts (§3.1)")
    init_level: int = _f(
        2, "pyramid level where matching starts from a known motion (prediction, correction)"
    )
    centre_sigma_frac: float = _f(
        0.08, "sigma of the centre-column Gaussian h(u) of eq. 12/15, as a fraction of the width"
    )
    correction: bool = _f(True, "match correction from the average of previous motions (Fig. 5)")
    correction_window: int = _f(5, "how many previous motions make the average")
    correction_jump: float = _f(
        0.08, "a jump from that average larger than this fraction of the width is suspect"
    )
    correction_sad_ratio: float = _f(
        1.5, "... and suspect only if its residual SAD exceeds the recent median by this factor"
    )
    # --- improvements over the paper (each measured on and off in bench/motion.py) ---
    predict: bool = _f(
        False,
        "start each pair from the previous pair's motion (full search when the result is "
        "doubtful): 15 % faster, but a mover entering the centre band can pull it (bench)",
    )
    subpixel: bool = _f(True, "sub-pixel parabola fit of the SAD minimum of every block")
    hard_reject: bool = _f(True, "drop blocks whose residual exceeds 3 rho (non-dominant motion)")
    inherit_textured: bool = _f(
        True,
        "a block without texture at a coarser level predicts nothing for the finer one "
        "(its children start from the textured blocks' median); the paper inherits all",
    )
    aperture: bool = _f(
        True,
        "a block on a straight edge constrains the motion only across the edge (its "
        "structure tensor weighs its residual); the paper weighs both directions alike",
    )
    match_finest_level: int = _f(
        1, "finest pyramid level block matching runs on (the paper: 0, the full image)"
    )
    direct_refine: bool = _f(
        True, "final direct intensity refinement of the similarity over the centre band"
    )
    direct_iters: int = _f(
        6,
        "most Gauss-Newton iterations of the direct refinement for frames up to 640 px "
        "wide; wider frames get proportionally more (12 at 1280)",
    )
    direct_band_frac: float = _f(
        0.0625, "width of the band used by the direct refinement, as a fraction of the width"
    )
    direct_sigma_frac: float = _f(
        0.04, "sigma of the direct refinement's centre-column weight, as a fraction of the width"
    )
    # test-sphere.jpg's bands (grid lines across, smooth gradients) held 0.35-0.55 against
    # 2.5-55 on the natural hard sweeps and 10-110 on the real clips; widened 4x, hard sweep
    # 5's turn came out 0.05 % long instead of 4.3 % short
    direct_min_x_energy: float = _f(
        1.0,
        "a band whose weighted mean squared x gradient (grey levels per px, squared) is "
        "below this says nothing of the pan: it is widened direct_wide_factor times",
    )
    direct_wide_factor: float = _f(
        4.0, "how many times a band without x gradient is widened (band and sigma)"
    )
    direct_level: int = _f(0, "finest pyramid level the direct refinement runs on")
    direct_levels: int = _f(1, "how many levels the direct refinement runs on, coarse to fine")
    direct_prior: float = _f(
        3.0,
        "weight of the block fit's scale and rotation as a prior of the direct refinement "
        "(0: the band alone decides)",
    )
    direct_rho_min: float = _f(
        5.0, "floor (grey levels) of the robust scale of the refinement's pixel re-weighting"
    )
    # --- the frame stride (dmpano's: a slow pan repeats itself from frame to frame) ---
    stride_frac: float = _f(
        0.025,
        "register a frame only once the camera has moved about this fraction of the frame "
        "width since the last one registered (the last pair's motion says how many frames "
        "on); the frames in between get cameras interpolated from their neighbours and do "
        "not enter the panorama; 0: every frame (the paper)",
    )
    max_stride: int = _f(6, "most input frames from one registered frame to the next")
    # --- zooming (§5, Fig. 8) ---
    rezoom: bool = _f(
        True,
        "re-zooming (§5, Fig. 8): a pair that zooms, or fails, is matched again after warping "
        "by its scale (predicted from the previous pair while a zoom goes on)",
    )
    rezoom_min_scale: float = _f(
        1.02, "a pair whose scale s (or 1 / s) exceeds this counts as zooming (re-zooming)"
    )
    rezoom_cycles: int = _f(2, "warp-and-rematch cycles of one re-zooming match")
    # --- large frames and large steps (dmpano's additions; stills taken while turning) ---
    work_max_side: int = _f(
        1280,
        "frames whose longer side exceeds this many pixels are registered shrunk to it "
        "(INTER_AREA), the motions reported in full-resolution pixels (0: never shrink)",
    )
    wide_init: bool = _f(
        True,
        "wide-baseline start: a pair the block matching finds no overlap for (stills 15-40 "
        "deg apart) is refined again from ORB feature matches (a RANSAC homography read as "
        "a similarity near the centre column) or, failing them, a coarse phase correlation, "
        "and from the previous pair's motion; the smallest residual wins",
    )
    wide_features: int = _f(1500, "ORB features detected per frame by the wide-baseline start")
    wide_side: int = _f(
        640, "the wide-baseline start works on the pyramid level whose longer side fits in this"
    )
    wide_min_inliers: int = _f(
        15, "fewest RANSAC inliers for the feature matches to give a wide-baseline start"
    )
    wide_min_response: float = _f(
        0.05, "weakest phase-correlation peak that gives a wide-baseline start"
    )
    wide_cycles: int = _f(
        2, "warp-and-rematch cycles (eq. 14-18) of a refinement from a wide-baseline start"
    )
    # --- when a pair cannot be registered ---
    min_gradient: float = _f(
        2.0, "frames whose strongest block has a smaller mean gradient are low-texture"
    )
    min_blocks: int = _f(6, "fewest textured blocks needed to register a pair")
    min_inlier_frac: float = _f(0.15, "fewest inlier blocks, as a fraction, to accept a motion")
    min_overlap_frac: float = _f(0.15, "least overlap of the registered pair, as a fraction")

    def direct_iters_for(self, width: int) -> int:
        """Gauss-Newton iterations for frames ``width`` pixels wide.

        The same motion is more pixels in a wider frame, so the refinement starts more
        pixels away and needs more steps (six left 1280x720 pairs unconverged: 1e-3 rad of
        roll a pair, against 1e-4 with twelve). Not simply more for all: a fully converged
        band lets a walker on it drag the motion (on a 384x288 sweep with sprites, 20
        steps raised the error on their frames from 0.12 to 0.19 px), which early
        stopping at six avoids.
        """
        return max(self.direct_iters, math.ceil(self.direct_iters * width / 640))

    def __post_init__(self) -> None:
        check_param(self.block_size >= 4, "block_size", "an integer >= 4", self.block_size)
        check_param(self.kappa > 0, "kappa", "a positive number", self.kappa)
        check_param(self.epsilon > 0, "epsilon", "a positive number", self.epsilon)
        check_param(self.max_iter >= 1, "max_iter", "an integer >= 1", self.max_iter)
        check_param(self.fine_radius >= 1, "fine_radius", "an integer >= 1", self.fine_radius)
        check_param(self.refine_cycles >= 0, "refine_cycles", "an integer >= 0", self.refine_cycles)
        check_param(
            0 < self.coarse_search_frac <= 1.0,
            "coarse_search_frac",
            "a fraction in (0, 1]",
            self.coarse_search_frac,
        )
        check_param(
            self.centre_sigma_frac > 0,
            "centre_sigma_frac",
            "a positive number",
            self.centre_sigma_frac,
        )
        check_param(
            0 < self.direct_band_frac <= 1.0,
            "direct_band_frac",
            "a fraction in (0, 1]",
            self.direct_band_frac,
        )
        check_param(
            self.direct_min_x_energy >= 0,
            "direct_min_x_energy",
            "a number >= 0",
            self.direct_min_x_energy,
        )
        check_param(
            self.direct_wide_factor >= 1.0,
            "direct_wide_factor",
            "a number >= 1",
            self.direct_wide_factor,
        )
        check_param(
            self.match_finest_level >= 0,
            "match_finest_level",
            "an integer >= 0",
            self.match_finest_level,
        )
        check_param(
            self.rezoom_min_scale > 1.0,
            "rezoom_min_scale",
            "a number > 1",
            self.rezoom_min_scale,
        )
        check_param(self.rezoom_cycles >= 1, "rezoom_cycles", "an integer >= 1", self.rezoom_cycles)
        check_param(self.direct_levels >= 1, "direct_levels", "an integer >= 1", self.direct_levels)
        check_param(
            self.work_max_side == 0 or self.work_max_side >= 8 * self.block_size,
            "work_max_side",
            f"0 or an integer >= 8 block sizes ({8 * self.block_size})",
            self.work_max_side,
        )
        check_param(
            self.wide_features >= 50, "wide_features", "an integer >= 50", self.wide_features
        )
        check_param(
            self.wide_side >= 4 * self.block_size,
            "wide_side",
            f"an integer >= 4 block sizes ({4 * self.block_size})",
            self.wide_side,
        )
        check_param(
            self.wide_min_inliers >= 3, "wide_min_inliers", "an integer >= 3", self.wide_min_inliers
        )
        check_param(
            0 < self.wide_min_response < 1,
            "wide_min_response",
            "a number in (0, 1)",
            self.wide_min_response,
        )
        check_param(self.wide_cycles >= 1, "wide_cycles", "an integer >= 1", self.wide_cycles)
        check_param(
            0 <= self.stride_frac < 0.5, "stride_frac", "a fraction in [0, 0.5)", self.stride_frac
        )
        check_param(self.max_stride >= 1, "max_stride", "an integer >= 1", self.max_stride)
        check_param(
            self.correction_window >= 1,
            "correction_window",
            "an integer >= 1",
            self.correction_window,
        )

    @classmethod
    def paper(cls, **overrides) -> MotionConfig:
        """The paper's method without dmpano's improvements (the baseline).

        The wide-baseline start is off (the paper starts every pair from no motion, §2.2)
        and every frame is registered (no frame stride);
        the working resolution stays: it only shrinks frames larger than ``work_max_side``
        (the paper's video is 320 x 240) to a size the method is tuned for.
        """
        base = dict(
            wide_init=False,
            stride_frac=0.0,
            subpixel=False,
            hard_reject=False,
            aperture=False,
            inherit_textured=False,
            direct_refine=False,
            refine_cycles=2,
            match_finest_level=0,
        )
        base.update(overrides)
        return cls(**base)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
