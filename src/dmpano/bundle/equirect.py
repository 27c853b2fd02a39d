"""The cropped-equirectangular copy of a 360° cylindrical panorama, with GPano XMP metadata.

Ordinary 360° viewers (Google Photos, Facebook, Pannellum, Marzipano, ...) show an
equirectangular image undistorted when its JPEG carries Google's *Photo Sphere* XMP fields
(namespace ``http://ns.google.com/photos/1.0/panorama/``, prefix ``GPano``). A panorama
that covers only a band of latitudes is stored *cropped*: the image is the band, and
``FullPano*`` / ``CroppedArea*`` say where it sits in the full ``W x W/2`` sphere.

Conventions
-----------
Cylinder (the input, ``H x W``): column ``x`` (pixel centre) looks at yaw
``2 pi (x + 0.5) / W``; row ``y`` is at height ``h = (y - horizon_row) / f`` on a cylinder
of radius 1 (y down, so ``h > 0`` is below the horizon), i.e. at latitude ``atan(h)``
(positive *down* here, like the rows).

Full equirectangular image (``W x Hf`` with ``Hf = W // 2``): column ``x`` has the same yaw
as cylinder column ``x``; row ``y_e`` (pixel centre) is at latitude
``pi (y_e + 0.5) / Hf - pi / 2`` (``-90°`` at the top edge, ``+90°`` at the bottom edge,
the equator on the boundary between rows ``Hf/2 - 1`` and ``Hf/2``). The cropped image
holds rows ``[top, top + Hc)`` of it, the rows that meet the latitudes the cylinder covers.
"""

from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import escape

import cv2
import numpy as np

from dmpano.errors import InputError, OutputError, ParameterError, check_param
from dmpano.io.atomic import atomic_write_bytes

#: signature that starts the payload of an XMP APP1 segment (the namespace, then NUL)
XMP_HEADER = b"http://ns.adobe.com/xap/1.0/\x00"
#: the GPano (Photo Sphere) namespace
GPANO_NS = "http://ns.google.com/photos/1.0/panorama/"
_RDF_NS = "http://www.w3.org/1999/02/22-rdf-syntax-ns#"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9]*$")
_INT = re.compile(r"^[+-]?[0-9]+$")


def _check_image(image: object, name: str) -> None:
    check_param(
        isinstance(image, np.ndarray)
        and image.dtype == np.uint8
        and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3, 4)))
        and image.size > 0,
        name,
        "a non-empty uint8 array of shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4)",
        f"ndarray {image.dtype} {image.shape}" if isinstance(image, np.ndarray) else image,
    )


def equirect_rows(
    height: int, width: int, focal_px: float, horizon_row: float
) -> tuple[int, int, int]:
    """Which rows of the full equirectangular image a cylinder covers.

    Parameters
    ----------
    height, width : int
        Cylinder size in pixels (``width`` columns are 360°).
    focal_px : float
        Cylinder radius in pixels (row ``y`` is at height ``(y - horizon_row) / focal_px``).
    horizon_row : float
        Cylinder row of the horizon (latitude 0).

    Returns
    -------
    (full_height, top, rows) : (int, int, int)
        ``full_height = width // 2``; the crop is rows ``[top, top + rows)`` of the full
        image: every row whose extent meets the cylinder's latitudes
        ``atan((-0.5 - horizon_row) / f)`` .. ``atan((height - 0.5 - horizon_row) / f)``.
    """
    full = width // 2
    lat_top = math.atan((-0.5 - horizon_row) / focal_px)
    lat_bot = math.atan((height - 0.5 - horizon_row) / focal_px)
    e_top = full * (lat_top + math.pi / 2) / math.pi  # row-edge coordinate, 0 at the top
    e_bot = full * (lat_bot + math.pi / 2) / math.pi
    top = min(max(math.floor(e_top + 1e-9), 0), full - 1)
    bottom = min(max(math.ceil(e_bot - 1e-9), top + 1), full)
    return full, top, bottom - top


def cylinder_to_equirect(
    pano: np.ndarray, focal_px: float, horizon_row: float, max_width: int = 0
) -> tuple[np.ndarray, dict]:
    """Reproject a 360° cylindrical panorama to a cropped equirectangular image.

    Columns are kept (both images put yaw ``2 pi (x + 0.5) / W`` at column ``x``), so the
    warp is a vertical resampling: output row ``y_e`` of the full image, at latitude
    ``lat = pi (top + y_e + 0.5) / Hf - pi / 2``, samples cylinder row
    ``horizon_row + focal_px * tan(lat)`` (``cv2.remap``, bilinear, edge rows replicated).
    Far from the horizon the cylinder is sampled more sparsely than its own rows (by
    ``(2 pi f / W) / cos(lat)^2``); no anti-aliasing filter is applied.

    A cylinder wider than ``max_width`` is first shrunk to that width (``cv2.INTER_AREA``,
    both axes by the same factor, the focal length and the horizon row with it), so that
    the image fits the largest texture a WebGL viewer loads in one piece; ``W`` below is
    then the shrunk width.

    Parameters
    ----------
    pano : ndarray, shape (H, W) or (H, W, C), uint8
        The cylinder, exactly 360° wide (column ``W`` would be column 0 again); ``W >= 2``.
    focal_px : float
        Cylinder radius in pixels (for a true cylinder of a 360° panorama ``W / (2 pi)``).
    horizon_row : float
        Row of the horizon in ``pano`` (pixel-centre coordinates; may be fractional or
        outside the image).
    max_width : int, optional
        Widest output in pixels (>= 2); 0 (the default) keeps the cylinder's width.

    Returns
    -------
    image : ndarray, shape (Hc, W) or (Hc, W, C), uint8
        Rows ``[top, top + Hc)`` of the full ``W x W // 2`` equirectangular image.
    gpano : dict
        ``ProjectionType`` (``"equirectangular"``), ``UsePanoramaViewer`` (True),
        ``FullPanoWidthPixels`` (W), ``FullPanoHeightPixels`` (``W // 2``),
        ``CroppedAreaImageWidthPixels`` (W), ``CroppedAreaImageHeightPixels`` (Hc),
        ``CroppedAreaLeftPixels`` (0), ``CroppedAreaTopPixels`` (top): ready for
        :func:`write_jpeg_with_xmp` and for the manifest's ``panorama.equirect``.

    Raises
    ------
    ParameterError
        ``pano`` is not a uint8 image at least 2 px wide, ``focal_px`` is not a finite
        number > 0, ``horizon_row`` not a finite number or ``max_width`` neither 0 nor
        an integer >= 2.
    """
    _check_image(pano, "pano")
    check_param(pano.shape[1] >= 2, "pano", "an image at least 2 pixels wide", pano.shape)
    check_param(
        isinstance(focal_px, int | float | np.floating)
        and not isinstance(focal_px, bool)
        and math.isfinite(focal_px)
        and focal_px > 0,
        "focal_px",
        "a finite number > 0",
        focal_px,
    )
    check_param(
        isinstance(horizon_row, int | float | np.number)
        and not isinstance(horizon_row, bool)
        and math.isfinite(horizon_row),
        "horizon_row",
        "a finite number",
        horizon_row,
    )
    check_param(
        isinstance(max_width, int | np.integer)
        and not isinstance(max_width, bool)
        and (max_width == 0 or max_width >= 2),
        "max_width",
        "0 (no cap) or an integer number of pixels >= 2",
        max_width,
    )
    h, w = pano.shape[:2]
    f, hz = float(focal_px), float(horizon_row)
    if max_width and w > max_width:
        # one factor for both axes keeps it a cylinder; the rows' own factor (the height
        # is rounded) says where the horizon and the focal length went
        new_h = max(1, round(h * int(max_width) / w))
        one_channel = pano.ndim == 3 and pano.shape[2] == 1
        pano = cv2.resize(pano, (int(max_width), new_h), interpolation=cv2.INTER_AREA)
        if one_channel:  # cv2 drops a single channel axis
            pano = pano[:, :, None]
        sy = new_h / h
        h, w, f, hz = new_h, int(max_width), f * sy, (hz + 0.5) * sy - 0.5
    full, top, rows = equirect_rows(h, w, f, hz)
    lat = math.pi * (top + np.arange(rows, dtype=np.float64) + 0.5) / full - math.pi / 2
    src_y = np.clip(hz + f * np.tan(lat), -2.0, h + 1.0)
    map_y = np.repeat(src_y.astype(np.float32)[:, None], w, axis=1)
    map_x = np.repeat(np.arange(w, dtype=np.float32)[None, :], rows, axis=0)
    out = cv2.remap(pano, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    if pano.ndim == 3 and out.ndim == 2:  # cv2 drops a single channel axis
        out = out[:, :, None]
    gpano = {
        "ProjectionType": "equirectangular",
        "UsePanoramaViewer": True,
        "FullPanoWidthPixels": w,
        "FullPanoHeightPixels": full,
        "CroppedAreaImageWidthPixels": w,
        "CroppedAreaImageHeightPixels": rows,
        "CroppedAreaLeftPixels": 0,
        "CroppedAreaTopPixels": top,
    }
    return out, gpano


def _xmp_value(key: str, value: object) -> str:
    if isinstance(value, bool):
        return "True" if value else "False"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        check_param(math.isfinite(value), f"gpano[{key!r}]", "a finite number", value)
        return repr(float(value))
    check_param(isinstance(value, str), f"gpano[{key!r}]", "a bool, int, float or str", value)
    return escape(value)


def xmp_packet(gpano: dict) -> bytes:
    """A complete XMP packet holding ``gpano`` as ``GPano:`` properties.

    Parameters
    ----------
    gpano : dict
        Property name (``ProjectionType``, ...) -> bool, int, float or str.

    Returns
    -------
    bytes
        UTF-8 ``<?xpacket ...?><x:xmpmeta>...</x:xmpmeta><?xpacket end="w"?>``.
    """
    check_param(isinstance(gpano, dict), "gpano", "a dict", type(gpano).__name__)
    lines = []
    for key, value in gpano.items():
        check_param(
            isinstance(key, str) and bool(_NAME.match(key)),
            "gpano",
            "property names made of ASCII letters and digits",
            key,
        )
        lines.append(f"   <GPano:{key}>{_xmp_value(key, value)}</GPano:{key}>")
    body = "\n".join(lines)
    text = (
        '<?xpacket begin="\ufeff" id="W5M0MpCehiHzreSzNTczkc9d"?>\n'
        '<x:xmpmeta xmlns:x="adobe:ns:meta/" x:xmptk="dmpano">\n'
        f' <rdf:RDF xmlns:rdf="{_RDF_NS}">\n'
        f'  <rdf:Description rdf:about="" xmlns:GPano="{GPANO_NS}">\n'
        f"{body}\n"
        "  </rdf:Description>\n"
        " </rdf:RDF>\n"
        "</x:xmpmeta>\n"
        '<?xpacket end="w"?>'
    )
    return text.encode("utf-8")


def jpeg_with_xmp(jpeg: bytes, packet: bytes) -> bytes:
    """Splice an XMP APP1 segment into a JPEG byte string.

    The segment goes right after SOI, or after the JFIF APP0 segment when the stream
    starts with one (JFIF wants APP0 first; ``cv2.imencode`` writes it).

    Parameters
    ----------
    jpeg : bytes
        A complete JPEG file without XMP.
    packet : bytes
        The XMP packet (see :func:`xmp_packet`).

    Raises
    ------
    ParameterError
        ``jpeg`` does not start with SOI, or the packet does not fit one segment (64 KiB).
    """
    check_param(jpeg[:2] == b"\xff\xd8", "jpeg", "JPEG data starting with SOI", jpeg[:4])
    payload = XMP_HEADER + packet
    if len(payload) + 2 > 0xFFFF:
        raise ParameterError(
            f"gpano: the XMP packet is {len(payload)} bytes, more than one APP1 segment holds "
            "(65533); pass fewer or shorter properties"
        )
    segment = b"\xff\xe1" + (len(payload) + 2).to_bytes(2, "big") + payload
    pos = 2
    if jpeg[2:4] == b"\xff\xe0" and jpeg[6:11] == b"JFIF\x00":
        pos = 4 + int.from_bytes(jpeg[4:6], "big")
    return jpeg[:pos] + segment + jpeg[pos:]


def write_jpeg_with_xmp(
    path: str | os.PathLike, image: np.ndarray, gpano: dict, quality: int = 92
) -> Path:
    """Write ``image`` as a JPEG carrying ``gpano`` as XMP metadata, atomically.

    The JPEG is encoded by ``cv2.imencode``; the XMP packet (namespace
    ``http://ns.adobe.com/xap/1.0/``) is spliced in as an APP1 segment after SOI (after
    the JFIF APP0 segment) and the bytes are written with
    :func:`dmpano.io.atomic_write_bytes`.

    Parameters
    ----------
    path : str or os.PathLike
        Destination, ``.jpg`` or ``.jpeg``; its folder must exist.
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        BGR channel order.
    gpano : dict
        GPano properties, e.g. the second result of :func:`cylinder_to_equirect`.
    quality : int
        JPEG quality, 1-100.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ParameterError
        Bad ``image``, ``gpano`` or ``quality``.
    OutputError
        ``path`` is not a .jpg/.jpeg name, or cannot be written.
    """
    check_param(isinstance(path, str | os.PathLike), "path", "a str or os.PathLike", path)
    _check_image(image, "image")
    check_param(
        isinstance(quality, int) and not isinstance(quality, bool) and 1 <= quality <= 100,
        "quality",
        "an int in [1, 100]",
        quality,
    )
    p = Path(path)
    if p.suffix.lower() not in (".jpg", ".jpeg"):
        raise OutputError(f"cannot write {p}: XMP metadata is written to JPEG only; name it .jpg")
    packet = xmp_packet(gpano)
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise OutputError(f"cannot write {p}: JPEG encoding failed; pass an 8-bit image")
    return atomic_write_bytes(p, jpeg_with_xmp(buf.tobytes(), packet))


def _typed(text: str) -> object:
    t = text.strip()
    if t in ("True", "False"):
        return t == "True"
    if _INT.match(t):
        return int(t)
    try:
        return float(t)
    except ValueError:
        return t


def read_xmp(path: str | os.PathLike) -> dict:
    """The GPano properties of a JPEG's XMP packet (the inverse of :func:`write_jpeg_with_xmp`).

    Both RDF spellings are read: child elements (``<GPano:X>v</GPano:X>``, what dmpano
    writes) and attributes (``GPano:X="v"``). Values are typed: ``True``/``False`` ->
    bool, integers -> int, other numbers -> float, the rest str.

    Parameters
    ----------
    path : str or os.PathLike
        A JPEG file.

    Returns
    -------
    dict
        GPano property name -> value; empty when the file has no XMP packet or no GPano
        properties.

    Raises
    ------
    InputError
        The file cannot be read, is not a JPEG, or its XMP packet is not well-formed XML.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {p}: {exc.strerror or exc}; check the path") from exc
    if data[:2] != b"\xff\xd8":
        raise InputError(f"{p} is not a JPEG file (no SOI marker); pass a .jpg written by dmpano")
    packet = None
    i = 2
    while i + 4 <= len(data) and packet is None:
        if data[i] != 0xFF:
            raise InputError(f"{p}: corrupt JPEG marker at byte {i}; re-create the file")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xDA, 0xD9):  # start of scan / end of image: no more headers
            break
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        seg = data[i + 4 : i + 2 + length]
        if marker == 0xE1 and seg.startswith(XMP_HEADER):
            packet = seg[len(XMP_HEADER) :]
        i += 2 + length
    if packet is None:
        return {}
    try:
        root = ET.fromstring(packet)
    except ET.ParseError as exc:
        raise InputError(
            f"{p}: the XMP packet is not well-formed XML ({exc}); re-create it"
        ) from exc
    out: dict = {}
    prefix = "{" + GPANO_NS + "}"
    for desc in root.iter("{" + _RDF_NS + "}Description"):
        for key, value in desc.attrib.items():
            if key.startswith(prefix):
                out[key[len(prefix) :]] = _typed(value)
        for child in desc:
            if child.tag.startswith(prefix):
                out[child.tag[len(prefix) :]] = _typed(child.text or "")
    return out
