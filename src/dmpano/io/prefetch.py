"""Reading ahead on a second thread: frame decoding overlaps the work on the frames.

Video decoding (``cv2.VideoCapture.read``) and image decoding release the GIL, so on a
machine with two cores a reader thread that stays a few frames ahead hides most of the
decoding time. Memory stays bounded by ``depth`` frames.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

from dmpano.errors import check_param

T = TypeVar("T")

_DONE = object()


class _Failed:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


def prefetch(items: Iterable[T], depth: int = 4) -> Iterator[T]:
    """Iterate ``items`` with a reader thread staying up to ``depth`` items ahead.

    Items come out in order; an exception raised while reading is re-raised in the
    consumer at the point it occurred. Closing the returned generator early (``break``,
    an error or Ctrl-C in the consumer) stops the reader.

    Parameters
    ----------
    items : iterable
        Typically a :class:`~dmpano.io.FrameSource` or :func:`~dmpano.io.require_frames`.
    depth : int
        Most items read ahead (each a frame: H x W x 3 uint8).
    """
    check_param(isinstance(depth, int) and depth >= 1, "depth", "an int >= 1", depth)
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(obj: object) -> bool:
        while not stop.is_set():
            try:
                q.put(obj, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as exc:  # handed to the consumer, which re-raises it
            put(_Failed(exc))
            return
        put(_DONE)

    thread = threading.Thread(target=reader, name="dmpano-prefetch", daemon=True)
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _DONE:
                return
            if isinstance(item, _Failed):
                raise item.exc
            yield item
    finally:
        stop.set()
        thread.join()
