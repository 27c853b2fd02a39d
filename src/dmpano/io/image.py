"""Reading and writing single images with clear errors.

OpenCV's ``imread`` returns ``None`` and ``imwrite`` returns ``False`` on failure; these
wrappers raise :class:`~dmpano.errors.InputError` / :class:`~dmpano.errors.OutputError`
naming the file, and write atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import InputError, OutputError, check_param
from dmpano.io._cvlog import quiet_opencv
from dmpano.io.atomic import atomic_path, write_fix

#: image file extensions read from folders and globs (compared case-insensitively)
IMAGE_EXTENSIONS: tuple[str, ...] = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


def is_image_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` has one of :data:`IMAGE_EXTENSIONS` (case-insensitive)."""
    return Path(path).suffix.lower() in IMAGE_EXTENSIONS


def imread(path: str | os.PathLike, *, grey: bool = False) -> np.ndarray:
    """Read an image as 8-bit BGR (or grey).

    Grey images come back with 3 identical channels, alpha is dropped and 16-bit images
    are reduced to 8 bits (OpenCV's ``IMREAD_COLOR`` / ``IMREAD_GRAYSCALE``). The file is
    read with ``np.fromfile`` + ``cv2.imdecode``, so any path the OS accepts works.

    Parameters
    ----------
    path : str or os.PathLike
        The image file.
    grey : bool
        Return a single-channel image instead.

    Returns
    -------
    ndarray, shape (H, W, 3) (or (H, W) if ``grey``), uint8
        BGR channel order.

    Raises
    ------
    InputError
        The file does not exist, cannot be read, or is not an image OpenCV can decode.
    """
    check_param(isinstance(path, (str, os.PathLike)), "path", "a str or os.PathLike", path)
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p} does not exist; check the path")
    if p.is_dir():
        raise InputError(f"{p} is a folder, not an image file; pass an image file")
    try:
        data = np.fromfile(p, dtype=np.uint8)
    except OSError as exc:
        raise InputError(f"cannot read {p}: {exc.strerror or exc}; check its permissions") from exc
    image = None
    if data.size:
        flag = cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_COLOR
        with quiet_opencv():
            image = cv2.imdecode(data, flag)
    if image is None:
        what = "is empty" if data.size == 0 else "is corrupt or not an image OpenCV can decode"
        raise InputError(
            f"{p} {what}; replace or remove it "
            f"(readable formats: {', '.join(e[1:] for e in IMAGE_EXTENSIONS)})"
        )
    if not grey and image.ndim == 2:  # defensive: some decoders ignore IMREAD_COLOR
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    return image


def imwrite(path: str | os.PathLike, image: np.ndarray, params: list[int] | None = None) -> Path:
    """Write an image atomically; the format comes from the file extension.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file, e.g. ``out/mosaic.png``. Its folder must exist; an existing file
        is replaced.
    image : ndarray, shape (H, W), (H, W, 3) or (H, W, 4), uint8 (or uint16 for png/tiff)
        BGR(A) channel order.
    params : list of int, optional
        OpenCV encoder parameters, e.g. ``[cv2.IMWRITE_JPEG_QUALITY, 95]``.

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ParameterError
        ``image`` is not an image array.
    OutputError
        The extension is not a writable image format, the folder is missing or not
        writable, or encoding failed.
    """
    check_param(isinstance(path, (str, os.PathLike)), "path", "a str or os.PathLike", path)
    check_param(
        isinstance(image, np.ndarray)
        and image.dtype in (np.uint8, np.uint16)
        and (image.ndim == 2 or (image.ndim == 3 and image.shape[2] in (1, 3, 4)))
        and image.size > 0,
        "image",
        "a non-empty uint8/uint16 array of shape (H, W), (H, W, 3) or (H, W, 4)",
        _describe_array(image),
    )
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in IMAGE_EXTENSIONS:
        raise OutputError(
            f"cannot write {p}: {ext or 'no extension'} is not an image format; "
            f"use one of {', '.join(IMAGE_EXTENSIONS)}"
        )
    try:
        with quiet_opencv():
            ok, buf = cv2.imencode(ext, image, params or [])
    except cv2.error as exc:
        ok, buf = False, None
        detail = str(exc).strip().splitlines()[-1]
    else:
        detail = "the encoder refused the image"
    if not ok or buf is None:
        raise OutputError(
            f"cannot write {p}: encoding {ext} failed ({detail}); "
            "try another format or an 8-bit image"
        )
    with atomic_path(p) as tmp:
        try:
            buf.tofile(tmp)
        except OSError as exc:
            raise OutputError(f"cannot write {p}: {exc.strerror or exc}; {write_fix(exc)}") from exc
    return p


def _describe_array(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"ndarray {value.dtype} {value.shape}"
    return type(value).__name__
