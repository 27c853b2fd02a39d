"""The cameras stage: one robust solve of every rotation and the focal length
(dmpano.cameras), and the closing match found by appearance and verified as a rotation
(dmpano.mosaic.closure) on the drifting hand-held turn."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dmpano.cameras import Correspondences, from_homography, from_similarities, solve_cameras
from dmpano.geometry import band_error
from dmpano.mosaic.rotations import exp_so3, log_so3
from dmpano.synth.camera import intrinsics, relative_homography, rotation_matrix
from dmpano.synth.truth import load_truth

from conftest import shared_path

W, H, F = 384, 288, 384.0


def _drifting_turn(n: int = 121, seed: int = 3):
    """World -> camera rotations of a full turn (3° a frame) whose tilt and roll drift as
    random walks (about 12° and 6° over the turn), shape (n, 3, 3); frame n-1 returns."""
    rng = np.random.default_rng(seed)
    yaw = np.radians(np.arange(n) * 360.0 / (n - 1))
    pitch = np.radians(np.cumsum(rng.normal(0, 1.0, n)))
    roll = np.radians(np.cumsum(rng.normal(0, 0.6, n)))
    return np.array([rotation_matrix(*a) for a in zip(yaw, pitch, roll, strict=True)])


def _truth_w(r: np.ndarray) -> np.ndarray:
    """Camera-t rays -> world rays with world = camera 0: ``W_t = R_0 R_t^T``."""
    return r[0] @ np.swapaxes(r, 1, 2)


def _edges(r: np.ndarray, links: int = 4) -> tuple[list, list]:
    """Exact homographies of every pair and of links ``links`` frames back, as (i, j, H)."""
    k = intrinsics(F, W, H)
    n = len(r)
    pairs = [(t, t - 1, relative_homography(k, r[t], k, r[t - 1])) for t in range(1, n)]
    longs = [(t, t - links, relative_homography(k, r[t], k, r[t - links])) for t in range(links, n)]
    return pairs, longs


def _angle_errors(w: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(log_so3(np.swapaxes(truth, 1, 2) @ w), axis=1)


def _start(truth_w: np.ndarray, seed: int = 0, noise: float = 3e-3) -> np.ndarray:
    """A chain whose relative rotations are off by ``noise`` rad each: drift builds up."""
    rng = np.random.default_rng(seed)
    rel = np.swapaxes(truth_w[:-1], 1, 2) @ truth_w[1:]
    rel = exp_so3(rng.normal(0, noise, (len(rel), 3))) @ rel
    out = [np.eye(3)]
    for m in rel:
        out.append(out[-1] @ m)
    return np.array(out)


def test_solve_recovers_rotations_and_focal_of_a_closed_drifting_turn():
    r = _drifting_turn()
    truth = _truth_w(r)
    pairs, longs = _edges(r)
    k = intrinsics(F, W, H)
    closing = relative_homography(k, r[0], k, r[-1])  # frame 0 -> frame N-1 (the return)
    parts = [from_homography(i, j, m, W, H) for i, j, m in pairs + longs]
    parts.append(from_homography(0, len(r) - 1, closing, W, H))
    start = _start(truth)
    assert _angle_errors(start, truth).max() > math.radians(1.0)  # the start is far off
    sol = solve_cameras(start, 1.06 * F, Correspondences.concat(parts), W, H)
    assert sol.focal == pytest.approx(F, rel=1e-4)
    assert _angle_errors(sol.w, truth).max() < 1e-4
    assert sol.rms_px < 1e-2
    assert 0 < sol.focal_sigma < 1.0


def test_solve_without_the_closure_holds_the_focal_near_its_prior():
    r = _drifting_turn()[:60]
    truth = _truth_w(r)
    pairs, longs = _edges(r)
    corr = Correspondences.concat([from_homography(i, j, m, W, H) for i, j, m in pairs + longs])
    sol = solve_cameras(_start(truth), 1.03 * F, corr, W, H, focal_prior=(1.03 * F, 0.05))
    # exact perspective correspondences measure the focal length even without a loop;
    # the prior's pull is what is left
    assert abs(sol.focal / F - 1) < 0.01
    assert _angle_errors(sol.w, truth).max() < 2e-3


def test_a_wrong_pair_is_outvoted_by_the_links():
    r = _drifting_turn()
    truth = _truth_w(r)
    pairs, longs = _edges(r)
    k = intrinsics(F, W, H)
    bad = 50
    shift = np.array([[1, 0, 12.0], [0, 1, -7.0], [0, 0, 1]])  # 14 px off, as a lost pair
    pairs[bad - 1] = (bad, bad - 1, shift @ pairs[bad - 1][2])
    closing = relative_homography(k, r[0], k, r[-1])
    parts = [from_homography(i, j, m, W, H) for i, j, m in pairs + longs]
    parts.append(from_homography(0, len(r) - 1, closing, W, H))
    corr = Correspondences.concat(parts)
    sol = solve_cameras(_start(truth, noise=1e-3), F, corr, W, H)
    assert _angle_errors(sol.w, truth).max() < 2e-3  # 0.8 px at this focal
    assert sol.focal == pytest.approx(F, rel=1e-3)
    assert int(np.argmax(sol.edge_rms)) == bad - 1  # and the solve says which one
    # plain least squares (a loss scale no residual reaches) spreads the error: 3.4 px
    plain = solve_cameras(_start(truth, noise=1e-3), F, corr, W, H, loss_scale_px=1e6)
    assert _angle_errors(plain.w, truth).max() > 5e-3


def test_similarity_edges_weigh_where_the_band_had_texture():
    m = np.array([[1.0, 0.01, 5.0], [-0.01, 1.0, 2.0], [0.0, 0.0, 1.0]])[None]
    pts = np.array([[[-20.0, -100.0], [20.0, -100.0], [-20.0, 100.0], [20.0, 100.0]]])
    wts = np.zeros((1, 4, 2, 2))
    wts[0, :2] = 50.0 * np.eye(2)  # texture at the top only
    corr = from_similarities(np.array([3]), np.array([2]), m, W, H, (pts, wts))
    c = np.array([(W - 1) / 2, (H - 1) / 2])
    assert np.allclose(corr.p_i, pts[0] + c)
    q = np.c_[corr.p_i, np.ones(4)] @ m[0].T
    assert np.allclose(corr.p_j, q[:, :2])
    top, bottom = (np.linalg.norm(corr.sqrt_w[k]) for k in (0, 2))
    assert top > 5 * bottom
    # each edge's weights have a mean trace of 2 (one pixel costs alike on every edge)
    w = np.swapaxes(corr.sqrt_w, 1, 2) @ corr.sqrt_w
    assert np.trace(w, axis1=1, axis2=2).mean() == pytest.approx(2.0)


@pytest.mark.shared
def test_closing_match_of_a_drifted_return_is_verified_as_a_rotation():
    """The return of a drifting hand-held turn sits 80 px higher than frame 0 and is
    rolled against it: the full match from no motion misses it, the features' seed finds
    it, and the rotation read of it removes the keystone the similarity keeps."""
    from dmpano.mosaic.closure import Closure, match_histogram, refine_on_rotation
    from dmpano.motion import MotionConfig, register_pair
    from dmpano.motion.pair import prepare
    from dmpano.motion.wide import feature_seed
    from dmpano.synth import SweepConfig, render_sweep
    from dmpano.synth.truth import frame_of_closure

    cfg = SweepConfig(
        pan_speed_deg=3.0,
        max_pan_deg_per_frame=3.0,
        overlap_deg=12.0,
        wobble="drift",
        tilt_deg=14.0,
        roll_deg=8.0,
        tilt_return_deg=12.0,
        roll_return_deg=5.0,
        seed=7,
        noise_sigma=1.0,
    )
    sweep = render_sweep(shared_path("panoramas", "examplepano.jpg"), cfg)
    truth = sweep.truth
    e = frame_of_closure(truth)
    first, ret = sweep[0].image, sweep[e].image
    true = relative_homography(truth.K[0], truth.R[0], truth.K[e], truth.R[e])
    spec = match_histogram(ret, first)
    plain = register_pair(spec, first, MotionConfig())
    assert not plain.ok or band_error(plain.to_prev, true, W, H) > 5.0
    start, _ = feature_seed(prepare(spec), prepare(first), MotionConfig())
    assert start is not None
    seed = start.theta.pixel_matrix(W, H)  # frame 0 pixel -> frame E pixel
    assert band_error(seed, true, W, H) < 8.0
    closure = Closure(e, seed, math.inf, (), ret)
    refined = refine_on_rotation(closure, first, 0.97 * F)  # the focal a little off
    assert refined.homography is not None
    assert band_error(refined.homography, true, W, H) < 0.3


#: the hard hand-held family's sweeps built here (0: examplepano panning right, 1:
#: puydesancy panning left, 6: examplepano whose long links read the focal length 7 % short,
#: which once refuted its true closure); test-sphere's blank stretches are left to
#: bench/accuracy.py
HARD = (0, 1, 6)


@pytest.mark.slow
@pytest.mark.shared
@pytest.mark.parametrize("i", HARD)
def test_drifting_hand_held_turn_closes(tmp_path, i):
    """A turn whose tilt drifts 12-13° and roll 4-7° by the return, 0.5-4.5° pan steps,
    360-370°, H.264 at 3.5 Mbit/s: closed, the focal length from the loop, the panorama
    against the true cylinder (the issue's targets: 1 px of spread at most, 30 dB; 0.56
    and 0.35 px, 30.6 and 33.7 dB when this was written)."""
    import shutil

    import cv2

    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.mosaic.score import score_panorama
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import HARD_PANORAMAS, hard_family, write_sweep

    if shutil.which("ffmpeg") is None:
        pytest.skip("Debian's ffmpeg writes the H.264 sweep (apt-get install ffmpeg)")
    cfg = hard_family(max(HARD) + 1)[i]
    pano = shared_path("panoramas", HARD_PANORAMAS[i % 3])
    truth = write_sweep(pano, tmp_path / "sweep", cfg, video="h264", bitrate="3.5M")
    res = run_pipeline(
        open_frames(tmp_path / "sweep" / "sweep.mp4"),
        BuildConfig(objects=ObjectsConfig(enabled=False)),
    )
    geo = res.geometry
    assert geo.wraps and geo.closure is not None
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal
    score = score_panorama(res.panorama, cv2.imread(str(tmp_path / "sweep" / "cylinder.png")))
    print(f"hard {i}: f {geo.focal:.2f} px; {score.summary()}")
    assert score.spread <= 1.0, score.summary()
    assert score.psnr_db >= 30.0, score.summary()
    assert max(abs(score.wrap_dx), abs(score.wrap_dy)) <= 1.0, score.summary()
    # every frame's exposure factor brings it to frame 0's true exposure, within 1 %
    # (the chain of the similarities' ratios once drifted 8 % and left the panorama 4 % dark)
    # (the result's arrays are over the registered frames: the frame stride skips some of
    # the slow stretches)
    index = np.array([m.index for m in res.motions])
    true_factor = truth.gain[0] / np.asarray(truth.gain)[index]
    e = geo.closure.frame
    off = np.abs(np.log(geo.gains[: e + 1] / true_factor[: e + 1]))
    assert off.max() < 0.01, (off.max(), int(off.argmax()))
    # the panorama's top and bottom edges follow the frames' without notches: the rolled
    # frames' slanted edges once left black teeth between their central parts (0.5 % of
    # the panorama on hard 12; the outer parts fill them)
    cover = (res.panorama.max(axis=2) > 0).astype(np.uint8)
    closed = cv2.morphologyEx(cover, cv2.MORPH_CLOSE, np.ones((1, 41), np.uint8))
    assert ((closed > 0) & (cover == 0)).mean() < 0.002


def _test_sphere_build(tmp_path, i: int, caplog, objects: bool = False, seed0: int = 1000):
    """Hard sweep ``i`` (one of ``test-sphere.jpg``'s) as H.264, built without objects
    (unless ``objects``), the pipeline's log at INFO in ``caplog``; ``seed0`` as for
    :func:`dmpano.synth.hard_family`."""
    import logging
    import shutil

    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import HARD_PANORAMAS, hard_family, write_sweep

    if shutil.which("ffmpeg") is None:
        pytest.skip("Debian's ffmpeg writes the H.264 sweep (apt-get install ffmpeg)")
    assert HARD_PANORAMAS[i % 3] == "test-sphere.jpg"
    cfg = hard_family(i + 1, seed0=seed0)[i]
    pano = shared_path("panoramas", "test-sphere.jpg")
    write_sweep(pano, tmp_path / "s", cfg, video="h264", bitrate="3.5M")
    with caplog.at_level(logging.INFO, logger="dmpano.pipeline"):
        res = run_pipeline(
            open_frames(tmp_path / "s" / "sweep.mp4"),
            BuildConfig(objects=ObjectsConfig(enabled=objects)),
        )
    return res, load_truth(tmp_path / "s")


@pytest.mark.shared
def test_a_sparse_return_is_seeded_by_a_rotation_where_a_homography_degenerates():
    """Hard sweep 17 (test-sphere: grid lines and labels on smooth gradients) returns 12.5°
    higher than frame 0 and rolled 6.5°. Its ORB matches lie on two or three lines of the
    frame: a homography's eight parameters fit them in a degenerate way (its similarity's
    scale 1.24 for the true 1.00, and the match fails), a rotation's three do not."""
    from dmpano.mosaic.closure import match_histogram, match_return
    from dmpano.motion import MotionConfig
    from dmpano.motion.pair import prepare
    from dmpano.motion.wide import feature_seed
    from dmpano.synth import HARD_PANORAMAS, hard_family, render_sweep
    from dmpano.synth.truth import frame_of_closure

    assert HARD_PANORAMAS[17 % 3] == "test-sphere.jpg"
    sweep = render_sweep(shared_path("panoramas", "test-sphere.jpg"), hard_family(18)[17])
    truth = sweep.truth
    e = frame_of_closure(truth)
    first, ret = sweep[0].image, sweep[e].image
    true = relative_homography(truth.K[0], truth.R[0], truth.K[e], truth.R[e])
    ref, cur = prepare(match_histogram(ret, first)), prepare(first)
    plain, _ = feature_seed(ref, cur, MotionConfig())
    assert plain is None or band_error(plain.theta.pixel_matrix(W, H), true, W, H) > 12.0
    seed, how = feature_seed(ref, cur, MotionConfig(), focal=F)
    assert seed is not None, how
    assert band_error(seed.theta.pixel_matrix(W, H), true, W, H) < 8.0
    found = match_return(first, ret, e, [1.03 * F])  # the pan's guess, a little long
    assert found is not None and found.homography is not None
    assert band_error(found.homography, true, W, H) < 1.0


@pytest.mark.shared
def test_a_drifted_return_is_read_from_the_features_rotation_too():
    """Hard sweep 11 (test-sphere) comes back 11-15° higher than frame 0 and rolled 6°:
    the pyramid's similarity, started from the features' rotation, settled 20-50 px off
    on half its returning frames (residual 4-8 grey levels), and the rotation read from
    it kept the error; read from the features' rotation itself as well, every frame of
    the return matches (half of them did not before)."""
    from dmpano.mosaic.closure import match_return
    from dmpano.synth import HARD_PANORAMAS, hard_family, render_sweep

    assert HARD_PANORAMAS[11 % 3] == "test-sphere.jpg"
    sweep = render_sweep(shared_path("panoramas", "test-sphere.jpg"), hard_family(12)[11])
    truth = sweep.truth
    first = sweep[0].image
    off = {}
    for e in range(226, 246, 2):
        found = match_return(first, sweep[e].image, e, [F])
        true = relative_homography(truth.K[0], truth.R[0], truth.K[e], truth.R[e])
        if found is None or found.homography is None:
            off[e] = np.inf
        else:
            off[e] = band_error(found.homography, true, W, H)
    assert max(off.values()) < 1.0, off


def _sweep_17(tmp_path, caplog, monkeypatch=None):
    """Hard sweep 17 built (see :func:`_test_sphere_build`), with, when ``monkeypatch`` is
    given, the closure search's returns cut to the earliest that passed. Returns the
    result, the truth and the true yaw (degrees from frame 0) of every return that passed."""
    from dmpano.mosaic.closure import ClosureSearch

    passed = []
    resolve = ClosureSearch.resolve

    def spy(self):
        best = resolve(self)
        returns = [c for c in (best, *self.alternatives) if c is not None]
        passed.extend(returns)
        if monkeypatch is not None and returns:
            self.closure = min(returns, key=lambda c: c.frame)
            self.alternatives = ()
        return self.closure

    mp = monkeypatch or pytest.MonkeyPatch()
    mp.setattr(ClosureSearch, "resolve", spy)
    try:
        res, truth = _test_sphere_build(tmp_path, 17, caplog)
    finally:
        if monkeypatch is None:
            mp.undo()
    yaw = np.abs(np.asarray(truth.yaw_deg) - truth.yaw_deg[0])
    return res, truth, [float(yaw[res.motions[c.frame].index]) for c in passed]


@pytest.mark.slow
@pytest.mark.shared
def test_a_turn_closes_on_its_true_return_where_the_scene_repeats(tmp_path, caplog):
    """test-sphere is a grid every 45° over smooth gradients; hard sweep 17 returns 12.5°
    higher than frame 0 and rolled 6.5°, its last frame. Frames a grid cell early match
    frame 0 as well as the thumbnails can tell, and one once closed the turn 35° short (a
    focal length of 333 px for the true 384; then refused, the pan left open). Every
    return that passes near a turn is kept now and tried best first, a refuted one
    dropped; and when none stands, the frames the open pan's cameras place a turn on are
    matched in full: the true return closes it. Its length then holds as well as the pairs
    do: one fast step read as a zoom of 1.06 and re-zoomed, 20 px off, made it 0.9 % long
    until a re-zoomed pair with a doubtful residual went to the features too."""
    res, truth, yaws = _sweep_17(tmp_path, caplog)
    geo = res.geometry
    assert geo.wraps and geo.closure is not None, (yaws, caplog.text)
    yaw = abs(truth.yaw_deg[res.motions[geo.closure.frame].index] - truth.yaw_deg[0])
    print(f"closed at {yaw:.1f}° (passed: {yaws}), f {geo.focal:.2f} px")
    assert abs(yaw - 360.0) < 12.0, (yaw, yaws)
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, (geo.focal, yaw, yaws)


@pytest.mark.slow
@pytest.mark.shared
def test_a_false_closing_match_is_refused(tmp_path, caplog, monkeypatch):
    """Hard sweep 17's earliest return that passes lies a grid cell (about 35°) before the
    true one: taken alone as the closing match, its loop is a turn of the wrong length,
    which neither the open solve nor the frames' perspective allow. It is refused and,
    with no return looked for where the open cameras place it, the pan left open, rather
    than a panorama torn apart."""
    monkeypatch.setattr("dmpano.pipeline._return_by_geometry", lambda *a: None)
    res, _, yaws = _sweep_17(tmp_path, caplog, monkeypatch)
    assert yaws and min(yaws) < 340.0, yaws  # a false return passed (the case tested)
    assert "taken as a false match" in caplog.text and "the pan is left open" in caplog.text
    assert not res.geometry.wraps and res.geometry.closure is None


@pytest.mark.slow
@pytest.mark.shared
def test_a_true_closing_match_is_kept_where_the_open_solve_is_long(tmp_path, caplog):
    """On hard sweep 2 (test-sphere) the texture lies at the frames' sides (the grid
    lines), where the pan's keystone is largest, so the similarities lengthen the open
    solve's focal length by about 9 %, past the 8 % that refutes a closing match; the
    frames' perspective (feature matches fitted with rotations) puts it within 2 % of the
    closed turn's, and the true closing match stands."""
    res, truth = _test_sphere_build(tmp_path, 2, caplog)
    geo = res.geometry
    assert geo.wraps and geo.closure is not None, caplog.text
    assert abs(geo.focal / truth.focal[0] - 1) < 0.02, geo.focal


@pytest.mark.slow
@pytest.mark.shared
def test_a_scale_drifting_over_a_fast_pan_is_not_taken_for_a_zoom(tmp_path, caplog):
    """Hard sweep 14 (test-sphere): over its first 68 frames, 4° a frame, the pairs' scale
    drifts to x1.22 while the camera turns 2.2 frame widths. Read as a zoom, those frames
    were rescaled (frame 0 by 1.16, the closing match with it) and the turn closed 3.2 %
    short; no zoom's frames turn that far, and the turn now closes within 0.5 %."""
    res, truth = _test_sphere_build(tmp_path, 14, caplog)
    geo = res.geometry
    assert geo.wraps and geo.closure is not None, caplog.text
    assert geo.zoom is None or np.allclose(geo.zoom, 1.0), geo.zoom
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal


@pytest.mark.slow
@pytest.mark.shared
def test_a_real_pan_keeps_one_exposure_where_the_light_does_not_change():
    """sample-cut (a real 125° pan at sunrise, every third frame): the frames see the same
    light, and the exposure factors measured through the cameras stay within 2 % of frame
    0's. The chain of the similarities' ratios had reached 1.15 here (1.52 on every frame),
    washing out the lake and the sky of the pan's second half."""
    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.pipeline import BuildConfig, run_pipeline

    source = open_frames(shared_path("videos", "sample-cut.mp4"), step=3)
    res = run_pipeline(source, BuildConfig(objects=ObjectsConfig(enabled=False)))
    gains = res.geometry.gains
    assert np.abs(np.log(gains)).max() < 0.02, (gains.min(), gains.max())


@pytest.mark.shared
@pytest.mark.slow
def test_a_real_long_lens_pan_is_read_as_one_and_its_focal_length_holds():
    """sample-cut (a real open pan, every third frame) was filmed with a long lens: rotations
    of its frames fit as well at any focal length from some 3000 px up (a quarter of a
    pixel of trimmed reprojection error, against 0.8 px at the 55° field of view). Its
    similarities' scale read it as 1155 px and a 145° pan, and each round of measuring the
    pairs again moved it by another 4 %. Now the frames' perspective bounds it from below
    only, the span is said to be at most what that gives, and more rounds leave it."""
    from dataclasses import replace

    from dmpano.bundle.manifest import span_words
    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.pipeline import BuildConfig, run_pipeline

    cfg = BuildConfig(objects=ObjectsConfig(enabled=False))
    got = {}
    for rounds in (2, 3):
        c = replace(cfg, mosaic=replace(cfg.mosaic, remeasure_rounds=rounds))
        res = run_pipeline(open_frames(shared_path("videos", "sample-cut.mp4"), step=3), c)
        got[rounds] = res.geometry
    geo = got[2]
    low, high = geo.extra["focal_range_px"]
    print(f"focal {geo.focal:.0f} px ({low:.0f} px or longer), span {geo.span_deg:.0f}°")
    assert high is None and geo.focal == pytest.approx(low)
    assert geo.focal > 3 * 640  # a lens of under 19°, not the 55° one
    assert geo.span_deg < 90
    pano = {"span_deg": geo.span_deg, "focal_px": geo.focal, "focal_range_px": [low, high]}
    assert span_words(pano) == f"at most {geo.span_deg:.0f}°"
    assert got[3].focal == pytest.approx(geo.focal, rel=1e-9)


@pytest.mark.slow
@pytest.mark.shared
def test_cameras_over_a_grid_on_smooth_gradients(tmp_path, caplog):
    """Hard sweep 8 (test-sphere): the frames' centre band holds smooth gradients and at
    most a horizontal grid line, so a pair measured again there says nothing of the pan;
    measured again over the whole overlap, where the vertical lines are, the cameras are
    within a fifth of a degree of the truth at the median and half a degree at worst
    (measured: 0.06° and 0.09°; 0.63° and 1.9° with the pairs' own band). Near its end a
    6 px step found no overlap in the full search and the features read it with a scale
    of 0.82, 22 px off (the last cameras 2.7° off): from the previous pair's motion, 0.8 px."""
    res, truth = _test_sphere_build(tmp_path, 8, caplog)
    geo = res.geometry
    assert geo.wraps, caplog.text
    index = np.array([m.index for m in res.motions])
    est = np.asarray(geo.rotations.v)  # camera-t rays -> world (frame 0's camera)
    true = np.asarray(truth.R)[index]  # world -> camera t
    off = []
    for k in range(len(index)):
        rel_true = true[k] @ true[0].T  # camera 0 -> camera t
        rel_est = est[k].T @ est[0]
        off.append(np.degrees(np.linalg.norm(log_so3(rel_true @ rel_est.T))))
    assert np.median(off) < 0.2 and max(off) < 0.5, (np.median(off), max(off))
    # the vertical: the optical axes' plane was 7.1° off it (the tilt's random walk), the
    # grid's meridians give it (measured: 0.01°)
    up = np.array([0.0, -1.0, 0.0])
    true_up = np.einsum("kij,kj->ki", est, np.einsum("kij,j->ki", true, up)).mean(axis=0)
    tilt = np.degrees(np.arccos(true_up @ up / np.linalg.norm(true_up)))
    assert tilt < 0.5 and "vertical lines" in res.geometry.extra.get("level_source", ""), tilt


@pytest.mark.slow
@pytest.mark.shared
def test_a_1280_px_turn_is_measured_again_finely_enough(tmp_path):
    """bench/build.py's 1280x720 turn of puydesancy (seed 2: 3° a frame, 131 frames,
    bounded wobble): its pairs and links measured again two octaves below the frames
    (320 px wide, not 160), the panorama's local offsets against the true cylinder
    spread by at most half a pixel (0.42 px when written; 0.57 px at 160 px, where a
    smooth 0.45 px bend gathered at the turn's end)."""
    import cv2

    from dmpano.dynamic.config import ObjectsConfig
    from dmpano.io import open_frames
    from dmpano.mosaic.score import score_panorama
    from dmpano.pipeline import BuildConfig, run_pipeline
    from dmpano.synth import SweepConfig, write_sweep

    cfg = SweepConfig(
        width=1280, height=720, focal_px=1280.0, pan_speed_deg=3.0, max_pan_deg_per_frame=4.0,
        seed=2,
    )  # fmt: skip
    write_sweep(shared_path("panoramas", "puydesancy.jpg"), tmp_path / "s", cfg)
    res = run_pipeline(
        open_frames(tmp_path / "s" / "sweep.mp4"), BuildConfig(objects=ObjectsConfig(enabled=False))
    )
    assert res.wraps
    assert abs(res.geometry.focal / 1280.0 - 1.0) < 0.001, res.geometry.focal
    score = score_panorama(res.panorama, cv2.imread(str(tmp_path / "s" / "cylinder.png")))
    print(score.summary())
    assert score.spread <= 0.5, score.summary()


@pytest.mark.slow
@pytest.mark.shared
def test_a_sparse_scene_misregistered_by_its_pairs_shows_no_movers(tmp_path, caplog):
    """Hard sweep 17 with the objects stage on: its pairs misplace test-sphere's thin grid
    lines by 1-3 px, and the lines read as movers in half the frames (123 when this was
    written); the pairs registered again without them drove the focal length 1.3 % short,
    and the lines and labels cut out of the median left the panorama at 27 dB. Differenced
    again through the solved cameras the lines vanish: no object is left, the pairs have
    their first motion back, and the turn is the one the stage off gives."""
    import cv2

    from dmpano.mosaic.score import score_panorama

    res, truth = _test_sphere_build(tmp_path, 17, caplog, objects=True)
    geo = res.geometry
    assert geo.wraps, caplog.text
    assert "objects dropped" in caplog.text
    assert not res.objects.frames and res.objects.reregistered == 0
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal
    score = score_panorama(res.panorama, cv2.imread(str(tmp_path / "s" / "cylinder.png")))
    assert score.psnr_db >= 33.0, score.summary()


@pytest.mark.slow
@pytest.mark.shared
def test_a_false_loop_the_cameras_cannot_fit_is_refused(tmp_path, caplog):
    """Hard sweep 11 of seed0 2000 (test-sphere, a family no parameter was chosen on): frame
    53, 143.5° round, matches frame 0 (the grid repeats). The open solve's focal length
    (217 px for the true 384) refutes the loop, but the frames' perspective (387 px) is
    near the closed solve's 372 px, which once kept it: a panorama torn apart, 9 dB, its
    vertical 20.7° off. Its closed solve fits its constraints to 6-11 px RMS where a true
    loop fits to a fraction of a pixel; refused, the true return closes the turn."""
    res, truth = _test_sphere_build(tmp_path, 11, caplog, seed0=2000)
    geo = res.geometry
    assert "taken as a false match" in caplog.text
    assert geo.wraps and geo.closure is not None, caplog.text
    yaw = abs(truth.yaw_deg[res.motions[geo.closure.frame].index] - truth.yaw_deg[0])
    assert abs(yaw - 360.0) < 12.0, yaw
    assert abs(geo.focal / truth.focal[0] - 1) < 0.005, geo.focal
