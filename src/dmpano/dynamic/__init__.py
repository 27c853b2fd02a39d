"""Moving objects (§4 of the paper): detection by the three-frame difference after motion
compensation, contours by a dynamic-programming active contour, sprites, tracks, and the
dynamic mosaic.

Public API
----------
ObjectsConfig : frozen dataclass of every parameter.
find_objects(frames, motions, focal, config) -> (ObjectsResult, motions) : the stage.
locate(result, geo), link_tracks(result, geo, config) : panorama positions and tracks.
dynamic_mosaic(panorama, result, geo, config) -> image : Fig. 7c.
write_objects(writer, result, dynamic) -> dict : sprites and the manifest section.
"""

from dmpano.dynamic.config import ObjectsConfig
from dmpano.dynamic.output import write_objects
from dmpano.dynamic.stage import FrameObject, ObjectsResult, find_objects
from dmpano.dynamic.track import dynamic_mosaic, link_tracks, locate

__all__ = [
    "FrameObject",
    "ObjectsConfig",
    "ObjectsResult",
    "dynamic_mosaic",
    "find_objects",
    "link_tracks",
    "locate",
    "write_objects",
]
