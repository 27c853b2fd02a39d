"""Decoded frames kept for the later passes, within a memory budget and a disk budget.

The build reads the video more than once: the motion pass, the moving-objects stage,
the links measured again at the working size, and the mosaic pass (the mosaic's
geometry is known only once every frame has been registered and the closure found).
Decoding is a large share of the work: a lossless FFV1 frame of 384x288 takes about
7 ms to decode, more than registering the pair, and a 4K H.264 frame about 31 ms before
it is shrunk to the size the build reads. The cache keeps the frames the first pass
decoded, as that pass delivered them: up to ``budget`` bytes in memory, then up to
``spill_budget`` bytes more in an anonymous temporary file (written once, read back at
the speed of the page cache or the disk, and gone when the cache is cleared or the
process ends). Only the frames past both budgets are decoded again. Peak memory grows
with the video only until the memory budget is reached.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from dmpano.errors import check_param
from dmpano.io.frames import Frame, FrameSource
from dmpano.io.prefetch import prefetch


class FrameCache:
    """The first frames of a stream, kept read-only while they fit in the budgets.

    Parameters
    ----------
    budget : int
        Most bytes of frame pixels kept in memory (0 keeps none).
    spill_budget : int, optional
        Most bytes of frame pixels written, past ``budget``, to a temporary file (0, the
        default, writes none).
    spill_dir : str or os.PathLike, optional
        Folder of that file (default: :func:`tempfile.gettempdir`, i.e. ``TMPDIR``).

    Notes
    -----
    Only a prefix of the stream is kept (frames 0 .. n-1 for the largest n that fits), so
    that a replay is the cached frames followed by one sequential read of the rest.
    Cached images are made read-only: a pass that wrote into a frame would change what the
    next pass sees. The file is opened with :func:`tempfile.TemporaryFile`: it has no name
    on POSIX systems, so nothing is left behind even when the process is killed.
    """

    def __init__(
        self, budget: int, spill_budget: int = 0, spill_dir: str | os.PathLike | None = None
    ) -> None:
        for name, value in (("budget", budget), ("spill_budget", spill_budget)):
            check_param(
                isinstance(value, int) and not isinstance(value, bool) and value >= 0,
                name,
                "an int >= 0 (bytes)",
                value,
            )
        self.budget = budget
        self.spill_budget = spill_budget
        self.spill_dir = spill_dir
        self.frames: list[Frame] = []
        self.nbytes = 0
        #: (input index, offset, shape, dtype) of each frame written to the file, in order
        self.spilled: list[tuple[int, int, tuple, np.dtype]] = []
        self.spilled_bytes = 0
        self.complete = False  # every frame of the stream is cached
        self._by_index: dict | None = None
        self._spill_index: dict | None = None
        self._file = None
        self._full = budget == 0 and spill_budget == 0

    def _keep(self, frame: Frame) -> bool:
        """Keep ``frame`` in memory or in the file; False once neither has room."""
        size = frame.image.nbytes
        if not self.spilled and self.nbytes + size <= self.budget:
            frame.image.flags.writeable = False
            self.frames.append(frame)
            self.nbytes += size
            return True
        if self.spilled_bytes + size > self.spill_budget:
            return False
        if self._file is None:
            # open across the passes (no context manager): clear() or the finalizer closes it
            self._file = tempfile.TemporaryFile(prefix="dmpano-frames-", dir=self.spill_dir)  # noqa: SIM115
            self._closer = weakref.finalize(self, self._file.close)  # a cache never cleared
        data = np.ascontiguousarray(frame.image)
        try:
            written = os.pwrite(self._file.fileno(), memoryview(data).cast("B"), self.spilled_bytes)
        except OSError:  # the disk is full: the frames past here are decoded again
            return False
        if written != size:  # a short write: the disk filled up
            return False
        self.spilled.append((frame.index, self.spilled_bytes, data.shape, data.dtype))
        self.spilled_bytes += size
        return True

    def tap(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        """Pass ``frames`` through, keeping each while the budgets allow."""
        for frame in frames:
            if not self._full and not self._keep(frame):
                self._full = True
            yield frame
        self.complete = not self._full

    def _read_spilled(self, k: int) -> Frame:
        index, offset, shape, dtype = self.spilled[k]
        image = np.empty(shape, dtype)
        view = memoryview(image).cast("B")
        done = 0
        while done < image.nbytes:  # a read may return less than asked
            n = os.preadv(self._file.fileno(), [view[done:]], offset + done)
            if n <= 0:
                raise OSError(f"the frame cache's file ended at frame {index}")
            done += n
        image.flags.writeable = False
        return Frame(index, image)

    def _spilled_frames(self) -> Iterator[Frame]:
        for k in range(len(self.spilled)):
            yield self._read_spilled(k)

    def replay(
        self, reopen: Callable[[int], FrameSource], start: int = 0, step: int = 1
    ) -> Iterator[Frame]:
        """The stream again: the cached frames, then the rest decoded anew.

        Parameters
        ----------
        reopen : callable(start) -> FrameSource
            Opens the same selection from input frame number ``start`` on.
        start, step : int
            The selection's first input frame number and its step.
        """
        yield from self.frames
        if self.spilled:
            yield from prefetch(self._spilled_frames())
        if self.complete:
            return
        if self.spilled:
            start = self.spilled[-1][0] + step
        elif self.frames:
            start = self.frames[-1].index + step
        with reopen(start) as rest:
            yield from prefetch(rest)

    def image(self, index: int):
        """The cached image of input frame ``index`` (read-only), or None."""
        if self._by_index is None or len(self._by_index) != len(self.frames):
            self._by_index = {f.index: f.image for f in self.frames}
        if index in self._by_index:
            return self._by_index[index]
        if self._spill_index is None or len(self._spill_index) != len(self.spilled):
            self._spill_index = {entry[0]: k for k, entry in enumerate(self.spilled)}
        k = self._spill_index.get(index)
        return None if k is None else self._read_spilled(k).image

    def clear(self) -> None:
        """Drop the cached frames (the passes that needed them are done)."""
        self.frames = []
        self.nbytes = 0
        self.spilled = []
        self.spilled_bytes = 0
        self._by_index = self._spill_index = None
        if self._file is not None:
            self._closer()
            self._file = None
