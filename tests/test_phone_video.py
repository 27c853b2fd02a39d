"""Phone video at full resolution (issue 14): a short 1920x1080 H.264 sweep, built as a
user builds it. The frames are read at ``frame_max_side`` (1600x900), registered shrunk
by a whole factor (800x450) and measured again at that working size; motions, cameras and
the panorama stay in the pixels the frames were read at."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dmpano.dynamic import ObjectsConfig
from dmpano.io import open_frames
from dmpano.motion.score import band_errors
from dmpano.pipeline import BuildConfig, run_pipeline
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

W, H = 1920, 1080
SWEEP = SweepConfig(
    width=W, height=H, focal_px=1920.0, pan_deg=60.0, overlap_deg=0.0, pan_speed_deg=3.0,
    max_pan_deg_per_frame=4.0, seed=5,
)  # fmt: skip


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("phone") / "sweep"
    truth = write_sweep(bundled_panorama(), d, SWEEP, video="h264", bitrate="16M", frames=False)
    result = run_pipeline(
        open_frames(d / "sweep.mp4"), BuildConfig(objects=ObjectsConfig(enabled=False))
    )
    return truth, result, d


def test_a_sweep_without_frames_is_its_video_and_truth(built):
    """``write_sweep(frames=False)`` (what bench/phone.py renders 4K turns with): no PNG
    frames, ``truth.json`` says so, and the video holds every frame."""
    truth, result, d = built
    assert not (d / "frames").exists()
    assert json.loads((d / "truth.json").read_text())["frames_dir"] is None
    assert len(result.motions) == truth.n_frames


def _in_read_pixels(m: np.ndarray, k: float) -> np.ndarray:
    """A pixel motion of the rendered frames in the pixels of frames shrunk by ``k``
    (INTER_AREA: the images' centres coincide, x_read = k x + (k - 1) / 2)."""
    s = np.array([[k, 0.0, (k - 1) / 2], [0.0, k, (k - 1) / 2], [0.0, 0.0, 1.0]])
    return s @ m @ np.linalg.inv(s)


def test_1080p_is_read_at_1600_and_registered_at_800(built):
    _, result, _ = built
    assert (result.source["width"], result.source["height"]) == (1600, 900)
    sizes = {m.result.diagnostics.get("working_size") for m in result.motions[1:]}
    assert sizes == {(800, 450)}


def test_1080p_pairs_are_registered_to_a_fraction_of_a_working_pixel(built):
    """Every pair registers; the central band's error against the truth (in the read
    pixels, 1600 wide) is at most 0.5 working pixels (1 read pixel) for every pair (0.22
    median, 0.26 px worst when written)."""
    truth, result, _ = built
    assert all(m.result.ok for m in result.motions[1:]), [m.result.reason for m in result.motions]
    k = 1600 / W
    est = np.array([m.result.to_prev for m in result.motions])
    true = np.array([_in_read_pixels(m, k) for m in truth.to_prev[: len(est)]])
    err = band_errors(est, true, 1600, 900)
    print(f"band error median {np.median(err):.2f} px, max {err.max():.2f} px (read pixels)")
    assert err.max() <= 1.0, err.round(2)


def test_1080p_panorama_keeps_the_read_resolution(built):
    """The open pan's focal length is the read frames' (f = 1600 at 1600 px) within 5 %,
    and the panorama is as tall as a frame read."""
    _, result, _ = built
    geo = result.geometry
    assert not geo.wraps
    assert abs(geo.focal / 1600.0 - 1.0) < 0.05, geo.focal
    assert 850 <= result.panorama.shape[0] <= 1000, result.panorama.shape
