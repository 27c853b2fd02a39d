"""Multi-resolution representation (§5): zoom segments and zooming hot spots."""

from dmpano.multires.config import MultiresConfig

__all__ = ["MultiresConfig"]
