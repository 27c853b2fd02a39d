"""Unit checks of the mosaic's geometry: eq. 19, the chain solver, the cone's maps."""

from __future__ import annotations

import numpy as np
import pytest

from dmpano.geometry import Similarity
from dmpano.mosaic.accumulate import accumulate, accumulate_gains, solve_gains
from dmpano.mosaic.cone import ConeGeometry
from dmpano.mosaic.graph import solve_chain

from conftest import shared_path

W, H = 384, 288


def _pairs(n=40, seed=0):
    rng = np.random.default_rng(seed)
    mats = [np.eye(3)]
    for _ in range(n):
        th = Similarity(tu=rng.uniform(10, 15), tv=rng.normal(0, 1), alpha=rng.normal(0, 0.01))
        mats.append(th.pixel_matrix(W, H))
    return np.array(mats)


def test_chain_without_links_is_eq19():
    pairs = _pairs()
    assert np.allclose(solve_chain(pairs, [], W, H), accumulate(pairs), atol=1e-9)


def test_a_consistent_link_changes_nothing_and_a_wrong_one_is_spread():
    pairs = _pairs()
    chain = accumulate(pairs)
    good = (20, 10, np.linalg.inv(chain[10]) @ chain[20])
    assert np.allclose(solve_chain(pairs, [good], W, H), chain, atol=1e-6)
    off = good[2].copy()
    off[1, 2] += 3.0  # a link 3 px off vertically: the solution moves by a fraction of it
    moved = solve_chain(pairs, [(20, 10, off)], W, H)
    d = abs(moved[20][1, 2] - chain[20][1, 2])
    assert 0.1 < d < 3.0


def test_cone_maps_round_trip():
    o = np.array([1000.0, -14000.0])
    pt = lambda r, a: (o[0] + r * np.cos(a), o[1] + r * np.sin(a))  # noqa: E731
    a0, th = np.pi / 2, 0.16
    cone = ConeGeometry.from_segments(
        pt(14000, a0), pt(14288, a0), pt(14000, a0 - th), pt(14288, a0 - th)
    )
    assert np.isclose(cone.theta, th) and np.allclose(cone.apex, o)
    lr = np.array([[0.0, 0.0], [100.0, 50.0], [cone.width - 1.0, cone.height - 1.0]])
    assert np.allclose(cone.mosaic_to_panorama(cone.panorama_to_mosaic(lr)), lr, atol=1e-6)
    flat = ConeGeometry.from_segments((0, 0), (0, 288), (2400, 5), (2401, 290))
    assert np.allclose(flat.mosaic_to_panorama(flat.panorama_to_mosaic(lr)), lr, atol=1e-6)


def _band_similarity(h: np.ndarray, width: int, height: int) -> np.ndarray:
    """Least-squares similarity (pixels) of a homography over the central band."""
    from dmpano.geometry import BAND_FRAC

    cx = (width - 1) / 2.0
    half = 0.5 * BAND_FRAC * width
    xs, ys = np.meshgrid(np.linspace(cx - half, cx + half, 5), np.linspace(0, height - 1, 25))
    p = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], axis=1)
    q = p @ h.T
    q = q[:, :2] / q[:, 2:]
    # x' = a x + b y + tx, y' = -b x + a y + ty
    rows = np.zeros((2 * len(p), 4))
    rows[0::2] = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p)), np.zeros(len(p))])
    rows[1::2] = np.column_stack([p[:, 1], -p[:, 0], np.zeros(len(p)), np.ones(len(p))])
    a, b, tx, ty = np.linalg.lstsq(rows, q.ravel(), rcond=None)[0]
    return np.array([[a, b, tx], [-b, a, ty], [0.0, 0.0, 1.0]])


def test_pair_rotations_recover_the_camera_rotation_from_band_similarities():
    from dmpano.mosaic.rotations import log_so3, pair_rotation, pair_rotations
    from dmpano.synth.camera import intrinsics, rotation_matrix

    w, h, f = 384, 288, 384.0
    k = intrinsics(f, w, h)
    truths, sims = [], []
    for yaw, pitch, roll in [(2.0, 0.5, -0.4), (-1.5, 1.2, 0.8), (25.0, 1.0, 1.5), (0, 0, 0)]:
        # camera t relative to camera t-1: current rays -> previous rays
        r = rotation_matrix(*np.radians([yaw, pitch, roll])).T
        hom = k @ r @ np.linalg.inv(k)
        truths.append(r)
        sims.append(_band_similarity(hom / hom[2, 2], w, h))
    got = pair_rotations(np.array(sims), f, w, h)
    for r_true, r_est, m in zip(truths, got, sims, strict=True):
        err = np.degrees(np.linalg.norm(log_so3(r_est @ r_true.T)))
        assert err < 0.01, err  # a hundredth of a degree, even 25 degrees apart
        assert np.allclose(pair_rotation(m, f, w, h), r_est)
        assert np.allclose(r_est @ r_est.T, np.eye(3), atol=1e-12)


def test_so3_maps_are_inverse_and_batched():
    from dmpano.mosaic.rotations import exp_so3, log_so3

    rng = np.random.default_rng(0)
    v = rng.normal(0, 0.5, (20, 3))
    v[0] = 0.0
    v[1] = [1e-13, 0, 0]
    r = exp_so3(v)
    assert r.shape == (20, 3, 3)
    assert np.allclose(log_so3(r), v, atol=1e-12)
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-12)
    assert np.allclose(exp_so3(v[5]), r[5])


def test_score_panorama_removes_a_global_rotation_and_finds_a_step():
    import cv2

    from dmpano.mosaic.score import _untilt, score_panorama
    from dmpano.synth import bundled_panorama
    from dmpano.synth.cylinder import render_cylinder

    truth = render_cylinder(bundled_panorama(), 240.0, 260)  # 1508 px around
    tw = truth.shape[1]
    # ours: the truth turned (a tilted axis of 3 px amplitude), shifted 7.3 columns and
    # 2.6 rows down, with black borders where nothing was seen
    ours = _untilt(truth, np.array([2.0, -2.2]), (truth.shape[0] - 1) / 2.0)
    ours = cv2.warpAffine(
        np.concatenate([ours] * 3, axis=1), np.float32([[1, 0, 7.3 - tw], [0, 1, 2.6]]), (tw, 260)
    )
    ours[:12] = 0
    ours[-20:] = 0
    good = score_panorama(ours, truth)
    assert good.spread < 0.1, good.summary()
    # two bilinear resamplings of a textured image, not the alignment, bound the PSNR
    assert good.psnr_db > 28.0, good.summary()
    assert abs(good.tilt_px - np.hypot(2.0, 2.2)) < 0.1, good.summary()
    assert np.allclose(good.offset, (7.3, 2.6), atol=0.05), good.offset
    assert abs(good.wrap_dx) < 0.1 and abs(good.wrap_dy) < 0.1, good.summary()
    # a 3-row step in the middle of the turn shows as the spread and costs PSNR
    bad = ours.copy()
    bad[:, tw // 3 : 2 * tw // 3] = np.roll(bad[:, tw // 3 : 2 * tw // 3], 3, axis=0)
    worse = score_panorama(bad, truth)
    assert worse.spread > 2.0, worse.summary()
    assert worse.psnr_db < good.psnr_db - 3.0, worse.summary()


@pytest.mark.shared
def test_score_panorama_measures_only_the_axes_a_tile_holds():
    """test-sphere.jpg is a grid of thin lines on smooth gradients: a column tile without a
    vertical line (or with one at its edge, where the correlation's window hides it) holds
    no x offset, and its phase correlation read any value (a "spread" of 100-200 px on
    panoramas within a pixel of the truth). Such an axis is not measured; the others are."""
    from dmpano.mosaic.score import score_panorama
    from dmpano.synth.cylinder import render_cylinder

    truth = render_cylinder(shared_path("panoramas", "test-sphere.jpg"), 384.0, 420)
    rng = np.random.default_rng(2)
    ours = np.clip(truth + rng.normal(0, 2.0, truth.shape), 0, 255).astype(np.uint8)
    s = score_panorama(ours, truth)
    assert np.isnan(s.local_dx).sum() >= 5 and np.isfinite(s.local_dx).sum() >= 5, s.local_dx
    assert s.spread < 0.2, s.summary()
    # a 3-row step over a third of the turn still shows
    tw = truth.shape[1]
    ours[:, tw // 3 : 2 * tw // 3] = np.roll(ours[:, tw // 3 : 2 * tw // 3], 3, axis=0)
    assert score_panorama(ours, truth).spread > 2.0


def test_focal_length_from_the_long_links():
    from dmpano.mosaic.accumulate import estimate_focal_links
    from dmpano.synth import SweepConfig
    from dmpano.synth.sweep import plan_sweep
    from dmpano.synth.truth import true_homography

    # fields of view of 53° (f = w) and 31°; the similarity of a full-height band reads the
    # pan-induced scale a little low (1.5-4 % here, less from the engine's own band fits)
    for f, size in ((192.0, (192, 144)), (384.0, (384, 288)), (700.0, (384, 288))):
        cfg = SweepConfig(width=size[0], height=size[1], focal_px=f, pan_speed_deg=2.0, seed=3)
        truth = plan_sweep(cfg)
        w, h = truth.width, truth.height
        yaw = np.degrees(np.unwrap(np.radians(truth.yaw_deg)))
        step = np.degrees(0.25 * w / f)  # links a quarter frame width of pan back
        links = []
        for t in range(0, truth.n_frames, 2):
            j = int(np.searchsorted(yaw, yaw[t] - step * np.sign(yaw[-1] - yaw[0])))
            j = min(max(j, 0), truth.n_frames - 1)
            if abs(yaw[t] - yaw[j]) >= 0.8 * step:
                links.append((t, j, _band_similarity(true_homography(truth, t, j), w, h)))
        got = estimate_focal_links(links, w, h)
        assert got is not None and abs(got / f - 1) < 0.05, (f, got)
    # a flat scene panned past (pure translations: no pan-induced scale) has no focal length
    flat = [
        (t, t - 8, np.array([[1.0, 0, -90.0 - t % 3], [0, 1.0, 0.5], [0, 0, 1]])) for t in range(30)
    ]
    assert estimate_focal_links(flat, 384, 288) is None


def test_a_band_without_texture_keeps_its_procrustes_rotation():
    """A pair whose band had no information (every cell's weight zero, as on a blank
    stretch of a grid panorama) once left the band-projection solve singular and raised
    LinAlgError out of the build; it keeps the rotation read off its similarity, and the
    other pairs of the batch are solved as they are alone."""
    from dmpano.mosaic.rotations import pair_rotations

    w, h, f = 384, 288, 221.0
    m = np.array([[0.9782, -1e-4, -10.92], [1e-4, 0.9782, 0.458], [0.0, 0.0, 1.0]])
    m2 = np.array([[1.0, -2e-3, 8.0], [2e-3, 1.0, 1.5], [0.0, 0.0, 1.0]])
    pts = np.zeros((2, 16, 2))
    wts = np.zeros((2, 16, 2, 2))
    pts[1] = np.stack(np.meshgrid([-20.0, 20.0], np.linspace(-130, 130, 8)), -1).reshape(-1, 2)
    wts[1] = np.eye(2) * 50.0
    got = pair_rotations(np.stack([m, m2]), f, w, h, (pts, wts))
    assert np.allclose(got[0], pair_rotations(m, f, w, h), atol=1e-12)
    alone = pair_rotations(m2[None], f, w, h, (pts[1:], wts[1:]))[0]
    assert np.allclose(got[1], alone, atol=1e-9)
    assert not np.allclose(alone, pair_rotations(m2, f, w, h), atol=1e-6)  # it did undo


def test_exposures_from_a_closed_graph_spread_the_chains_error():
    """Pairs each measured 0.05 % bright (the bias of a similarity's keystone), a turn of
    200 frames closed by a ratio measured right: the chain ends 10 % off, the graph
    spreads the error and ends within the pairs' share of it."""
    rng = np.random.default_rng(2)
    n = 200
    true = np.exp(np.cumsum(rng.normal(0, 0.002, n)))  # the factor to frame 0's exposure
    true /= true[0]
    exact = {(t, t - 1): true[t] / true[t - 1] for t in range(1, n)}
    exact[(n - 1, 0)] = true[n - 1]
    pair = np.concatenate([[1.0], [exact[(t, t - 1)] for t in range(1, n)]])
    # exact ratios: the exposures themselves, chain or graph
    assert np.allclose(solve_gains(pair, exact), true, rtol=1e-9)
    assert np.allclose(accumulate_gains(pair), true, rtol=1e-9)
    biased = {k: v * 1.0005 for k, v in exact.items() if k != (n - 1, 0)}
    biased[(n - 1, 0)] = exact[(n - 1, 0)]
    chain = accumulate_gains(np.concatenate([[1.0], [biased[(t, t - 1)] for t in range(1, n)]]))
    graph = solve_gains(pair, biased)
    assert np.abs(np.log(chain / true)).max() > 0.09
    assert np.abs(np.log(graph / true)).max() < 0.03
    assert graph[0] == 1.0
    # a pair with no ratio keeps the chain's own; nonsense ratios are ignored
    partial = {k: v for k, v in exact.items() if k != (50, 49)}
    partial[(10, 3)] = float("nan")
    partial[(11, 4)] = -1.0
    assert np.allclose(solve_gains(pair, partial), true, rtol=1e-9)
