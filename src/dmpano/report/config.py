"""Configuration of the build report (issue 7)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class ReportConfig:
    """What ``report.html`` shows and how large it gets.

    The paper's modeling system (§6, Fig. 10) shows two successive frames, the optical
    flow over the first and their difference image, and the growing mosaic; the report
    shows the same for the frames worth a look (worst residuals, corrections, failures,
    the head-tail match), next to plots of the motion over all frames.
    """

    thumb_width: int = _f(320, "longest side (px) of the frame thumbnails of the chosen pairs")
    mosaic_width: int = _f(
        1200, "most width (px) of the mosaic and panorama thumbnails (height: a quarter)"
    )
    jpeg_quality: int = _f(75, "JPEG quality of the thumbnails (1-100)")
    worst_frames: int = _f(5, "how many pairs of largest residual are shown with their images")
    max_corrections: int = _f(6, "most corrected pairs shown with their images (all are listed)")
    max_failed: int = _f(6, "most failed pairs shown with their images (all are listed)")
    large_residual_ratio: float = _f(
        3.0, "a pair whose residual exceeds this many times the median is flagged"
    )

    def __post_init__(self) -> None:
        for name in ("thumb_width", "mosaic_width"):
            v = getattr(self, name)
            check_param(16 <= v <= 4096, name, "an integer in [16, 4096]", v)
        check_param(
            1 <= self.jpeg_quality <= 100,
            "jpeg_quality",
            "an integer in [1, 100]",
            self.jpeg_quality,
        )
        for name in ("worst_frames", "max_corrections", "max_failed"):
            v = getattr(self, name)
            check_param(0 <= v <= 100, name, "an integer in [0, 100]", v)
        check_param(
            self.large_residual_ratio > 1.0,
            "large_residual_ratio",
            "a number > 1",
            self.large_residual_ratio,
        )

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
