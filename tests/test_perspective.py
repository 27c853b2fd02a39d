"""The focal length an open pan's perspective gives (dmpano.cameras.perspective), on matches
made from exact cameras: a wide lens is read to a fraction of a per cent, a long lens is
bounded from below only, and frames that move without any perspective give nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmpano.cameras.perspective import read_focal
from dmpano.mosaic.rotations import exp_so3

W, H = 384, 288


def _matches(focal: float, steps_deg: list, noise: float, seed: int = 0) -> list:
    """Points of a reference frame and where a camera turned by ``steps_deg`` (yaw, with
    a little tilt and roll) sees them, with Gaussian noise of ``noise`` px."""
    rng = np.random.default_rng(seed)
    k = np.array([[focal, 0, (W - 1) / 2], [0, focal, (H - 1) / 2], [0, 0, 1.0]])
    out = []
    for step in steps_deg:
        r = exp_so3(np.radians([rng.uniform(-2, 2), step, rng.uniform(-2, 2)]))
        p = np.column_stack([rng.uniform(0, W - 1, 400), rng.uniform(0, H - 1, 400), np.ones(400)])
        q = (k @ r @ np.linalg.inv(k) @ p.T).T
        q = q[:, :2] / q[:, 2:]
        inside = (q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)
        ref = p[inside, :2] + rng.normal(0, noise, (inside.sum(), 2))
        cur = q[inside] + rng.normal(0, noise, (inside.sum(), 2))
        out.append((ref, cur))
    return out


def test_a_wide_lens_is_read_to_a_fraction_of_a_per_cent():
    steps = [18.0, -20.0, 22.0, 15.0, -17.0, 25.0, 19.0, -21.0]
    got = read_focal(_matches(384.0, steps, noise=0.5), W, H)
    assert got is not None and got.pairs == len(steps)
    assert abs(got.focal / 384.0 - 1) < 0.005, got
    assert got.low <= 384.0 <= got.high < 1.2 * got.low, got
    assert got.rms_px < 1.0
    # its uncertainty covers the error and is small
    assert abs(got.focal - 384.0) <= 2 * got.sigma < 0.02 * 384.0, got


def test_a_long_lens_is_bounded_from_below_only():
    """f = 15 frame widths (a 3.8° lens, as a telephoto pan over mountains): half a frame
    of pan bends the frame by a few hundredths of a pixel, under the matches' noise. The
    frames allow any longer focal length, and the shortest they allow is still long."""
    f = 15 * W
    hfov = math.degrees(2 * math.atan(W / (2 * f)))
    steps = [hfov * s for s in (0.4, -0.5, 0.45, 0.6, -0.35, 0.5)]
    got = read_focal(_matches(f, steps, noise=0.5, seed=1), W, H)
    assert got is not None
    assert math.isinf(got.high)
    assert got.focal == got.low and got.sigma == 0.0  # a bound, not a measurement
    assert 3 * W < got.low < f, got


def test_frames_that_slide_without_perspective_read_as_a_long_lens_not_as_the_wide_one():
    """Matches moved by a pure shift (a crop sliding over one image): no rotation of a
    wide lens explains them, so the reading must not be one."""
    rng = np.random.default_rng(2)
    out = []
    for dx in (120.0, -140.0, 160.0, 100.0, -130.0):
        p = np.column_stack([rng.uniform(0, W - 1, 300), rng.uniform(0, H - 1, 300)])
        q = p + np.array([dx, 3.0])
        inside = (q[:, 0] >= 0) & (q[:, 0] <= W - 1)
        out.append((p[inside] + rng.normal(0, 0.3, (inside.sum(), 2)), q[inside]))
    got = read_focal(out, W, H)
    assert got is not None and math.isinf(got.high), got
    assert got.low > 4 * W


@pytest.mark.parametrize("pairs", [0, 4])
def test_too_few_pairs_give_no_reading(pairs):
    assert read_focal(_matches(384.0, [20.0] * pairs, noise=0.5), W, H) is None


def test_matches_that_fit_no_rotation_give_no_reading():
    """Random correspondences: the cost is as bad at every focal length (flat to the
    profile's short end), so the frames say nothing of it."""
    rng = np.random.default_rng(3)
    out = [
        (
            np.column_stack([rng.uniform(0, W - 1, 200), rng.uniform(0, H - 1, 200)]),
            np.column_stack([rng.uniform(0, W - 1, 200), rng.uniform(0, H - 1, 200)]),
        )
        for _ in range(6)
    ]
    assert read_focal(out, W, H) is None
