"""The DMP bundle on disk: a folder with ``manifest.json`` and the panorama images.

See ``docs/bundle.md`` for the layout and every manifest field.

Public API
----------
Bundle.open(path) -> Bundle : open and validate a bundle folder; ``manifest``, ``path``,
    ``frames``, ``cone``, ``panorama_image()``, ``frame_to_panorama(t, xy)``,
    ``panorama_to_frame(t, lr)``.
BundleWriter(out_dir, force=False) : context manager writing a bundle all-or-nothing;
    ``path``, ``write_image(name, img)``, ``write_json(name, obj)``.
validate_manifest(doc) : raise BundleError naming the first problem of a manifest.
FORMAT, VERSION : the manifest's ``format`` and ``version``.
cylinder_to_equirect(pano, focal_px, horizon_row) -> (image, gpano) : the cropped
    equirectangular copy of a 360° cylinder and its GPano fields.
write_jpeg_with_xmp(path, image, gpano) : a JPEG that 360° viewers recognise.
"""

from dmpano.bundle.bundle import Bundle
from dmpano.bundle.equirect import cylinder_to_equirect, read_xmp, write_jpeg_with_xmp
from dmpano.bundle.manifest import FORMAT, VERSION, build_section, validate_manifest
from dmpano.bundle.writer import BundleWriter

__all__ = [
    "FORMAT",
    "VERSION",
    "Bundle",
    "BundleWriter",
    "build_section",
    "cylinder_to_equirect",
    "read_xmp",
    "validate_manifest",
    "write_jpeg_with_xmp",
]
