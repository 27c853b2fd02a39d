"""Keep OpenCV's and FFmpeg's own log lines off stderr; dmpano's errors say it in one line."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import cv2

# FFmpeg prints its own complaints ("moov atom not found" ...) straight to stderr. OpenCV
# reads this variable once, when its FFmpeg backend first opens a file. A value set by
# the user wins.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")


@contextlib.contextmanager
def quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's log (``[ WARN:0] ...``) for the duration of the block."""
    logging = getattr(getattr(cv2, "utils", None), "logging", None)
    if logging is None:  # pragma: no cover - very old or stripped builds
        yield
        return
    old = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        logging.setLogLevel(old)
