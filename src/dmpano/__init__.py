"""dmpano: dynamic and multi-resolution 360° panoramas from hand-held video.

After Zhu, Xu, Riseman & Hanson, *Fast Construction of Dynamic and Multi-Resolution
360° Panorama from Video Sequences*, UMass TR 99-10 (1999).
"""

from dmpano.errors import DmpanoError

__version__ = "0.1.0"

__all__ = ["DmpanoError", "__version__"]
