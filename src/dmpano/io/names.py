"""File names that are not UTF-8: shown escaped, and handed to OpenCV through a link.

On POSIX a file name is bytes; Python holds the bytes that are not UTF-8 as lone
surrogates (``bad\\udcffname.mp4``). Such a string cannot be encoded to UTF-8: JSON and
HTML writers fail on it, and OpenCV, which hands the name to FFmpeg as UTF-8, crashes.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from dmpano.errors import InputError


def display_path(path: str | os.PathLike) -> str:
    """``path`` as text that any UTF-8 file or terminal takes.

    The bytes of a name that is not UTF-8 are written ``\\xNN`` (``bad\\xffname.mp4``), as
    ``ls -b`` shows them; a UTF-8 name is returned unchanged.
    """
    return os.fsencode(path).decode("utf-8", "backslashreplace")


def is_utf8(path: str | os.PathLike) -> bool:
    """Whether ``path`` encodes to UTF-8 (what OpenCV needs)."""
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def make_alias(path: str | os.PathLike, folder: Path) -> Path:
    """A symbolic link in ``folder`` to ``path`` (absolute), under a plain ASCII name that
    keeps an ASCII suffix; the target need not exist yet (a file about to be written).

    Raises
    ------
    InputError
        The link cannot be made; the message says to rename the file.
    """
    path = Path(path)
    suffix = path.suffix if path.suffix.isascii() else ""
    link = Path(folder) / f"file{suffix}"
    if not link.is_symlink():
        try:
            os.symlink(os.path.abspath(path), link)
        except OSError as exc:
            raise InputError(
                f"cannot open {display_path(path)}: its name is not UTF-8 and no link to it "
                f"can be made ({exc.strerror or exc}); rename it"
            ) from exc
    return link


@contextlib.contextmanager
def utf8_alias(path: str | os.PathLike) -> Iterator[Path]:
    """Context manager yielding a UTF-8 name for ``path``: itself when it is one, else a
    link to it in a private temporary folder (removed on exit). Give it to OpenCV's
    ``VideoCapture``, ``VideoWriter``, ``imread`` or ``imwrite``."""
    if is_utf8(path):
        yield Path(path)
        return
    folder = Path(tempfile.mkdtemp(prefix="dmpano-name-"))
    try:
        yield make_alias(path, folder)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
