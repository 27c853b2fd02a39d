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


def test_cached_frames_are_read_only(tmp_path):
    path = write_video(tmp_path / "v.mp4", 3)
    cache = FrameCache(10**8)
    list(cache.tap(open_frames(path)))
    with pytest.raises(ValueError, match="read-only"):
        cache.frames[0].image[0, 0] = 0


def test_budget_is_checked():
    with pytest.raises(ParameterError, match="budget"):
        FrameCache(-1)
