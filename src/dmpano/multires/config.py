"""Configuration of the multi-resolution stage (§5)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class MultiresConfig:
    """Parameters of zoom segments and zooming hot spots (§5).

    The paper gives the level ratio (1.5 between selected frames, Fig. 9c); the
    thresholds are dmpano's, chosen on the synthetic zoom sweeps and the DAVIS clips of
    ``tests/test_multires*.py``.
    """

    zoom_spots: bool = _f(True, "find zoom segments and build zooming hot spots (§5)")
    level_ratio: float = _f(1.5, "scale ratio between successive levels of a hot spot (Fig. 9c)")
    min_rate: float = _f(
        1.003, "a frame zooms when its smoothed per-frame scale (or 1 / scale) exceeds this"
    )
    smooth: int = _f(5, "frames in the moving average of the per-frame log scale")
    min_zoom: float = _f(1.15, "least total zoom (widest to narrowest frame) of a segment")
    max_hold: int = _f(
        30, "most frames a zoom may hold still between two ramps and stay one segment"
    )
    max_ramp_pan: float = _f(
        1.0,
        "most frame widths the camera may pan over a segment's zooming pairs (a scale "
        "accumulated over a longer pan is the pairs' drift, not a zoom)",
    )
    base_tolerance: float = _f(
        1.02, "frames of a segment within this scale of its base frame stay in the panorama"
    )
    last_level_gap: float = _f(
        1.05, "a level closer than this ratio to the peak frame gives way to the peak"
    )

    def __post_init__(self) -> None:
        check_param(self.level_ratio > 1.05, "level_ratio", "a number > 1.05", self.level_ratio)
        check_param(self.min_rate > 1.0, "min_rate", "a number > 1", self.min_rate)
        check_param(self.smooth >= 1, "smooth", "an integer >= 1", self.smooth)
        check_param(self.min_zoom > 1.0, "min_zoom", "a number > 1", self.min_zoom)
        check_param(self.max_hold >= 0, "max_hold", "an integer >= 0", self.max_hold)
        check_param(self.max_ramp_pan > 0, "max_ramp_pan", "a positive number", self.max_ramp_pan)
        check_param(
            self.base_tolerance >= 1.0, "base_tolerance", "a number >= 1", self.base_tolerance
        )
        check_param(
            self.last_level_gap >= 1.0, "last_level_gap", "a number >= 1", self.last_level_gap
        )

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
