"""Frame sources: a video file, a folder of images or a glob pattern, streamed frame by frame.

:func:`open_frames` inspects the input cheaply (it decodes one frame) and returns a
:class:`FrameSource`. Iterating the source yields :class:`Frame` objects one at a time:
memory does not grow with the length of the input. Every problem with the input is an
:class:`~dmpano.errors.InputError` whose one-line message names the file and the fix.
"""

from __future__ import annotations

import glob
import logging
import math
import os
import re
import shutil
import tempfile
import weakref
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from dmpano.errors import InputError, check_param
from dmpano.io._cvlog import quiet_opencv
from dmpano.io.image import IMAGE_EXTENSIONS, imread, is_image_file
from dmpano.io.names import display_path, is_utf8, make_alias

#: frames per second reported for image sequences, which carry no timing
DEFAULT_FPS: float = 30.0

#: consecutive frames that fail to decode before a video is taken to end there (within
#: the count the container announces; past it the first failure ends it). As long as
#: x264's default key frame interval, so that a group of pictures lost to one damaged
#: key frame is skipped, not taken for the end
MAX_UNDECODABLE_RUN: int = 250

log = logging.getLogger(__name__)

_GLOB_CHARS = re.compile(r"[*?\[]")
_DIGITS = re.compile(r"(\d+)")


@dataclass(frozen=True, eq=False)
class Frame:
    """One input frame.

    Attributes
    ----------
    index : int
        Input frame number: position in the video, or in the naturally sorted list of
        images, counted from 0 before any ``start``/``step`` selection.
    image : ndarray, shape (H, W, 3), uint8
        BGR channel order.
    """

    index: int
    image: np.ndarray


def natural_key(name: str) -> tuple:
    """Sort key ordering digit runs by value: ``img2.png`` < ``img10.png``.

    Letters compare case-insensitively; names that tie (``img2`` and ``img02``) fall back
    to their exact spelling, so the order is total and reproducible.
    """
    parts = _DIGITS.split(name)
    key = tuple(int(p) if i % 2 else p.casefold() for i, p in enumerate(parts))
    return (key, name)


def natural_path_key(path: str | os.PathLike) -> tuple:
    """:func:`natural_key` applied per path component (folders first, then the file name)."""
    return tuple(natural_key(part) for part in Path(path).parts)


def _is_index(value: object) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def _check_selection(start: object, stop: object, step: object) -> tuple[int, int | None, int]:
    check_param(_is_index(start) and start >= 0, "start", "an integer >= 0", start)
    check_param(_is_index(step) and step >= 1, "step", "an integer >= 1", step)
    check_param(
        stop is None or (_is_index(stop) and stop > start),
        "stop",
        f"None or an integer > start ({start}) (stop is exclusive, like range)",
        stop,
    )
    return int(start), None if stop is None else int(stop), int(step)


class FrameSource:
    """A sequence of frames read on demand (base of the video and image sources).

    Attributes
    ----------
    path : pathlib.Path
        The video file, the folder, or the glob pattern as given.
    kind : {"video", "images"}
    width, height : int
        Frame size in pixels (of the first selected frame; all frames must share it).
    fps : float
        Frames per second of the video; :data:`DEFAULT_FPS` for images or when the video
        does not say.
    start, stop, step : int, int or None, int
        The selection ``range(start, stop, step)`` over input frame numbers.
    input_count : int or None
        Frames in the input before selection: exact for images; for videos the count the
        container reports (it may be wrong), or None when it reports none.

    Notes
    -----
    There is deliberately no ``__len__``: a video's frame count is only a claim until the
    stream has been read. Use :attr:`frame_count`, which may be None.
    """

    kind: Literal["video", "images"]
    #: the folder a glob's matches are kept out of (see :func:`open_frames`)
    exclude: str | os.PathLike | None = None

    def __init__(
        self,
        path: Path,
        *,
        width: int,
        height: int,
        fps: float,
        input_count: int | None,
        start: int,
        stop: int | None,
        step: int,
    ) -> None:
        self.path = path
        self.width = int(width)
        self.height = int(height)
        #: (W, H) of the frames as decoded (and cropped); ``width, height`` once
        #: :meth:`read_at` has shrunk them
        self.decoded_size = (self.width, self.height)
        self.fps = float(fps)
        self.input_count = input_count
        self.start = start
        self.stop = stop
        self.step = step
        #: selected frames decoded by the last iteration that reached the end (None before)
        self.frames_read: int | None = None
        #: selected frames of that iteration that failed to decode and were skipped
        self.frames_undecodable: int = 0

    @property
    def frame_count(self) -> int | None:
        """Number of selected frames, or None when the input length is unknown."""
        if self.input_count is None:
            return None
        end = self.input_count if self.stop is None else min(self.stop, self.input_count)
        return len(range(self.start, end, self.step))

    def read_at(self, size: tuple[int, int]) -> None:
        """Deliver every frame resized to ``size`` = (w, h) from now on (INTER_AREA), e.g.
        a build at a working resolution; :attr:`width` and :attr:`height` become ``size``
        and :meth:`info` adds the decoded size as ``decoded_width`` / ``decoded_height``.

        Pixel convention: a decoded pixel x lands at ``(x + 0.5) * w / W - 0.5``.
        """
        check_param(
            isinstance(size, tuple)
            and len(size) == 2
            and all(_is_index(v) and v >= 1 for v in size),
            "size",
            "a (width, height) tuple of positive integers",
            size,
        )
        self.width, self.height = int(size[0]), int(size[1])

    def _deliver(self, image: np.ndarray) -> np.ndarray:
        """A decoded frame at the delivered size (see :meth:`read_at`)."""
        if (self.width, self.height) == self.decoded_size:
            return image
        return cv2.resize(image, (self.width, self.height), interpolation=cv2.INTER_AREA)

    def selects(self, index: int) -> bool:
        """Whether input frame ``index`` is in the ``start``/``stop``/``step`` selection."""
        if index < self.start or (self.stop is not None and index >= self.stop):
            return False
        return (index - self.start) % self.step == 0

    def info(self) -> dict:
        """JSON-ready description of the source (for ``motion.json`` and reports).

        Returns
        -------
        dict
            ``path`` (str; bytes of a name that is not UTF-8 written ``\\xNN``, see
            :func:`display_path`), ``kind``, ``width``, ``height``, ``fps``,
            ``frame_count`` (selected, as the container announces; None when it does
            not), ``input_count``, ``start``, ``stop``, ``step``, ``input_bytes`` and
            ``input_mtime_ns`` (see :func:`input_stamp`: what a batch compares to tell
            that a bundle is still the input's), and, once the frames
            have been read to the end, ``frames_announced`` (= ``frame_count``),
            ``frames_read`` (decoded) and ``frames_undecodable`` (skipped); a video whose
            metadata rotates its frames (applied on reading) adds ``orientation_deg``,
            an HDR video ``hdr_transfer``.
        """
        doc = {
            "path": display_path(self.path),
            "kind": self.kind,
            "width": self.width,
            "height": self.height,
            **(
                {}
                if self.decoded_size == (self.width, self.height)
                else {"decoded_width": self.decoded_size[0], "decoded_height": self.decoded_size[1]}
            ),
            "fps": self.fps,
            "frame_count": self.frame_count,
            "input_count": self.input_count,
            "start": self.start,
            "stop": self.stop,
            "step": self.step,
            **input_stamp(self.inputs()),
        }
        if getattr(self, "orientation_deg", 0):
            doc["orientation_deg"] = self.orientation_deg
        if getattr(self, "hdr_transfer", None):
            doc["hdr_transfer"] = self.hdr_transfer
        if self.frames_read is not None:
            doc["frames_announced"] = self.frame_count
            doc["frames_read"] = self.frames_read
            doc["frames_undecodable"] = self.frames_undecodable
        return doc

    def shortfall(self) -> str | None:
        """One line saying how many frames were read of how many were announced, when
        frames were skipped or missing; None when every announced frame was read (or
        the input has not been read to its end)."""
        if self.frames_read is None:
            return None
        announced = self.frame_count
        bad = self.frames_undecodable
        missing = 0 if announced is None else max(0, announced - self.frames_read - bad)
        if bad == 0 and missing == 0:
            return None
        total = "?" if announced is None else str(announced)
        notes = []
        if bad:
            was = "was" if bad == 1 else "were"
            notes.append(f"{bad} could not be decoded and {was} skipped")
        if missing:
            last = "the last one is" if missing == 1 else f"the last {missing} are"
            notes.append(f"{last} missing: the file may be truncated")
        return (
            f"{self.describe()}: read {self.frames_read} of the {total} frames it announces "
            f"({'; '.join(notes)}); the panorama is built from the frames read"
        )

    def inputs(self) -> list[Path]:
        """The files and folders this source reads (which an output must not touch)."""
        return [self.path]

    def __iter__(self) -> Iterator[Frame]:  # pragma: no cover - abstract
        raise NotImplementedError

    def read_frame(self, index: int) -> Frame:  # pragma: no cover - abstract
        """Read input frame ``index`` (random access, ignoring the selection)."""
        raise NotImplementedError

    def close(self) -> None:
        """Release any open file handles (iteration opens and closes its own)."""

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        """Short human description, e.g. ``video clip.mp4`` or ``folder frames``."""
        return f"{self.kind} {display_path(self.path)}"

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(path={str(self.path)!r}, {self.width}x{self.height}, "
            f"fps={self.fps:g}, frame_count={self.frame_count}, "
            f"start={self.start}, stop={self.stop}, step={self.step})"
        )


class VideoSource(FrameSource):
    """Frames of a video file decoded by OpenCV's FFmpeg backend, read sequentially.

    Every iteration opens its own ``cv2.VideoCapture`` and decodes from the first frame,
    skipping unselected frames with ``grab()`` (no colour conversion, no copy). Only one
    frame is held at a time.
    """

    kind = "video"

    def __init__(self, path: Path, *, start: int, stop: int | None, step: int) -> None:
        self._link_dir: Path | None = None
        self._finalizer = None
        self.path = path
        cap = self._capture()
        try:
            ok, first = cap.read()
            if not ok or first is None:
                raise InputError(
                    f"video {path} has 0 frames OpenCV can decode; re-export it "
                    "(for example to mp4) or pass a folder of images"
                )
            reported = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            fps = cap.get(cv2.CAP_PROP_FPS)
            # the display rotation the container asks for (a phone held upright); OpenCV
            # applies it (CAP_PROP_ORIENTATION_AUTO), so the frames come out as shown
            orientation = cap.get(cv2.CAP_PROP_ORIENTATION_META)
            pixel_format = cap.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT)
        finally:
            cap.release()
        first = _as_bgr(first)
        height, width = first.shape[:2]
        input_count = int(reported) if math.isfinite(reported) and reported >= 1 else None
        fps = fps if math.isfinite(fps) and fps > 0 else DEFAULT_FPS
        super().__init__(
            path,
            width=width,
            height=height,
            fps=fps,
            input_count=input_count,
            start=start,
            stop=stop,
            step=step,
        )
        #: the rotation (degrees, 0, 90, 180 or 270) the video's metadata asks for and
        #: that OpenCV applied to every frame
        self.orientation_deg = int(orientation) % 360 if math.isfinite(orientation) else 0
        #: the HDR transfer the stream declares ("PQ, SMPTE ST 2084", "HLG, ARIB
        #: STD-B67"), or None; its frames are read without tone mapping (see hdr_warning)
        self.hdr_transfer = (
            _hdr_transfer(self._openable_path()) if _deep_pixels(pixel_format) else None
        )
        self._cap: cv2.VideoCapture | None = None
        self._cap_next = 0  #: input index the random-access capture reads next

    def _capture(self) -> cv2.VideoCapture:
        return _open_capture(self.path, self._openable_path())

    def _openable_path(self) -> Path:
        """The path to give FFmpeg: :attr:`path`, or a link to it under a UTF-8 name.

        OpenCV hands the name to FFmpeg as UTF-8; a name that is not (``bad\\xffname.mp4``)
        crashes ``cv2.VideoCapture``. Such a file is opened through a symbolic link with
        a plain name in a private temporary folder, removed with the source.
        """
        if is_utf8(self.path):
            return self.path
        if self._link_dir is None or not self._link_dir.is_dir():
            self._link_dir = Path(tempfile.mkdtemp(prefix="dmpano-name-"))
            self._finalizer = weakref.finalize(
                self, shutil.rmtree, str(self._link_dir), ignore_errors=True
            )
        return make_alias(self.path, self._link_dir)

    def __iter__(self) -> Iterator[Frame]:
        """The selected frames in order; a frame that fails to decode is skipped.

        Reading goes on past undecodable frames (a damaged stretch in the middle of the
        file) and ends at the first failure past the frame count the container
        announces, or after :data:`MAX_UNDECODABLE_RUN` failures in a row (a truncated
        file). Once the end is reached, :attr:`frames_read` and
        :attr:`frames_undecodable` hold the counts (see :meth:`shortfall`).

        Frames delivered smaller than decoded (:meth:`read_at`) from the first frame on
        are decoded by PyAV when it is installed, which scales them in the decoder's own
        pixel format (swscale's area filter) before converting them to BGR: a 4K frame
        costs about half of OpenCV's full-size conversion and ``cv2.resize``. So are the
        frames of an HDR video (:attr:`hdr_transfer`), whatever the selection: OpenCV's
        reader turns a PQ clip's frames into a saturated blue, PyAV converts them as
        they are coded (without tone mapping, see :func:`hdr_warning`).
        """
        scaled = self.start == 0 and (self.width, self.height) != self.decoded_size
        if self.hdr_transfer or (scaled and _pyav()):
            return self._iter_pyav()
        return self._iter_opencv()

    def _iter_pyav(self) -> Iterator[Frame]:
        """:meth:`__iter__` by PyAV, frames scaled by swscale (see there)."""
        self.frames_read = None
        read = undecodable = 0
        stop = self.stop

        def wanted(i: int) -> bool:  # the selection, and the stop to break at
            return self.selects(i) or (stop is not None and i >= stop)

        for index, image in self._decode_pyav(wanted):
            if stop is not None and index >= stop:
                break
            if image is None:
                undecodable += 1
            else:
                read += 1
                yield Frame(index, image)
        self.frames_read, self.frames_undecodable = read, undecodable

    def _decode_pyav(
        self, wanted: Callable[[int], bool]
    ) -> Iterator[tuple[int, np.ndarray | None]]:
        """(input index, BGR image at the delivered size) of every frame ``wanted``
        accepts, decoded by PyAV from the first frame (the others are decoded, not
        converted); a wanted frame that fails to decode comes as (index, None). Ends after
        :data:`MAX_UNDECODABLE_RUN` failures in a row."""
        import av

        rotate = _ROTATE.get(self.orientation_deg)
        w, h = (self.width, self.height)
        if self.orientation_deg in (90, 270):  # scaled before the rotation
            w, h = h, w
        index = run = 0
        with av.open(str(self._openable_path())) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"  # frame and slice threads, as OpenCV's decoder
            for packet in container.demux(stream):
                try:
                    decoded = packet.decode()
                except av.error.FFmpegError:
                    if packet.size:  # a damaged frame; the flush packet has no data
                        if wanted(index):
                            yield index, None
                        index += 1
                        run += 1
                        if run >= MAX_UNDECODABLE_RUN:
                            return
                    continue
                for vf in decoded:
                    run = 0
                    if wanted(index):
                        if (vf.width, vf.height) != self._coded_size():
                            self._size_changed(index, vf.width, vf.height)
                        image = vf.to_ndarray(
                            width=w, height=h, format="bgr24", interpolation="AREA"
                        )
                        yield index, image if rotate is None else cv2.rotate(image, rotate)
                    index += 1

    def _coded_size(self) -> tuple[int, int]:
        """(W, H) of the frames as stored, before the display rotation."""
        w, h = self.decoded_size
        return (h, w) if self.orientation_deg in (90, 270) else (w, h)

    def _size_changed(self, index: int, width: int, height: int):
        w, h = self.decoded_size
        raise InputError(
            f"frame {index} of video {self.path} is {width}x{height} but "
            f"the first frame is {w}x{h}; re-encode it at one size"
        )

    def _iter_opencv(self) -> Iterator[Frame]:
        """:meth:`__iter__` by OpenCV's FFmpeg backend (see there)."""
        self.frames_read = None
        read = undecodable = 0
        cap = self._capture()
        try:
            index = 0
            if self.start > 0:  # seek rather than decode the frames before the selection
                cap.set(cv2.CAP_PROP_POS_FRAMES, self.start)
                if int(cap.get(cv2.CAP_PROP_POS_FRAMES)) == self.start:
                    index = self.start
                else:  # the container cannot tell where it is: read from the start
                    cap.release()
                    cap = self._capture()
            run = 0  # failures in a row
            pending = 0  # selected frames among them: undecodable once a later one decodes
            while self.stop is None or index < self.stop:
                selected = self.selects(index)
                if selected:
                    ok, image = cap.read()
                    ok = ok and image is not None
                else:
                    ok = cap.grab()
                if ok:
                    undecodable += pending
                    run = pending = 0
                    if selected:
                        read += 1
                        yield Frame(index, self._checked(image, index))
                else:
                    past_end = self.input_count is not None and index >= self.input_count
                    run += 1
                    if past_end or run >= MAX_UNDECODABLE_RUN:
                        break
                    pending += selected
                index += 1
            self.frames_read, self.frames_undecodable = read, undecodable
        finally:
            cap.release()

    def read_frame(self, index: int) -> Frame:
        """Read input frame ``index`` by seeking (``CAP_PROP_POS_FRAMES``).

        Consecutive indices are read without seeking. Seeking is exact for the usual
        codecs (FFmpeg decodes forward from the previous key frame).

        Raises
        ------
        ParameterError
            ``index`` is not an integer >= 0.
        InputError
            The frame cannot be decoded (past the end of the video).
        """
        check_param(_is_index(index) and index >= 0, "index", "an integer >= 0", index)
        index = int(index)
        if self.hdr_transfer:  # through PyAV, as the iteration (see __iter__)
            for at, image in self._decode_pyav(lambda i: i == index):
                if at == index and image is not None:
                    return Frame(index, image)
                break
            raise self._unreadable(index)
        if self._cap is None:
            self._cap = self._capture()
            self._cap_next = 0
        if index != self._cap_next:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, image = self._cap.read()
        if not ok or image is None:
            self._cap_next = -1  # unknown position: seek next time
            raise self._unreadable(index)
        self._cap_next = index + 1
        return Frame(index, self._checked(image, index))

    def _unreadable(self, index: int) -> InputError:
        count = "" if self.input_count is None else f" (it reports {self.input_count} frames)"
        return InputError(
            f"cannot read frame {index} of video {self.path}{count}; ask for an earlier frame"
        )

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        if self._finalizer is not None:  # the link is made again if the source is read again
            self._finalizer()
            self._finalizer = None
            self._link_dir = None

    def _checked(self, image: np.ndarray, index: int) -> np.ndarray:
        image = _as_bgr(image)
        w, h = self.decoded_size
        if image.shape[:2] != (h, w):
            raise InputError(
                f"frame {index} of video {self.path} is {image.shape[1]}x{image.shape[0]} but "
                f"the first frame is {w}x{h}; re-encode it at one size"
            )
        return self._deliver(image)


#: stills whose sizes differ by at most this fraction of the smallest (per side) are
#: centre-cropped to one size (a phone's or a scanner's crop); larger differences are refused
SIZE_TOLERANCE = 0.05

#: EXIF orientations that swap width and height (OpenCV's decoder applies them)
_TRANSPOSED = (5, 6, 7, 8)


def _header_size(path: Path) -> tuple[int, int] | None:
    """``(W, H)`` of an image file as :func:`~dmpano.io.imread` will return it, read from
    its header (Pillow decodes nothing here), or None when the header is unreadable
    (the file is then checked when it is read)."""
    import warnings

    from PIL import Image

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # DecompressionBombWarning: nothing is decoded
            with Image.open(path) as im:
                w, h = im.size
                if im.getexif().get(0x0112, 1) in _TRANSPOSED:
                    w, h = h, w
    except (OSError, ValueError, SyntaxError):
        return None
    return int(w), int(h)


def _fit(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Centre-crop (or pad by replicating the border) ``image`` (H', W', 3) to
    ``(height, width, 3)``; the image centres stay within half a pixel."""
    h, w = image.shape[:2]
    y0, x0 = max(0, (h - height) // 2), max(0, (w - width) // 2)
    image = image[y0 : y0 + min(h, height), x0 : x0 + min(w, width)]
    h, w = image.shape[:2]
    if (w, h) == (width, height):
        return np.ascontiguousarray(image)
    top, left = (height - h) // 2, (width - w) // 2
    return cv2.copyMakeBorder(
        image, top, height - h - top, left, width - w - left, cv2.BORDER_REPLICATE
    )


def _close_in_size(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether two sizes differ by at most :data:`SIZE_TOLERANCE` of the smaller, per side."""
    return all(abs(x - y) <= SIZE_TOLERANCE * min(x, y) for x, y in zip(a, b, strict=True))


class ImageSource(FrameSource):
    """Frames from a list of image files (a folder or a glob), read one at a time.

    Stills whose sizes differ by a few pixels (at most :data:`SIZE_TOLERANCE` of the
    smallest, per side: a phone's or a scanner's crop) are accepted: the source's size is
    the smallest width and height of the selected images, read from their headers at
    open, and every image is centre-cropped to it (one logged warning says so). Sizes
    further apart are refused at open, naming the smallest and the largest image.

    Attributes
    ----------
    files : tuple of pathlib.Path
        Every matched image in natural order; input frame ``i`` is ``files[i]``.
    """

    kind = "images"

    def __init__(
        self, path: Path, files: list[Path], *, start: int, stop: int | None, step: int
    ) -> None:
        self.files = tuple(files)
        ref = self.files[start] if start < len(self.files) else self.files[0]
        first = imread(ref)
        self._ref_file = ref
        self._ref_size = (first.shape[1], first.shape[0])
        width, height = self._common_size(ref, (first.shape[1], first.shape[0]), start, stop, step)
        super().__init__(
            path,
            width=width,
            height=height,
            fps=DEFAULT_FPS,
            input_count=len(self.files),
            start=start,
            stop=stop,
            step=step,
        )

    def _common_size(
        self, ref: Path, ref_size: tuple[int, int], start: int, stop: int | None, step: int
    ) -> tuple[int, int]:
        """The smallest width and height of the selected images (see the class notes)."""
        end = len(self.files) if stop is None else min(stop, len(self.files))
        sizes = {ref: ref_size}
        for f in self.files[start:end:step]:
            if f != ref:
                size = _header_size(f)
                if size is not None:
                    sizes[f] = size
        for side in (0, 1):  # the images furthest apart along a side that differs too much
            a = min(sizes, key=lambda f, k=side: sizes[f][k])
            b = max(sizes, key=lambda f, k=side: sizes[f][k])
            if not _close_in_size((sizes[a][side],), (sizes[b][side],)):
                raise InputError(
                    f"images differ in size: {a} is {sizes[a][0]}x{sizes[a][1]} but {b} is "
                    f"{sizes[b][0]}x{sizes[b][1]} (more than {100 * SIZE_TOLERANCE:.0f}% "
                    "apart); resize them to one size"
                )
        width = min(s[0] for s in sizes.values())
        height = min(s[1] for s in sizes.values())
        if any(s != (width, height) for s in sizes.values()):
            large = max(sizes, key=lambda f: sizes[f][0] * sizes[f][1])
            log.warning(
                "the images differ slightly in size (from %dx%d to %dx%d, %s): every image "
                "is centre-cropped to %dx%d",
                width,
                height,
                *sizes[large],
                large,
                width,
                height,
            )
        return width, height

    def __iter__(self) -> Iterator[Frame]:
        self.frames_read = None
        end = len(self.files) if self.stop is None else min(self.stop, len(self.files))
        read = 0
        for index in range(self.start, end, self.step):
            yield self.read_frame(index)
            read += 1
        self.frames_read, self.frames_undecodable = read, 0

    def read_frame(self, index: int) -> Frame:
        """Read input frame ``index``, i.e. ``files[index]``.

        Raises
        ------
        ParameterError
            ``index`` is outside ``[0, len(files))``.
        InputError
            The file is corrupt, or its size differs from the source's by more than
            :data:`SIZE_TOLERANCE` (a smaller difference is centre-cropped or padded).
        """
        n = len(self.files)
        check_param(_is_index(index) and 0 <= index < n, "index", f"an integer in [0, {n})", index)
        file = self.files[int(index)]
        image = imread(file)
        size = (image.shape[1], image.shape[0])
        w, h = self.decoded_size
        if size != (w, h) and _close_in_size(size, (w, h)):
            image = _fit(image, w, h)
        if image.shape[:2] != (h, w):
            raise InputError(
                f"images differ in size: {file} is {image.shape[1]}x{image.shape[0]} but "
                f"{self._ref_file} is {self._ref_size[0]}x{self._ref_size[1]}"
                + ("" if self._ref_size == (w, h) else f" (the images are cropped to {w}x{h})")
                + "; resize them to one size"
            )
        image = self._deliver(image)
        return Frame(int(index), image)

    def describe(self) -> str:
        if self.path.is_dir():
            return f"folder {display_path(self.path)}"
        if len(self.files) == 1 and self.files[0] == self.path:
            return f"image {display_path(self.path)}"
        return f"images matching {display_path(self.path)!r}"

    def inputs(self) -> list[Path]:
        """The folder, or the matched files of a glob (which an output must not touch)."""
        if self.path.is_dir() or (len(self.files) == 1 and self.files[0] == self.path):
            return [self.path]
        return list(self.files)


def input_stamp(paths: list[Path]) -> dict:
    """Size and modification time of the files an input is read from: a video file, or
    the images of a folder (directly inside it) or of a glob.

    Parameters
    ----------
    paths : list of Path
        :meth:`FrameSource.inputs`: files and folders.

    Returns
    -------
    dict
        ``input_bytes`` (int, the files' total size) and ``input_mtime_ns`` (int, the
        newest file's ``st_mtime_ns``); both 0 when nothing can be read.
    """
    size = newest = 0
    for path in paths:
        try:
            files = (
                [e for e in os.scandir(path) if e.is_file() and is_image_file(e.name)]
                if os.path.isdir(path)
                else [Path(path)]
            )
            for f in files:
                st = f.stat()
                size += st.st_size
                newest = max(newest, st.st_mtime_ns)
        except OSError:
            continue  # gone or unreadable: the stamp then matches no later state
    return {"input_bytes": size, "input_mtime_ns": newest}


#: cv2.rotate code of each display rotation OpenCV applies (CAP_PROP_ORIENTATION_META)
_ROTATE = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}


#: FFmpeg's transfer characteristics (AVColorTransferCharacteristic) of HDR video
_HDR_TRANSFERS = {16: "PQ, SMPTE ST 2084", 18: "HLG, ARIB STD-B67"}


def _deep_pixels(fourcc: float) -> bool:
    """Whether the stream's pixel format (OpenCV's CAP_PROP_CODEC_PIXEL_FORMAT, FFmpeg's
    raw tag) may hold more than 8 bits, as HDR needs: FFmpeg tags those formats with their
    bit depth as a byte (``Y3`` 11 10 for 10-bit 4:2:0), the 8-bit ones with letters
    (``I420``, ``NV12``); an unknown format is probed too. Reading the transfer takes
    PyAV, whose import costs 0.15 s: spared on the 8-bit clips."""
    if not math.isfinite(fourcc) or fourcc <= 0:
        return True
    tag = int(fourcc).to_bytes(4, "little", signed=False) if fourcc < 2**32 else b""
    return not tag or any(c < 32 or c > 126 for c in tag)


def _hdr_transfer(path: Path) -> str | None:
    """The HDR transfer a video's stream declares (PyAV reads the header), or None."""
    if not _pyav():
        return None
    import av

    try:
        with av.open(str(path)) as container:
            trc = container.streams.video[0].codec_context.color_trc
    except (av.error.FFmpegError, IndexError, OSError):
        return None
    return _HDR_TRANSFERS.get(int(trc)) if trc is not None else None


def _pyav() -> bool:
    """Whether PyAV can be imported (the fast path of shrunk frames, see VideoSource)."""
    try:
        import av  # noqa: F401
    except ImportError:
        return False
    return True


def _as_bgr(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def _open_capture(path: Path, openable: Path | None = None) -> cv2.VideoCapture:
    with quiet_opencv():
        cap = cv2.VideoCapture(str(openable or path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        cap.release()
        path = display_path(path)
        raise InputError(
            f"{path} is not a video OpenCV can decode (FFmpeg cannot open it: it may be "
            "empty, truncated or not a video); convert it to mp4 or pass a folder of images"
        )
    return cap


def _folder_images(folder: Path) -> list[Path]:
    try:
        entries = list(folder.iterdir())
    except OSError as exc:
        raise InputError(
            f"cannot list folder {folder}: {exc.strerror or exc}; check its permissions"
        ) from exc
    files = [p for p in entries if not p.name.startswith(".") and is_image_file(p) and p.is_file()]
    if not files:
        raise InputError(
            f"folder {folder} contains no images ({' '.join(e[1:] for e in IMAGE_EXTENSIONS)}); "
            "put the frames directly in it or pass a video file"
        )
    return sorted(files, key=natural_path_key)


def _glob_images(pattern: str, exclude: Path | None = None) -> list[Path]:
    matches = [Path(p) for p in glob.glob(pattern, recursive=True)]
    matches = [p for p in matches if p.is_file()]
    if exclude is not None and matches:  # the output's own files (an old bundle) are not frames
        out = Path(os.path.abspath(exclude)).resolve()
        kept = [p for p in matches if not p.resolve().is_relative_to(out)]
        if not kept:
            raise InputError(
                f"the pattern {pattern!r} matches only files inside the output "
                f"{display_path(exclude)}; match the frames, not the output"
            )
        matches = kept
    if not matches:
        raise InputError(
            f"the pattern {pattern!r} matches no files; check it (and quote it so the shell "
            "does not expand it)"
        )
    files = [p for p in matches if is_image_file(p)]
    if not files:
        raise InputError(
            f"the pattern {pattern!r} matches {len(matches)} files but no images "
            f"({' '.join(e[1:] for e in IMAGE_EXTENSIONS)}); match image files"
        )
    return sorted(files, key=natural_path_key)


def open_frames(
    spec: str | os.PathLike,
    *,
    start: int = 0,
    stop: int | None = None,
    step: int = 1,
    exclude: str | os.PathLike | None = None,
) -> FrameSource:
    """Open a video file, a folder of images or a glob pattern as a stream of frames.

    Parameters
    ----------
    spec : str or os.PathLike
        * a video file: anything OpenCV's FFmpeg backend decodes (mp4, avi, mov, mkv ...);
        * a folder: its image files (extensions jpg jpeg png bmp tif tiff webp, any case;
          hidden files skipped) in natural order, ``img2.png`` before ``img10.png``;
        * a glob pattern (contains ``*``, ``?`` or ``[``; ``**`` recurses): the matching
          image files, in natural order;
        * a single image file: a sequence of one frame.
        An existing path is never read as a pattern.
    start, stop, step : int, int or None, int
        Select input frames ``range(start, stop, step)`` by input frame number; ``stop``
        is exclusive and None means the end.
    exclude : str or os.PathLike, optional
        A folder whose files a glob never matches: the old output about to be replaced
        (a recursive pattern would otherwise read an old bundle's images as frames).

    Returns
    -------
    FrameSource
        ``kind`` is ``"video"`` or ``"images"``. Iterate it for :class:`Frame` objects.

    Raises
    ------
    ParameterError
        ``spec``, ``start``, ``stop`` or ``step`` has a wrong type or value.
    InputError
        The path does not exist, is not a decodable video, the video has no frames, the
        folder or pattern holds no images, or the first selected image is corrupt.
        Mixed image sizes and later corrupt images are reported when they are reached.

    Notes
    -----
    Opening decodes one frame. Use :func:`require_frames` to insist on a minimum number
    of frames.
    """
    check_param(
        isinstance(spec, (str, os.PathLike)) and str(spec) != "",
        "spec",
        "a non-empty path to a video, a folder of images or a glob pattern",
        spec,
    )
    start, stop, step = _check_selection(start, stop, step)
    text = os.path.expanduser(os.fspath(spec))
    path = Path(text)
    if path.is_dir():
        return ImageSource(path, _folder_images(path), start=start, stop=stop, step=step)
    if path.exists():
        if not os.access(path, os.R_OK):
            raise InputError(f"{path} is not readable (permission denied); fix its permissions")
        if not path.is_file():  # a device or a pipe: reading it could block forever
            raise InputError(
                f"{path} is neither a regular file nor a folder; pass a video file, a folder "
                "of images or a glob pattern"
            )
        if is_image_file(path):
            return ImageSource(path, [path], start=start, stop=stop, step=step)
        return VideoSource(path, start=start, stop=stop, step=step)
    if _GLOB_CHARS.search(text):
        files = _glob_images(text, None if exclude is None else Path(exclude))
        source = ImageSource(path, files, start=start, stop=stop, step=step)
        source.exclude = exclude
        return source
    raise InputError(
        f"{path} does not exist; pass a video file, a folder of images or a glob pattern "
        "such as 'frames/*.png'"
    )


def hdr_warning(source: FrameSource) -> str | None:
    """Log, once per call, that an HDR video's frames are read without tone mapping (logger
    ``dmpano.io.frames``), with the fix; return the line (None for SDR or images)."""
    transfer = getattr(source, "hdr_transfer", None)
    if not transfer:
        return None
    line = (
        f"video {source.path} is HDR ({transfer}): its frames are read without tone "
        "mapping, so the panorama's colours come out flat and pale; film or export it as "
        "SDR (a phone's 'most compatible' setting), or convert it first: ffmpeg -i IN -vf "
        "zscale=t=linear:npl=100,tonemap=hable,zscale=t=bt709:m=bt709:r=tv,format=yuv420p OUT"
    )
    log.warning("%s", line)
    return line


def warn_shortfall(source: FrameSource) -> str | None:
    """Log :meth:`FrameSource.shortfall` as a warning (logger ``dmpano.io.frames``) when
    there is one; return it."""
    line = source.shortfall()
    if line is not None:
        log.warning("%s", line)
    return line


def _selection_text(source: FrameSource) -> str:
    parts = []
    if source.start:
        parts.append(f"start={source.start}")
    if source.stop is not None:
        parts.append(f"stop={source.stop}")
    if source.step != 1:
        parts.append(f"step={source.step}")
    return ", ".join(parts)


def _too_few(source: FrameSource, got: int, minimum: int, *, read: bool) -> InputError:
    noun = "frame" if got == 1 else "frames"
    sel = _selection_text(source)
    verb = "read from" if read else ("selected from" if sel else "in")
    where = f"{verb} {source.describe()}"
    notes = [sel] if sel else []
    if read and source.input_count is not None:
        notes.append(f"it reports {source.input_count} frames")
    if notes:
        where += f" ({'; '.join(notes)})"
    fix = "widen the selection (lower start or step, raise stop)" if sel else "pass a longer input"
    return InputError(f"only {got} {noun} {where}; need at least {minimum}; {fix}")


def require_frames(source: FrameSource, minimum: int = 2) -> Iterator[Frame]:
    """Check that ``source`` has at least ``minimum`` selected frames; iterate it.

    The check is done twice: now, from :attr:`FrameSource.frame_count` when it is known
    (cheap, nothing is decoded), and again while iterating, because a video's reported
    frame count may be wrong: if the stream ends before ``minimum`` frames the iterator
    raises :class:`~dmpano.errors.InputError` instead of ending quietly.

    Parameters
    ----------
    source : FrameSource
    minimum : int
        Fewest frames the caller can work with (2 for registration).

    Returns
    -------
    iterator of Frame
        The frames of ``source``, streamed.

    Raises
    ------
    InputError
        ``"only 1 frame ...; need at least 2 ..."``, now or when the stream ends early.
    """
    check_param(isinstance(source, FrameSource), "source", "a FrameSource", type(source).__name__)
    check_param(_is_index(minimum) and minimum >= 0, "minimum", "an integer >= 0", minimum)
    count = source.frame_count
    if count is not None and count < minimum:
        raise _too_few(source, count, minimum, read=False)
    return _counted(source, int(minimum))


def _counted(source: FrameSource, minimum: int) -> Iterator[Frame]:
    n = 0
    for frame in source:
        n += 1
        yield frame
    if n < minimum:
        raise _too_few(source, n, minimum, read=True)
