"""Configuration of the coded panorama's fit (:mod:`dmpano.coding.refine`); kept apart so
that building the command line imports nothing heavy."""

from __future__ import annotations

from dataclasses import dataclass

from dmpano.config import param as _f
from dmpano.errors import check_param


@dataclass(frozen=True)
class RefineConfig:
    """How the coded panorama is fitted to the frames (dmpano's own; the paper codes the
    mosaic as it is)."""

    scale: float = _f(1.5, "coded panorama pixels per frame pixel (1 keeps the bundle's size)")
    iterations: int = _f(
        8, "back-projection passes over the frames (0: the bundle's median, the source unread)"
    )
    #: sprite pixels and this many pixels around them are left out of the fit
    sprite_margin: int = _f(2, "pixels around each sprite left out of the fit")

    def __post_init__(self) -> None:
        check_param(1.0 <= self.scale <= 4.0, "scale", "a factor in 1-4", self.scale)
        check_param(
            isinstance(self.iterations, int) and 0 <= self.iterations <= 100,
            "iterations",
            "an int in 0-100",
            self.iterations,
        )
        check_param(self.sprite_margin >= 0, "sprite_margin", ">= 0", self.sprite_margin)
