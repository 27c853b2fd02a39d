"""The frame cache: later passes see exactly the frames a fresh read gives, within budget."""

from __future__ import annotations

import numpy as np
import pytest

from dmpano.errors import ParameterError
from dmpano.io import open_frames
from dmpano.io.cache import FrameCache
from test_io import write_video


def _reopen(path, stop=None, step=1):
    return lambda start: open_frames(path, start=start, stop=stop, step=step)


@pytest.mark.parametrize("budget_frames", [0, 7, 15, 40])
@pytest.mark.parametrize(("start", "stop", "step"), [(0, None, 1), (2, 35, 3)])
def test_replay_matches_a_fresh_read(tmp_path, budget_frames, start, stop, step):
    # a textured mp4v video: inter-coded, so a replay that resumes past the cache by
    # seeking must land on the right frame, not a neighbour
    path = write_video(tmp_path / "v.mp4", 40, texture=True)
    src = open_frames(path, start=start, stop=stop, step=step)
    frame_bytes = src.width * src.height * 3
    cache = FrameCache(budget_frames * frame_bytes)
    first = [(f.index, f.image.copy()) for f in cache.tap(src)]
    assert len(cache.frames) == min(budget_frames, len(first))
    assert cache.nbytes <= cache.budget
    assert cache.complete == (budget_frames >= len(first))
    again = list(cache.replay(_reopen(path, stop, step), start, step))
    assert [f.index for f in again] == [i for i, _ in first]
    for f, (_, image) in zip(again, first, strict=True):
        assert np.array_equal(f.image, image), f.index


@pytest.mark.parametrize(("memory_frames", "spill_frames"), [(0, 12), (5, 12), (5, 100)])
def test_frames_past_the_memory_budget_come_back_from_the_file(
    tmp_path, memory_frames, spill_frames
):
    """The spilled frames replay exactly, and the source is reopened only past them."""
    path = write_video(tmp_path / "v.mp4", 30, texture=True)
    src = open_frames(path)
    frame_bytes = src.width * src.height * 3
    cache = FrameCache(memory_frames * frame_bytes, spill_frames * frame_bytes, tmp_path)
    first = [(f.index, f.image.copy()) for f in cache.tap(src)]
    kept = min(len(first), memory_frames + spill_frames)
    assert len(cache.frames) == memory_frames
    assert len(cache.spilled) == kept - memory_frames
    assert cache.complete == (kept == len(first))
    reopened = []

    def reopen(start):
        reopened.append(start)
        return open_frames(path, start=start)

    again = list(cache.replay(reopen))
    assert reopened == ([] if cache.complete else [first[kept][0]])
    assert [f.index for f in again] == [i for i, _ in first]
    for k, (f, (_, image)) in enumerate(zip(again, first, strict=True)):
        assert np.array_equal(f.image, image), f.index
        assert f.image.flags.writeable == (k >= kept)  # the cached ones are read-only
    # frames looked up one at a time (the report's), from memory or from the file
    for index, image in first[:kept]:
        assert np.array_equal(cache.image(index), image), index
    assert cache.image(first[-1][0] + 1) is None
    cache.clear()
    assert cache.image(first[0][0]) is None and cache.spilled == []
    assert list(tmp_path.iterdir()) == [path]  # the file has no name


def test_cached_frames_are_read_only(tmp_path):
    path = write_video(tmp_path / "v.mp4", 3)
    cache = FrameCache(10**8)
    list(cache.tap(open_frames(path)))
    with pytest.raises(ValueError, match="read-only"):
        cache.frames[0].image[0, 0] = 0


def test_budget_is_checked():
    with pytest.raises(ParameterError, match="budget"):
        FrameCache(-1)
    with pytest.raises(ParameterError, match="spill_budget"):
        FrameCache(0, spill_budget=1.5)
