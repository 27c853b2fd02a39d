"""The 360° panorama against the true cylinder of synthetic sweeps (the mosaic stage).

The bounds here are the build's present quality (see the issue notes), tight enough to catch
a regression in the geometry: a wrong focal length, a broken closure, drift, a step at the
seam, a mis-levelled cylinder or the exposure drift left in.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from dmpano.dynamic.config import ObjectsConfig
from dmpano.io import open_frames
from dmpano.mosaic.score import score_panorama
from dmpano.pipeline import BuildConfig, run_pipeline
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.synth.truth import load_truth

from conftest import shared_path

BASE = dict(width=384, height=288, focal_px=384.0, tilt_deg=1.5, roll_deg=1.5, noise_sigma=2.0)
CASES = {
    "examplepano-sprite": ("bundled", dict(pan_speed_deg=2.0, n_sprites=1, seed=1)),
    "puydesancy-drift": ("puydesancy.jpg", dict(pan_speed_deg=2.0, exposure_drift=0.12, seed=4)),
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = {}

    def get(name):
        if name not in out:
            pano, extra = CASES[name]
            src = bundled_panorama() if pano == "bundled" else shared_path("panoramas", pano)
            d = tmp_path_factory.mktemp("build") / name
            write_sweep(src, d, SweepConfig(**BASE, **extra))
            res = run_pipeline(open_frames(d / "sweep.mp4"), BuildConfig())
            out[name] = (d, res)
        return out[name]

    return get


@pytest.mark.parametrize("name", list(CASES))
def test_panorama_against_true_cylinder(built, name):
    d, res = built(name)
    truth = load_truth(d)
    geo = res.geometry
    assert geo.wraps and geo.closure is not None
    # the closed turn measures the focal length: the panorama is 2 pi f wide
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal
    cyl = cv2.imread(str(d / "cylinder.png"))
    score = score_panorama(res.panorama, cyl)
    print(f"{name}: f {geo.focal:.2f} px; {score.summary()}")
    assert abs(score.scale - 1) < 0.005
    # the targets: no drift and no step at the closure (<= 1 px of spread), PSNR
    # >= 30 dB (the sprite sweep's fine forest gives 30.1 dB even from the true rotations)
    assert score.spread <= 1.0, score.summary()
    assert score.psnr_db >= 30.0, score.summary()
    # the wrap is the local offset of the seam's two tiles together: held like the spread
    assert abs(score.wrap_dx) <= 1.0 and abs(score.wrap_dy) <= 1.0, score.summary()
    assert score.tilt_px <= 3.0, score.summary()  # the levelling is good to a fraction of a degree


def test_exposure_drift_is_compensated(built):
    """12 % exposure drift from start to end: both sides of the seam match the true cylinder's
    brightness (which has none) within a few percent."""
    d, res = built("puydesancy-drift")
    cyl = cv2.imread(str(d / "cylinder.png")).astype(np.float32)
    pano = res.panorama.astype(np.float32)
    w = 200
    # the same columns (the widths agree to 0.5 %); rows differ by the levelling, so compare
    # the mean brightness of the covered pixels
    for ours, true in ((pano[:, :w], cyl[:, :w]), (pano[:, -w:], cyl[:, -w:])):
        a = ours[ours.max(axis=2) > 0].mean()
        b = true[true.max(axis=2) > 0].mean()
        assert abs(a / b - 1) < 0.04, (a, b)


def test_frame_to_panorama_matches_the_image(built):
    """A frame's pixels mapped into the panorama land on the same scene: compare patches."""
    d, res = built("examplepano-sprite")
    geo = res.geometry
    frames = list(open_frames(d / "frames", start=60, stop=61))
    img = cv2.cvtColor(frames[0].image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    pano = cv2.cvtColor(res.panorama, cv2.COLOR_BGR2GRAY).astype(np.float32)
    ys, xs = np.mgrid[40:248:4, 150:234:4]
    pts = np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float64)
    lr = geo.frame_to_panorama(60, pts)
    mx = lr[:, 0].astype(np.float32).reshape(-1, 1)
    my = lr[:, 1].astype(np.float32).reshape(-1, 1)
    sampled = cv2.remap(pano, mx, my, cv2.INTER_LINEAR).ravel()
    original = img[ys.ravel(), xs.ravel()]
    assert np.abs(sampled - original).mean() < 8.0


def test_an_open_pan_gets_the_focal_its_perspective_measures(tmp_path):
    """A pan of 300° that never closes, started from a badly wrong focal length (an
    assumed 120° field of view instead of the true 53°): the frames' perspective (feature
    matches a third to two thirds of a frame apart) measures the focal length, and the
    span follows from it, both within 5 % of the truth (the old rule, "lengthen until it
    fits under 360°", said 0.98x the truth here only because the pan happens to be near a
    turn)."""
    import math

    from dmpano.mosaic.config import MosaicConfig
    from dmpano.motion import MotionConfig

    d = tmp_path / "open"
    write_sweep(
        bundled_panorama(),
        d,
        SweepConfig(width=192, height=144, focal_px=192.0, pan_deg=300, overlap_deg=0, seed=3),
    )
    # no usable pair-scale estimate: force the assumed field of view
    cfg = BuildConfig(motion=MotionConfig(), mosaic=MosaicConfig(assumed_hfov_deg=120.0))
    import dmpano.pipeline as pipeline

    real = pipeline.estimate_focal
    pipeline.estimate_focal = lambda *a, **k: None
    try:
        res = run_pipeline(open_frames(d / "sweep.mp4"), cfg)
    finally:
        pipeline.estimate_focal = real
    geo = res.geometry
    truth = load_truth(d)
    assert not geo.wraps
    assert abs(geo.focal / truth.focal[0] - 1) < 0.05, geo.focal
    # the panorama holds every frame's central two thirds: the pan and 2/3 of the view
    hfov = math.degrees(2 * math.atan(truth.width / (2 * truth.focal[0])))
    span = abs(truth.yaw_deg[-1] - truth.yaw_deg[0]) + 2 / 3 * hfov
    assert abs(geo.span_deg / span - 1) < 0.05, (geo.span_deg, span)
    assert "lengthened" not in geo.extra["focal_source"]
    assert "the frames' perspective" in geo.extra["focal_source"]
    # its uncertainty covers the error and says the synthetic pan is well measured
    sigma = geo.extra["focal_sigma_px"]
    assert abs(geo.focal - truth.focal[0]) <= 2 * sigma < 0.1 * geo.focal, (geo.focal, sigma)


def test_two_turns_close_on_the_first_return(tmp_path):
    """A video of two turns closes where it first comes back to frame 0: the second return
    matches frame 0 as well (here better), and closing there doubled the focal length and
    made a panorama of two turns. The second turn stays out of the background."""
    d = tmp_path / "two_turns"
    cfg = SweepConfig(**BASE, pan_deg=720.0, seed=3)
    write_sweep(bundled_panorama(), d, cfg)
    truth = load_truth(d)
    res = run_pipeline(
        open_frames(d / "sweep.mp4"), BuildConfig(objects=ObjectsConfig(enabled=False))
    )
    geo = res.geometry
    assert geo.wraps and geo.closure is not None
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal
    turned = abs(truth.yaw_deg[geo.closure.frame] - truth.yaw_deg[0])
    assert abs(turned - 360.0) < 10.0, (geo.closure.frame, turned)
    score = score_panorama(res.panorama, cv2.imread(str(d / "cylinder.png")))
    print(f"two turns: E {geo.closure.frame}, f {geo.focal:.2f} px; {score.summary()}")
    assert score.spread <= 1.0, score.summary()


def test_memory_does_not_follow_the_video_length(tmp_path):
    """Two turns need little more memory than one: the conic mosaic stops at the closing
    frame, and the median's bands are finished once the pan has left them (measured:
    1.05x for 418 frames against 218). The frame cache adds at most its budget."""
    import tracemalloc

    def peak(d, cache_mb):
        tracemalloc.start()
        run_pipeline(open_frames(d / "sweep.mp4"), BuildConfig(frame_cache_mb=cache_mb))
        out = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return out

    dirs = []
    for pan in (360, 720):
        d = tmp_path / f"turns{pan}"
        cfg = SweepConfig(width=192, height=144, focal_px=192.0, pan_deg=pan, seed=2)
        write_sweep(bundled_panorama(), d, cfg, cylinder=False)
        dirs.append(d)
    peaks = [peak(dirs[0], 0.0), peak(dirs[1], 0.0), peak(dirs[1], 4.0)]
    mib = [p / 2**20 for p in peaks]
    assert peaks[1] < 1.15 * peaks[0], mib
    # 4 MiB hold 50 of the 418 frames: the cache stops there (the rest are read again);
    # 1 MiB of slack for the median worker's timing (two bands may wait for it)
    assert peaks[1] + 3.0 * 2**20 < peaks[2] < peaks[1] + 5.0 * 2**20, mib


def test_a_bad_frame_cache_is_named_and_nothing_is_written(tmp_path):
    """``build`` keeps its frame cache for the report, made before the pipeline runs: a
    bad ``frame_cache_mb`` is still refused by that name (not as the cache's byte budget),
    and no output folder is left."""
    from dmpano.errors import ParameterError
    from dmpano.pipeline import build

    src = tmp_path / "sweep"
    cfg = SweepConfig(width=192, height=144, focal_px=192.0, pan_deg=40.0, overlap_deg=0.0)
    write_sweep(bundled_panorama(), src, cfg, video="none", verify_video=False)
    with pytest.raises(ParameterError, match=r"^frame_cache_mb: expected a finite number"):
        build(src / "frames", tmp_path / "out", config=BuildConfig(frame_cache_mb=-5))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep"]
    # the spill's budget and the texture cap, refused by name before any work
    with pytest.raises(ParameterError, match=r"^frame_spill_mb: expected a finite number"):
        build(src / "frames", tmp_path / "out", config=BuildConfig(frame_spill_mb=float("inf")))
    with pytest.raises(ParameterError, match=r"^max_texture_px: expected 0 \(no cap\)"):
        build(src / "frames", tmp_path / "out", config=BuildConfig(max_texture_px=1))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep"]


def test_the_papers_cone_builds_its_median_background(tmp_path):
    """``--rectify cone`` (the paper's rectification) has no outer-part fill (the cone's view
    maps the central parts only): its median background is built, the frames' pixels in
    it, and nothing is left black where the frames' centres passed."""
    from dataclasses import replace

    d = tmp_path / "sweep"
    write_sweep(bundled_panorama(), d, SweepConfig(**BASE, pan_deg=60, overlap_deg=0, seed=2))
    cfg = BuildConfig(objects=ObjectsConfig(enabled=False))
    cfg = replace(cfg, mosaic=replace(cfg.mosaic, rectify="cone"))
    res = run_pipeline(open_frames(d / "frames"), cfg)
    assert res.geometry.rotations is None
    covered = res.panorama.max(axis=2) > 0
    middle = covered[res.panorama.shape[0] // 2]
    assert middle[5:-5].all() and covered.mean() > 0.6
