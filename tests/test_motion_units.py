"""Unit tests of the per-level solver, the robust fit and the pair registration."""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from dmpano.geometry import Similarity, band_error
from dmpano.motion import MotionConfig, PairStatus, register_pair
from dmpano.motion import blockmatch as bm
from dmpano.motion.robust import block_aperture, confidence, robust_similarity

W, H = 384, 288


def warp_crop(texture: np.ndarray, theta: Similarity, x0: int = 150, y0: int = 120) -> np.ndarray:
    """The current frame seen through ``theta`` (current -> reference) from a reference crop at
    (x0, y0) of ``texture``."""
    t = np.array([[1.0, 0, x0], [0, 1.0, y0], [0, 0, 1.0]])
    m = t @ theta.pixel_matrix(W, H)
    return cv2.warpAffine(texture, m[:2], (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


def test_solve_level_finds_integer_shift_both_paths(texture):
    grey = cv2.cvtColor(texture, cv2.COLOR_BGR2GRAY)
    ref = np.ascontiguousarray(grey[100:244, 100:292])
    cur = np.ascontiguousarray(grey[103:247, 95:287])  # ref(x) = cur(x + (5, -3))
    grid = bm.Grid.for_image(ref.shape, 16)
    pred = np.zeros((grid.count, 2), np.int64)
    tiles = bm._sad_tiles  # both SAD paths must give the same cube
    org = grid.origins()
    curp = cv2.copyMakeBorder(cur, 8, 8, 8, 8, cv2.BORDER_REFLECT_101)
    win = np.lib.stride_tricks.sliding_window_view(curp, (20, 20))[org[:, 1] + 6, org[:, 0] + 6]
    assert np.array_equal(bm._sad_broadcast(ref, win, grid), tiles(ref, win, grid, 2, 2))
    m = bm.solve_level(ref, cur, grid, pred + np.array([5, -3]), (2, 2))
    inner = m.valid
    assert inner.sum() > grid.count // 2
    assert np.all(m.disp[inner] == [5, -3])


@pytest.mark.parametrize(("ny", "nx", "sy", "sx"), [(3, 6, 46, 70), (2, 2, 80, 90)])
def test_a_large_sad_cube_computed_block_by_block_is_the_sum_of_absolute_differences(
    ny, nx, sy, sx
):
    """The coarse level of a large frame (many blocks, thousands of displacements) goes
    block by block: each cell is the plain sum of |window - block| over the block."""
    rng = np.random.default_rng(5)
    b = 16
    grid = bm.Grid.for_image((b * ny, b * nx), b)
    ref = rng.integers(0, 256, (b * ny, b * nx), dtype=np.uint8)
    win = rng.integers(0, 256, (grid.count, sy, sx), dtype=np.uint8)
    assert grid.count * (sy - b + 1) * (sx - b + 1) * b * b > bm._CUBE_CHUNK
    sad = bm._sad_broadcast(ref, win, grid)
    blocks = bm._ref_blocks(ref, grid).transpose(0, 2, 1, 3).reshape(grid.count, b, b)
    for i, dy, dx in [(0, 0, 0), (grid.count - 1, sy - b, sx - b), (1, 7, 11)]:
        cell = np.abs(win[i, dy : dy + b, dx : dx + b].astype(int) - blocks[i]).sum()
        assert sad[i, dy, dx] == cell
    # every cell, against a brute-force NumPy cube
    cand = np.lib.stride_tricks.sliding_window_view(win, (b, b), axis=(1, 2)).astype(int)
    assert np.array_equal(sad, np.abs(cand - blocks[:, None, None]).sum(axis=(3, 4)))


def test_ties_take_the_smallest_displacement():
    flat = np.full((64, 64), 128, np.uint8)
    grid = bm.Grid.for_image(flat.shape, 16)
    m = bm.solve_level(flat, flat, grid, np.zeros((grid.count, 2), np.int64), (3, 3))
    assert np.all(m.disp == 0)  # every candidate ties at SAD 0: the zero displacement wins


def test_confidence_eq8():
    w = confidence(np.array([0.0, 0.0, 255.0 * 256]), np.array([10.0, 5.0, 10.0]), 16, 8.0)
    assert math.isclose(w[0], 1.0)  # perfect match, strongest texture
    assert math.isclose(w[1], (1 - math.exp(-4.0)) / (1 - math.exp(-8.0)))
    assert w[2] == 0.0  # worst possible match


def test_robust_fit_ignores_outliers():
    rng = np.random.default_rng(3)
    th = Similarity(tu=7.5, tv=-2.0, alpha=0.02, s=1.03)
    ref = rng.uniform(-180, 180, (300, 2))
    cur = ref @ np.linalg.inv(th.matrix())[:2, :2].T + np.linalg.inv(th.matrix())[:2, 2]
    cur = cur + rng.normal(0, 0.05, cur.shape)
    cur[:90] += rng.uniform(-30, 30, (90, 2))  # 30 % of the matches on a moving object
    fit = robust_similarity(ref, cur, np.ones(300), 1e-3, 20)
    assert np.allclose(fit.theta.as_tuple(), th.as_tuple(), atol=[0.05, 0.05, 1e-4, 1e-4])
    assert fit.weights[:90].mean() < 0.1 * fit.weights[90:].mean()


def test_block_aperture_of_an_edge_a_corner_and_a_flat_block():
    blocks = np.full((4, 16, 16), 120, np.uint8)
    blocks[0][:, 8:] = 220  # a vertical edge: x is measured, y is not
    blocks[1][8:] = 30  # a horizontal edge
    blocks[2][:8, :8] = 250  # a corner: both
    a = np.concatenate([block_aperture(b, 16, 1, 1) for b in blocks])  # the last flat
    assert np.allclose(a[0], [[1, 0], [0, 0]], atol=1e-6)
    assert np.allclose(a[1], [[0, 0], [0, 1]], atol=1e-6)
    assert np.allclose(a[2], np.eye(2), atol=1e-6)
    assert np.array_equal(a[3], np.eye(2))


def test_edge_blocks_count_across_the_edge_only():
    """Blocks on straight edges slide along them (a grid line on a smooth field): with
    their apertures the fit takes only what they measure and recovers the motion; weighed
    alike both ways, the slides pull it off or get the blocks rejected."""
    rng = np.random.default_rng(5)
    th = Similarity(tu=12.0, tv=-3.0, alpha=0.01, s=1.004)
    ys = np.linspace(-120, 120, 9)
    xs = np.linspace(-160, 160, 11)
    cur = np.concatenate(
        [np.column_stack([np.full(9, x), ys]) for x in (-150.0, 140.0)]  # vertical edges
        + [np.column_stack([xs, np.full(11, y)]) for y in (-90.0,)]  # a horizontal one
        + [np.array([[30.0, 40.0], [-60.0, 20.0]])]  # two corners
    )
    inv = np.linalg.inv(th.matrix())
    cur = cur @ inv[:2, :2].T + inv[:2, 2]
    ref = cur @ th.matrix()[:2, :2].T + th.matrix()[:2, 2] + rng.normal(0, 0.05, cur.shape)
    ap = np.empty((len(cur), 2, 2))
    ap[:18], ap[18:29], ap[29:] = np.diag([1.0, 0.0]), np.diag([0.0, 1.0]), np.eye(2)
    ref[:18, 1] += rng.uniform(-4, 4, 18)  # each slides along its edge
    ref[18:29, 0] += rng.uniform(-4, 4, 11)
    w0 = np.ones(len(cur))
    fit = robust_similarity(ref, cur, w0, 1e-3, 20, True, ap)
    plain = robust_similarity(ref, cur, w0, 1e-3, 20, True)
    truth = th.pixel_matrix(W, H)
    assert band_error(fit.theta.pixel_matrix(W, H), truth, W, H) < 0.1
    assert band_error(plain.theta.pixel_matrix(W, H), truth, W, H) > 0.3


def test_parallel_edges_alone_do_not_determine_a_motion():
    cur = np.column_stack([np.full(9, 40.0), np.linspace(-100, 100, 9)])
    ap = np.broadcast_to(np.diag([1.0, 0.0]), (9, 2, 2)).copy()
    ref = cur + np.array([3.0, 0.0])
    assert robust_similarity(ref, cur, np.ones(9), 1e-3, 20, True, ap) is None


@pytest.mark.shared
@pytest.mark.parametrize("yaw", [-80.0, -95.0])
def test_thin_grid_lines_on_a_smooth_field_register(yaw):
    """test-sphere.jpg is a one-pixel grid every 45° over smooth colour gradients: a frame
    sees a line or two. Matched a level finer (the lines lose half their gradient an
    octave) with each block's aperture, the pair registers; without, no block motion
    gathers enough blocks and the pair is reported as not overlapping."""
    from dmpano.synth.camera import Equirect, intrinsics, relative_homography, rotation_matrix

    from conftest import shared_path

    pano = Equirect.load(shared_path("panoramas", "test-sphere.jpg"))
    d = np.radians
    r0 = rotation_matrix(d(yaw), d(6.0), d(2.0))
    r1 = rotation_matrix(d(yaw + 3.0), d(6.3), d(2.2))
    rng = np.random.default_rng(0)
    f0, f1 = (
        np.clip(pano.render(r, 384.0, W, H) + rng.normal(0, 2, (H, W, 3)), 0, 255).astype(np.uint8)
        for r in (r0, r1)
    )
    k = intrinsics(384.0, W, H)
    res = register_pair(f0, f1)
    assert res.ok, res.reason
    assert band_error(res.to_prev, relative_homography(k, r1, k, r0), W, H) < 1.0
    paper_like = register_pair(f0, f1, MotionConfig(aperture=False, inherit_textured=False))
    assert paper_like.status is PairStatus.NO_OVERLAP


@pytest.mark.parametrize("paper", [False, True])
def test_register_similarity_pairs(texture, paper):
    cfg = MotionConfig.paper() if paper else MotionConfig()
    ref = texture[120 : 120 + H, 150 : 150 + W]
    rng = np.random.default_rng(11)
    errs = []
    for _ in range(6):
        th = Similarity(
            tu=rng.uniform(-25, 25),
            tv=rng.uniform(-8, 8),
            alpha=math.radians(rng.uniform(-1.5, 1.5)),
            s=rng.uniform(0.97, 1.03),
        )
        cur = warp_crop(texture, th)
        cur = np.clip(cur + rng.normal(0, 2, cur.shape), 0, 255).astype(np.uint8)
        r = register_pair(ref, cur, cfg)
        assert r.ok, r.reason
        errs.append(band_error(r.to_prev, th.pixel_matrix(W, H), W, H))
    # the paper's integer block matches are good to a few tenths; dmpano's to hundredths
    assert max(errs) < (0.6 if paper else 0.05), errs


def test_blank_frames_are_low_texture():
    blank = np.full((H, W, 3), 90, np.uint8)
    r = register_pair(blank, blank)
    assert r.status is PairStatus.LOW_TEXTURE and not r.ok
    assert "texture" in r.reason
    assert np.array_equal(r.to_prev, np.eye(3))


def test_unrelated_frames_do_not_register(texture):
    a = texture[0:H, 0:W]
    b = cv2.rotate(texture[300 : 300 + H, 400 : 400 + W], cv2.ROTATE_180)
    r = register_pair(a, np.ascontiguousarray(b))
    assert r.status is PairStatus.NO_OVERLAP, (r.status, r.theta)


def test_excluded_blocks_do_not_pull(texture):
    ref = texture[120 : 120 + H, 150 : 150 + W].copy()
    th = Similarity(tu=10.0, tv=1.0)
    cur = warp_crop(texture, th).copy()
    # a large "moving object": a bright patch on a third of the current frame
    cur[60:220, 200:330] = cv2.flip(cur[60:220, 200:330], 1)
    mask = np.zeros((H, W), bool)
    mask[50:230, 200:345] = True
    r = register_pair(ref, cur, MotionConfig(), exclude=mask)
    assert r.ok
    assert band_error(r.to_prev, th.pixel_matrix(W, H), W, H) < 0.05


def test_config_validation_names_the_parameter():
    from dmpano.errors import ParameterError

    with pytest.raises(ParameterError, match="kappa"):
        MotionConfig(kappa=0)


def test_match_correction_restarts_from_the_average(texture):
    """Fig. 5: a motion far from the average of the previous few, with a large difference,
    is re-matched from that average."""
    from collections import deque

    from dmpano.motion.pair import prepare
    from dmpano.motion.result import PairResult
    from dmpano.motion.sequence import correct

    th = Similarity(tu=12.0, tv=1.0)
    ref = prepare(texture[120 : 120 + H, 150 : 150 + W])
    cur = prepare(warp_crop(texture, th))
    good = register_pair(ref, cur)
    wrong_theta = Similarity(tu=12.0 + 140.0, tv=1.0)  # a repetitive-texture mismatch
    wrong = PairResult(
        theta=wrong_theta,
        to_prev=wrong_theta.pixel_matrix(W, H),
        confidence=0.2,
        residual_sad=40.0,
    )
    history = deque([Similarity(tu=11.0 + 0.5 * k, tv=1.0) for k in range(5)], maxlen=5)
    residuals = deque([good.residual_sad] * 5, maxlen=5)
    fixed = correct(ref, cur, wrong, history, residuals, MotionConfig())
    assert fixed.corrected
    assert band_error(fixed.to_prev, th.pixel_matrix(W, H), W, H) < 0.05
    # a plausible motion is left alone
    kept = correct(ref, cur, good, history, residuals, MotionConfig())
    assert not kept.corrected and kept is good
    # and with correction off, the mismatch stays
    off = correct(ref, cur, wrong, history, residuals, MotionConfig(correction=False))
    assert off is wrong


# ---- the working resolution (issue 12): large frames are matched shrunk ------------------

BW, BH = 1600, 1200


@pytest.fixture(scope="module")
def big_texture() -> np.ndarray:
    """A 1500x2200 BGR crop of the bundled 4096x2048 panorama at its own resolution."""
    from dmpano.synth import bundled_panorama

    img = cv2.imread(str(bundled_panorama()))
    if img is None:
        pytest.skip("bundled panorama missing")
    return np.ascontiguousarray(img[300:1800, 900:3100])


def _big_pair(tex: np.ndarray, th: Similarity) -> tuple[np.ndarray, np.ndarray]:
    x0, y0 = 300, 150
    t = np.array([[1.0, 0, x0], [0, 1.0, y0], [0, 0, 1.0]])
    ref = tex[y0 : y0 + BH, x0 : x0 + BW]
    m = t @ th.pixel_matrix(BW, BH)
    cur = cv2.warpAffine(tex, m[:2], (BW, BH), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    return ref, cur


def test_working_resolution_reports_full_resolution_motions(big_texture):
    """A 1600x1200 pair matched at 800x600: the motion, its start, its refinement and its
    residual are all in full-resolution pixels, as accurate as at full resolution (in
    pixels of the working frame)."""
    from dmpano.motion.pair import prepare, refine_motion, residual

    th = Similarity(tu=41.0, tv=-13.0, alpha=math.radians(1.2), s=1.02)
    ref, cur = _big_pair(big_texture, th)
    truth = th.pixel_matrix(BW, BH)
    cfg = MotionConfig(work_max_side=800)
    pr, pc = prepare(ref, cfg), prepare(cur, cfg)
    assert pr.grey.shape == (600, 800) and (pr.width, pr.height) == (BW, BH) and pr.shrunk
    r = register_pair(pr, pc, cfg)
    assert r.ok, r.reason
    # 0.05 working px (the units test's bound above) is 0.1 full px
    assert band_error(r.to_prev, truth, BW, BH) < 0.1
    assert np.allclose(r.theta.as_tuple(), th.as_tuple(), atol=[0.15, 0.15, 2e-4, 2e-4])
    full = register_pair(ref, cur, MotionConfig(work_max_side=0))
    assert band_error(full.to_prev, truth, BW, BH) < 0.1
    # the diagnostics follow: block centres and band information lie in the full frame
    d = r.diagnostics
    assert d["working_size"] == (800, 600)
    assert np.all(np.abs(d["centres"]).max(axis=0) > [0.45 * BW, 0.45 * BH])  # centred
    assert np.all(np.abs(d["centres"]) < [BW / 2, BH / 2])
    assert np.abs(d["band_info"]["points"][:, 1]).max() > 0.3 * BH
    # a start in full-resolution pixels is honoured (a wrong start 12 px off converges)
    near = Similarity(th.tu + 12.0, th.tv - 6.0, th.alpha, th.s)
    again = register_pair(pr, pc, cfg, init=near)
    assert again.ok and band_error(again.to_prev, truth, BW, BH) < 0.1
    # refine_motion and residual take and return full-resolution motions
    off = truth.copy()
    off[:2, 2] += (1.5, -1.0)
    m, mad = refine_motion(pr, pc, off, cfg)
    assert band_error(m, truth, BW, BH) < 0.15 and np.isfinite(mad)
    good, overlap, _ = residual(pr, pc, truth)
    bad, _, _ = residual(pr, pc, off @ np.array([[1.0, 0, 8.0], [0, 1.0, 0], [0, 0, 1.0]]))
    assert good < 0.5 * bad and overlap > 0.8


def test_working_resolution_exclude_mask_is_full_size(big_texture):
    """An exclusion mask is given at the frame's size; a mask of the working size is an
    error naming the parameter."""
    from dmpano.errors import ParameterError
    from dmpano.motion.pair import prepare

    th = Similarity(tu=20.0, tv=5.0)
    ref, cur = _big_pair(big_texture, th)
    cfg = MotionConfig(work_max_side=800)
    pr, pc = prepare(ref, cfg), prepare(cur, cfg)
    mask = np.zeros((BH, BW), bool)
    mask[:, : BW // 4] = True
    r = register_pair(pr, pc, cfg, exclude=mask)
    assert r.ok and band_error(r.to_prev, th.pixel_matrix(BW, BH), BW, BH) < 0.1
    with pytest.raises(ParameterError, match=r"^exclude: expected a bool mask of the frame"):
        register_pair(pr, pc, cfg, exclude=np.zeros((600, 800), bool))


def test_working_size():
    from dmpano.motion.pair import working_size

    assert working_size(6000, 4000, 1280) == (1280, 853)
    assert working_size(4000, 6000, 1280) == (853, 1280)
    assert working_size(1280, 720, 1280) == (1280, 720)
    assert working_size(3072, 2048, 0) == (3072, 2048)
    # the motion stage's: by the smallest whole factor (INTER_AREA's fast path)
    assert working_size(1600, 900, 1280, whole=True) == (800, 450)
    assert working_size(3840, 2160, 1280, whole=True) == (1280, 720)
    assert working_size(6000, 4000, 1280, whole=True) == (1200, 800)
    assert working_size(1280, 720, 1280, whole=True) == (1280, 720)


def test_a_motion_json_with_skipped_frames_is_scored_over_its_spans():
    """The frame stride leaves frames out of motion.json; a registered frame's ``to_prev``
    then spans them, and the truth it is scored against must too."""
    from dmpano.motion.score import score_motion_json

    rng = np.random.default_rng(2)
    true = np.array([np.eye(3)] + [Similarity(*rng.uniform(2, 4, 2)).matrix() for _ in range(5)])
    kept = [0, 1, 3, 4]  # frame 2 skipped: frame 3's motion is true[2] @ true[3]
    spans = [np.eye(3), true[1], true[2] @ true[3], true[4]]
    doc = {
        "frames": [
            {"index": i, "to_prev": m.tolist(), "status": "first" if i == 0 else "ok"}
            for i, m in zip(kept, spans, strict=True)
        ]
    }
    assert score_motion_json(doc, true, W, H).max < 1e-9
    doc["frames"][2]["to_prev"] = true[3].tolist()  # the last step only: off by true[2]
    assert score_motion_json(doc, true, W, H).errors[1] > 1.0


def test_a_centre_band_without_x_gradient_is_widened():
    """The direct refinement's band on a frame whose centre holds only a horizontal line
    on a smooth gradient (test-sphere's: it says nothing of the pan) is widened
    ``direct_wide_factor`` times; on a textured frame it keeps its width."""
    from dmpano.motion.pair import prepare
    from dmpano.motion.refine import x_energy

    rng = np.random.default_rng(5)
    h, w = 288, 384
    ramp = np.tile(np.linspace(60.0, 140.0, w), (h, 1)) + rng.normal(0.0, 2.0, (h, w))
    ramp[140:142] = 250.0  # the grid line
    smooth = np.clip(ramp, 0, 255).astype(np.uint8)
    textured = cv2.GaussianBlur(rng.integers(0, 256, (h, w)).astype(np.uint8), (0, 0), 1.5)
    cfg = MotionConfig()
    narrow = cfg.direct_band_frac * w
    for image, factor in ((smooth, cfg.direct_wide_factor), (textured, 1.0)):
        band = prepare(image, cfg).band(cfg.direct_level, cfg)
        assert abs((band.x1 - band.x0) - factor * narrow) <= 2, (band.x1 - band.x0, factor)
    plain = replace(cfg, direct_min_x_energy=0.0)
    off = prepare(smooth, plain).band(cfg.direct_level, plain)
    assert x_energy(off) < cfg.direct_min_x_energy and off.x1 - off.x0 <= narrow + 2
