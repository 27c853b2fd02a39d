"""Input and output: frame sources (video, image folder, glob), images, atomic files.

Public API
----------
open_frames(spec, start=0, stop=None, step=1) -> FrameSource : stream frames of a video,
    a folder of images or a glob pattern.
require_frames(source, minimum=2) -> iterator of Frame : the same frames, checked to be
    at least ``minimum``.
Frame : ``index`` (input frame number) and ``image`` (H x W x 3 uint8 BGR).
prefetch(items, depth=4) -> iterator : the same items, read ahead on a second thread.
imread(path) / imwrite(path, image) : single images, with clear errors; writes are atomic.
atomic_path(path) / atomic_write_text(path, text) / atomic_write_bytes(path, data) : every
    output file goes through these.
check_apart(output, inputs) / check_replaceable(folder, force, is_ours, what) : an output
    never touches the input, and ``--force`` replaces only an old output or an empty folder.
"""

import importlib

# eager: light, and its name is its module's (a lazy import of the module would shadow it)
from dmpano.io.prefetch import prefetch as prefetch

#: where each public name lives: imported on first use, so that a module needing only
#: :mod:`dmpano.io.atomic` (the viewer's commands, the CLI's start) does not load OpenCV
_WHERE = {
    **dict.fromkeys(
        [
            "atomic_path",
            "atomic_write_bytes",
            "atomic_write_text",
            "check_apart",
            "check_output_path",
            "check_replaceable",
            "make_folder",
        ],
        "atomic",
    ),
    **dict.fromkeys(
        [
            "DEFAULT_FPS",
            "Frame",
            "FrameSource",
            "ImageSource",
            "VideoSource",
            "natural_key",
            "natural_path_key",
            "open_frames",
            "require_frames",
        ],
        "frames",
    ),
    **dict.fromkeys(["IMAGE_EXTENSIONS", "imread", "imwrite", "is_image_file"], "image"),
}


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(importlib.import_module(f"dmpano.io.{_WHERE[name]}"), name)
        globals()[name] = value  # found directly from now on
        return value
    raise AttributeError(f"module 'dmpano.io' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = sorted([*_WHERE, "prefetch"])
