"""Configuration of ``dmpano watch``: a new video placed in a bundle's panorama and compared
with its background (the paper's full-view surveillance, §1)."""

from __future__ import annotations

from dataclasses import dataclass

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class WatchConfig:
    """Parameters of locating, change detection and events.

    The paper names the use (a DMP as the reference of a later video from the same spot,
    what differs from it being what happened) but gives no method or numbers for it; the
    detection itself is the objects stage's (§4 step 1: difference, region grouping,
    thresholds, morphology, :class:`dmpano.dynamic.config.ObjectsConfig`), and the numbers
    here are dmpano's, chosen on the synthetic watch sweeps of ``tests/test_watch.py``.
    """

    track_width: int = _f(
        480, "frames are registered shrunk by a whole factor to at most this width"
    )
    light_track_width: int = _f(
        640,
        "... and at most this width when registered on local contrast (another day's light)",
    )
    compare_width: int = _f(
        480,
        "frames are compared with the background at the panorama's own resolution, and at "
        "most this width",
    )
    normalise: bool = _f(
        True,
        "register local contrast (each pixel against its neighbourhood) rather than grey "
        "levels: another day's light changes a place's brightness region by region",
    )
    coast_s: float = _f(
        1.0,
        "after a lost frame (a flash, a passer-by in front of the lens, fog) the track "
        "resumes from the last placed camera for this long (s of video) before only the "
        "global search is left, which fog or a featureless view defeats",
    )
    features: int = _f(6000, "ORB features of the panorama for the global search")
    min_inliers: int = _f(20, "fewest RANSAC inliers for the global search to place a frame")
    max_residual: float = _f(
        25.0,
        "a placed frame whose mean grey-level difference from the background exceeds this "
        "is lost (a cut, or the camera left the panorama); it is searched for again",
    )
    motion_gaps: tuple[int, ...] = _f(
        (3, 10),
        "a changed region moves when it differs from the frame this many frames before "
        "(motion compensated); a slow walker shows against the longer gap",
    )
    moving_frac: float = _f(
        0.3, "... in at least this fraction of its pixels; else it is a change of the scene"
    )
    persist_s: float = _f(
        0.4, "a change of the scene must stay this long (s of video, seen) to be reported"
    )
    cell_px: int = _f(4, "the scene-change map's cell, panorama pixels")
    max_jump_frac: float = _f(
        0.25, "a mover's track continues to the nearest object within this fraction of the width"
    )
    max_gap_frames: int = _f(8, "a track not seen for this many frames has ended")
    min_track_frames: int = _f(5, "shorter tracks are dropped as noise")
    crop_every: int = _f(
        2, "a mover's crop (its sprite over the panorama) is written every this many frames"
    )
    crops_per_event: int = _f(
        12, "most crops an event holds in memory before it is reported (evenly over its time)"
    )

    def __post_init__(self) -> None:
        check_param(self.track_width >= 128, "track_width", "an integer >= 128", self.track_width)
        check_param(
            self.light_track_width >= 128,
            "light_track_width",
            "an integer >= 128",
            self.light_track_width,
        )
        check_param(
            self.compare_width >= 64, "compare_width", "an integer >= 64", self.compare_width
        )
        check_param(self.coast_s >= 0, "coast_s", "a number of seconds >= 0", self.coast_s)
        check_param(self.features >= 100, "features", "an integer >= 100", self.features)
        check_param(self.min_inliers >= 6, "min_inliers", "an integer >= 6", self.min_inliers)
        check_param(self.max_residual > 0, "max_residual", "a positive number", self.max_residual)
        check_param(
            len(self.motion_gaps) >= 1 and all(int(g) >= 1 for g in self.motion_gaps),
            "motion_gaps",
            "one or more integers >= 1",
            self.motion_gaps,
        )
        check_param(
            0 < self.moving_frac < 1, "moving_frac", "a fraction in (0, 1)", self.moving_frac
        )
        check_param(self.persist_s > 0, "persist_s", "a positive number", self.persist_s)
        check_param(self.cell_px >= 1, "cell_px", "an integer >= 1", self.cell_px)
        check_param(
            0 < self.max_jump_frac <= 1, "max_jump_frac", "a fraction in (0, 1]", self.max_jump_frac
        )
        check_param(
            self.max_gap_frames >= 1, "max_gap_frames", "an integer >= 1", self.max_gap_frames
        )
        check_param(
            self.min_track_frames >= 1, "min_track_frames", "an integer >= 1", self.min_track_frames
        )
        check_param(self.crop_every >= 1, "crop_every", "an integer >= 1", self.crop_every)
        check_param(
            self.crops_per_event >= 1, "crops_per_event", "an integer >= 1", self.crops_per_event
        )
