"""Configuration of the moving-object stage (§4). Defaults are the paper's where it gives one."""

from __future__ import annotations

from dataclasses import dataclass, fields

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class ObjectsConfig:
    """Parameters of moving-object detection, contours, tracks and the dynamic mosaic (§4).

    The paper gives the method (a three-frame difference after motion compensation, region
    grouping, morphology, an active contour minimised by dynamic programming, objects
    pasted every ten frames in Fig. 7c) but few numbers; the others are dmpano's, chosen
    on the synthetic sweeps of ``tests/test_dynamic.py`` and the DAVIS clips.
    """

    enabled: bool = _f(True, "detect and extract moving objects (§4)")
    # --- detection, step (1) of §4 ---
    frame_gap: int = _f(1, "the difference images pair each frame with frame t-gap and t+gap")
    smooth_sigma: float = _f(1.5, "Gaussian blur (px) of the difference before region grouping")
    threshold_mads: float = _f(
        6.0, "a pixel moves when its difference exceeds the median by this many robust sigmas"
    )
    threshold_min: float = _f(12.0, "... and exceeds this many grey levels in any case")
    misregistration_px: float = _f(
        1.0,
        "the threshold is at least this many pixels times the local intensity gradient "
        "(textured ground misregistered or re-coded by a lossy video is not motion)",
    )
    # 1 on test-sphere's hard sweep 5 (no movers; lines misplaced by the pairs' 1-3 px):
    # 138 -> 10 frames with false objects, the panorama 25.9 -> 35.1 dB; but on DAVIS at
    # half size F 0.741 / 0.860 / 0.819 -> 0.729 / 0.899 / 0.627 (bmx-trees, scooter-black,
    # car-shadow: a slow car's edges are what moves): off by default
    shift_tolerance_px: int = _f(
        0,
        "a pixel differs from a neighbour frame by how far it lies outside that frame's "
        "values within this many pixels (0: the value under it); a thin line the motion "
        "compensation misplaces by as much then does not differ",
    )
    border_frac: float = _f(
        0.05, "the threshold doubles within this fraction of the frame's smaller side of its edges"
    )
    seed_px: int = _f(
        5,
        "the pixels over the threshold must hold a disc this wide (px) to seed an object: "
        "specks (sun glints on water, single leaves) do not; 0 or 1 = off",
    )
    region_threshold_frac: float = _f(
        0.7, "within the regions of large residuals, the threshold is this fraction of it"
    )
    work_side: int = _f(
        480,
        "larger frames are analysed shrunk by a whole factor to at most this longer side "
        "(masks, contours and sprites come back at full size; re-registration stays at "
        "full size)",
    )
    close_px: int = _f(9, "diameter of the morphological closing that fills gaps (px)")
    group_px: int = _f(
        15, "regions closer than this (px) are grouped into one object (large-scale grouping)"
    )
    min_area_frac: float = _f(0.001, "smallest object, as a fraction of the frame area")
    # --- contour, steps (2)-(3) ---
    snake: bool = _f(True, "refine each mask's outline with the active contour (steps 2-3)")
    spacing_frac: float = _f(
        0.04, "control-point spacing as a fraction of the square root of the object's area"
    )
    spacing_min: float = _f(2.0, "smallest control-point spacing (px)")
    spacing_max: float = _f(8.0, "largest control-point spacing (px)")
    search_px: int = _f(2, "each control point moves at most this far along its normal per step")
    alpha: float = _f(0.5, "weight of the continuity term (spacing kept even)")
    beta: float = _f(0.5, "weight of the curvature term away from corners")
    corner_angle_deg: float = _f(
        35.0, "turning angle at which the curvature weight is halved (corners bend freely)"
    )
    motion_weight: float = _f(0.5, "share of the motion-difference edges in the image term")
    max_iter: int = _f(40, "most dynamic-programming passes of one contour")
    # --- registration ignoring movers, sprites, mosaic ---
    reregister: bool = _f(True, "register again each pair with the detected objects excluded")
    confirm: bool = _f(
        True,
        "once the cameras are solved, drop the objects that vanish when the frames are "
        "differenced again with them (the pairs' misregistration, not movers)",
    )
    confirm_overlap: float = _f(
        0.25, "an object is confirmed when this share of its area is found moving again"
    )
    exclude_margin_px: int = _f(
        4, "the objects' masks grow by this much before registration and the median ignore them"
    )
    hold_frames: int = _f(
        5,
        "a frame holding under 80 % of the object area of a frame this close keeps its "
        "objects, carried by the cameras, out of the median background too (a mover the "
        "detection missed for a frame or two is not painted in); 0 = off",
    )
    track_max_jump_frac: float = _f(
        0.25, "a track continues to the nearest object within this fraction of the frame width"
    )
    min_track_frames: int = _f(5, "shorter tracks are dropped as noise")
    still_frac: float = _f(
        0.25,
        "a track whose position in the panorama spans less than this fraction of its "
        "object's size is background (a high-contrast edge misregistered), not a mover; "
        "nor is one that stays at the frame's edge, moving with the camera (0 = keep both)",
    )
    join_max_distance: float = _f(
        0.3,
        "a track continues an earlier one (the same object seen again after the camera "
        "turned away) when the colours of their sprites differ by at most this "
        "(Bhattacharyya distance of hue-saturation histograms; 0 = never)",
    )
    join_max_speed_frac: float = _f(
        0.02,
        "... and the object need not have moved faster than this fraction of the frame "
        "width per frame in the panorama meanwhile",
    )
    paste_every: int = _f(
        10, "the dynamic mosaic pastes each object every this many frames (Fig. 7c)"
    )

    def __post_init__(self) -> None:
        check_param(self.frame_gap >= 1, "frame_gap", "an integer >= 1", self.frame_gap)
        check_param(self.smooth_sigma >= 0, "smooth_sigma", "a number >= 0", self.smooth_sigma)
        check_param(
            isinstance(self.shift_tolerance_px, int) and self.shift_tolerance_px >= 0,
            "shift_tolerance_px",
            "an integer >= 0",
            self.shift_tolerance_px,
        )
        check_param(
            self.threshold_mads > 0, "threshold_mads", "a positive number", self.threshold_mads
        )
        check_param(self.seed_px >= 0, "seed_px", "an integer >= 0", self.seed_px)
        check_param(self.hold_frames >= 0, "hold_frames", "an integer >= 0", self.hold_frames)
        check_param(self.work_side >= 64, "work_side", "an integer >= 64", self.work_side)
        check_param(self.close_px >= 1, "close_px", "an integer >= 1", self.close_px)
        check_param(self.group_px >= 0, "group_px", "an integer >= 0", self.group_px)
        check_param(
            0 < self.min_area_frac < 1, "min_area_frac", "a fraction in (0, 1)", self.min_area_frac
        )
        check_param(
            0 < self.spacing_min <= self.spacing_max,
            "spacing_min",
            f"a positive number <= spacing_max ({self.spacing_max})",
            self.spacing_min,
        )
        check_param(self.search_px >= 1, "search_px", "an integer >= 1", self.search_px)
        check_param(
            0.0 <= self.motion_weight <= 1.0,
            "motion_weight",
            "a fraction in [0, 1]",
            self.motion_weight,
        )
        check_param(self.max_iter >= 1, "max_iter", "an integer >= 1", self.max_iter)
        check_param(0 <= self.still_frac < 1, "still_frac", "a fraction in [0, 1)", self.still_frac)
        check_param(
            self.min_track_frames >= 1, "min_track_frames", "an integer >= 1", self.min_track_frames
        )
        check_param(
            0.0 <= self.join_max_distance <= 1.0,
            "join_max_distance",
            "a number in [0, 1]",
            self.join_max_distance,
        )
        check_param(
            self.join_max_speed_frac >= 0,
            "join_max_speed_frac",
            "a number >= 0",
            self.join_max_speed_frac,
        )
        check_param(self.paste_every >= 1, "paste_every", "an integer >= 1", self.paste_every)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
