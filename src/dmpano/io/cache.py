"""Decoded frames kept for the later passes, within a memory budget.

The build reads the video more than once: the motion pass, the moving-objects stage
and the mosaic pass (the mosaic's geometry is known only once every frame has been
registered and the closure found). Decoding is a large share of the work: a lossless
FFV1 frame of 384x288 takes about 7 ms to decode, more than registering the pair. The
cache keeps the frames the first pass decoded, up to ``budget`` bytes, and hands them to
the later passes; the frames past the budget are decoded again. Peak memory grows with
the video only until the budget is reached.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator

from dmpano.errors import check_param
from dmpano.io.frames import Frame, FrameSource
from dmpano.io.prefetch import prefetch


class FrameCache:
    """The first frames of a stream, kept read-only while they fit in ``budget`` bytes.

    Parameters
    ----------
    budget : int
        Most bytes of frame pixels kept (0 keeps none).

    Notes
    -----
    Only a prefix of the stream is kept (frames 0 .. n-1 for the largest n that fits), so
    that a replay is the cached frames followed by one sequential read of the rest.
    Cached images are made read-only: a pass that wrote into a frame would change what the
    next pass sees.
    """

    def __init__(self, budget: int) -> None:
        check_param(
            isinstance(budget, int) and budget >= 0, "budget", "an int >= 0 (bytes)", budget
        )
        self.budget = budget
        self.frames: list[Frame] = []
        self.nbytes = 0
        self.complete = False  # every frame of the stream is cached
        self._by_index: dict | None = None
        self._full = budget == 0

    def tap(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        """Pass ``frames`` through, keeping each while the budget allows."""
        for frame in frames:
            if not self._full:
                size = frame.image.nbytes
                if self.nbytes + size <= self.budget:
                    frame.image.flags.writeable = False
                    self.frames.append(frame)
                    self.nbytes += size
                else:
                    self._full = True
            yield frame
        self.complete = not self._full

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
        if self.complete:
            return
        if self.frames:
            start = self.frames[-1].index + step
        with reopen(start) as rest:
            yield from prefetch(rest)

    def image(self, index: int):
        """The cached image of input frame ``index`` (read-only), or None."""
        if self._by_index is None or len(self._by_index) != len(self.frames):
            self._by_index = {f.index: f.image for f in self.frames}
        return self._by_index.get(index)

    def clear(self) -> None:
        """Drop the cached frames (the passes that needed them are done)."""
        self.frames = []
        self.nbytes = 0
        self._by_index = None
