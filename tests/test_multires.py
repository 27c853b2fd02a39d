"""Multi-resolution (§5): zoom segments, re-zooming, levels and their rectangles, scored
against synthetic sweeps whose zooms are known exactly (``truth.json``)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from dmpano.bundle import Bundle, BundleWriter, validate_manifest
from dmpano.bundle.writer import check_referenced_files
from dmpano.errors import BundleError, ParameterError
from dmpano.geometry import Similarity, apply_homography
from dmpano.io import open_frames
from dmpano.mosaic.score import score_panorama
from dmpano.motion import MotionConfig
from dmpano.motion.sequence import estimate_motion
from dmpano.multires import MultiresConfig
from dmpano.multires.view import PanoramaFrame, render_view
from dmpano.multires.zoom import _outline, choose_levels, find_zoom_spans, in_panorama
from dmpano.pipeline import BuildConfig, _horizon_row, run_pipeline, write_result
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
from dmpano.synth.camera import relative_homography
from dmpano.synth.cylinder import true_cylinder_coords
from dmpano.synth.truth import load_truth

SMALL = dict(width=192, height=144, focal_px=192.0, seed=1)
CASES = {
    "nozoom": (),
    "zoom2.5": ((0.5, 2.5),),
    "two-zooms": ((0.3, 1.6), (0.7, 2.2)),
    "zoom-out": ((0.5, 0.6),),
    "at-the-seam": ((0.92, 2.0),),  # where the turn closes: the rectangles cross the seam
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    sweeps, out = {}, {}

    def get(name, config=None, small=SMALL):
        config = config or BuildConfig()
        where = (name, tuple(sorted(small.items())))
        if where not in sweeps:
            d = tmp_path_factory.mktemp("zoom") / name
            write_sweep(bundled_panorama(), d, SweepConfig(**small, zoom_segments=CASES[name]))
            sweeps[where] = d
        d = sweeps[where]
        if (where, config) not in out:
            res = run_pipeline(open_frames(d / "frames"), config)
            out[(where, config)] = (d, load_truth(d), res)
        return out[(where, config)]

    return get


# ---- segments -------------------------------------------------------------------------


def _zoom_motions(scales, pan=6.0, w=192, h=144, noise=0.0, seed=0):
    """Pixel motions of a pan (``pan`` px a frame) that stops while the frames' scales
    follow ``scales`` (per frame, relative to frame 0)."""
    rng = np.random.default_rng(seed)
    to_prev = [np.eye(3)]
    for t in range(1, len(scales)):
        s = scales[t] / scales[t - 1] * math.exp(noise * rng.standard_normal())
        tu = pan if scales[t] == scales[t - 1] == 1.0 else 0.0
        to_prev.append(Similarity(tu=tu, s=s).pixel_matrix(w, h))
    return np.array(to_prev), np.ones(len(scales), bool)


def _ramp(peak, n=10, hold=10):
    r = [math.exp(math.log(peak) * 0.5 * (1 - math.cos(math.pi * j / n))) for j in range(n + 1)]
    return r[1:] + [peak] * (hold - 1) + r[-2::-1]


def test_no_segment_without_zoom():
    """A pan with 0.1 % scale noise a frame (about the engine's) has no zoom."""
    to_prev, ok = _zoom_motions([1.0] * 200, noise=0.001)
    assert find_zoom_spans(to_prev, ok, 192, 144) == []


def test_segments_of_a_zoom_in_and_out():
    scales = [1.0] * 40 + _ramp(2.0) + [1.0] * 40 + _ramp(1.3, n=6, hold=3) + [1.0] * 30
    to_prev, ok = _zoom_motions(scales, noise=0.001)
    spans = find_zoom_spans(to_prev, ok, 192, 144)
    assert [(sp.first, sp.last) for sp in spans] == [(39, 68), (108, 122)]
    assert abs(spans[0].zoom / 2.0 - 1) < 0.02 and abs(spans[1].zoom / 1.3 - 1) < 0.02
    keep = in_panorama(spans, len(scales), MultiresConfig())
    assert keep[39] and keep[68] and not keep[41:67].any()
    assert keep[69:109].all() and not keep[110:121].any()


def test_a_zoom_that_never_returns_holds_to_the_end():
    """A zoom-out at the end of the video (DAVIS soapbox) is one segment up to the last
    frame; its widest frame is the last, and the levels run back to the zoomed start."""
    n = 60
    scales = [1.0] * 20 + [1.5 ** (-j / n) for j in range(1, n + 1)] + [1 / 1.5] * 10
    to_prev, ok = _zoom_motions(scales)
    (sp,) = find_zoom_spans(to_prev, ok, 192, 144)
    assert (sp.first, sp.last) == (19, len(scales) - 1)
    assert sp.widest > 70 and sp.peak == 19
    levels = choose_levels(sp, MultiresConfig())
    assert levels[0] == sp.widest and levels[-1] == 19 and len(levels) == 2


def test_the_longer_pan_sets_the_base_scale():
    """A zoom-out after 10 frames, then a long pan (DAVIS dance-twirl): the base scale is
    the long pan's, and the frames before the zoom hold the zoom (level 1, 1.3x)."""
    scales = [1.0] * 10 + [1.3 ** (-j / 10) for j in range(1, 11)] + [1 / 1.3] * 60
    to_prev, ok = _zoom_motions([s * 1.3 for s in scales])
    (sp,) = find_zoom_spans(to_prev, ok, 192, 144)
    assert (sp.first, sp.last, sp.base) == (0, 19, 19)
    assert sp.scale(0) == pytest.approx(1.3, rel=1e-3) and sp.widest == 19
    assert choose_levels(sp, MultiresConfig()) == [19, 9]  # the peak frame nearest the zoom
    keep = in_panorama([sp], len(scales), MultiresConfig())
    assert not keep[:18].any() and keep[19:].all()


def test_degenerate_inputs():
    to_prev, ok = _zoom_motions([1.0, 1.2])
    assert find_zoom_spans(to_prev, ok, 192, 144) == []
    to_prev, ok = _zoom_motions([1.0] * 20 + _ramp(2.0) + [1.0] * 20)
    assert find_zoom_spans(to_prev, np.zeros(len(ok), bool), 192, 144) == []


def test_small_zooms_are_not_segments():
    scales = [1.0] * 40 + _ramp(1.1, n=5, hold=2) + [1.0] * 40
    to_prev, ok = _zoom_motions(scales)
    assert find_zoom_spans(to_prev, ok, 192, 144) == []
    assert len(find_zoom_spans(to_prev, ok, 192, 144, MultiresConfig(min_zoom=1.05))) == 1


def test_a_scale_that_drifts_over_a_long_pan_is_no_zoom():
    """Pairs of frames of few textured blocks (test-sphere: grid lines on smooth gradients)
    drift in scale: x1.22 over 53 pairs in which the camera turned 2.2 frame widths, which
    the frames themselves did not show. A zoom's frames follow it (the synthetic zooms'
    ramps: under 0.1 frame widths): the same scale over a pan of 0.3 widths is a zoom."""
    w, h = 192, 144
    for pan, zooms in ((8.0, False), (1.0, True)):  # px a pair: 2.2 and 0.28 widths
        to_prev = [np.eye(3)]
        for t in range(1, 160):
            s = 1.0038 if 40 <= t < 93 else 1.0
            to_prev.append(Similarity(tu=pan, s=s).pixel_matrix(w, h))
        spans = find_zoom_spans(np.array(to_prev), np.ones(160, bool), w, h)
        assert bool(spans) == zooms, (pan, spans)
        if zooms:
            assert spans[0].zoom == pytest.approx(1.0038**53, rel=0.02)


def test_config_is_validated():
    with pytest.raises(ParameterError, match="level_ratio"):
        MultiresConfig(level_ratio=1.0)


# ---- re-zooming (Fig. 8) ----------------------------------------------------------------


def test_rezooming_registers_scale_steps_up_to_1_15(built):
    """The ramp of a 2.5x zoom has steps of 1.09-1.14 a frame: the full search alone finds
    no motion there (the blocks' scales differ too much); with re-zooming every step is
    right to 0.3 %."""
    d, truth, _ = built("zoom2.5")
    (seg,) = truth.zoom_segments
    # from two pan frames before the zoom, as in the video
    a = seg.first - 2
    frames = list(open_frames(d / "frames", start=a, stop=seg.last + 1))
    steps = truth.focal[a + 1 : seg.last + 1] / truth.focal[a : seg.last]
    for rezoom in (True, False):
        # the control has the wide-baseline start off too: its features also register a
        # zoom step the blocks miss; every frame registered (no stride: the steps are the
        # truth's frame to frame)
        cfg = MotionConfig(rezoom=rezoom, wide_init=rezoom, stride_frac=0.0)
        ms = list(estimate_motion(frames, cfg))
        est = np.array([m.result.theta.s for m in ms[1:]])
        ok = np.array([m.result.ok for m in ms[1:]])
        err = np.abs(est / steps - 1)
        big = steps > 1.08
        assert big.sum() >= 6
        if rezoom:
            assert ok.all() and err.max() < 0.003, err.max()
        else:
            assert (~ok[big] | (err[big] > 0.01)).sum() >= 3


def test_rezooming_leaves_a_pan_alone(built):
    """Without zoom no pair takes the re-zooming path."""
    d, _, _ = built("nozoom")
    ms = list(estimate_motion(open_frames(d / "frames", stop=40)))
    assert all(m.result.ok for m in ms[1:])
    assert not any("rezoom" in m.result.diagnostics for m in ms)


# ---- the pipeline -----------------------------------------------------------------------


@pytest.mark.parametrize("name", ["nozoom", "zoom2.5", "two-zooms", "zoom-out"])
def test_every_segment_is_found(built, name):
    _, truth, res = built(name)
    # the result's arrays are over the registered frames (the frame stride may skip some
    # of a slow pan): spans and flags are read by input frame number
    index = np.array([m.index for m in res.motions])
    found = [(index[s.span.first], index[s.span.last]) for s in res.zoom_spots]
    true = [(z.first, z.last) for z in truth.zoom_segments]
    assert len(found) == len(true), (found, true)
    for (a, b), (ta, tb) in zip(found, true, strict=True):
        assert abs(a - ta) <= 1 and abs(b - tb) <= 1, (found, true)
    for z in truth.zoom_segments:  # every frame of a zoom is registered
        assert set(range(z.first, z.last + 1)) <= set(index.tolist())
    keep = np.zeros(truth.n_frames, bool)
    keep[index[res.in_panorama]] = True
    for z in truth.zoom_segments:  # zoomed frames stay out of the panorama
        assert not keep[z.first + 2 : z.last - 1].any()
    # every other registered frame is in, up to the closing one (the frames after it go
    # round again)
    closure = res.geometry.closure
    end = len(keep) if closure is None else index[closure.frame] + 1
    assert not keep[end:].any()
    zoomed = sum(z.last - z.first for z in truth.zoom_segments)
    assert keep[:end].sum() >= (index < end).sum() - zoomed


@pytest.mark.parametrize("name", ["zoom2.5", "two-zooms"])
def test_level_scales(built, name):
    """Levels from base scale to the peak, about 1.5x apart, each within 0.5 % of the truth."""
    _, truth, res = built(name)
    for spot, z in zip(res.zoom_spots, truth.zoom_segments, strict=True):
        scales = []
        for lv in spot.levels:
            true = truth.focal[lv.pos] / truth.focal[z.first]
            assert abs(lv.scale / true - 1) < 0.005, (lv.pos, lv.scale, true)
            scales.append(true)
        assert scales[0] == pytest.approx(1.0)
        assert scales[-1] == pytest.approx(z.peak_scale, rel=0.005)
        ratios = np.array(scales[1:]) / np.array(scales[:-1])
        assert np.all(ratios[:-1] > 1.4) and np.all(ratios[:-1] < 1.6), scales
        assert np.all(ratios > 1.04), scales
        assert len(spot.levels) == 2 + math.floor(math.log(z.peak_scale / 1.05) / math.log(1.5))


def test_a_level_the_images_do_not_show_is_no_zoom(built):
    """The levels are confirmed by the images: left unmeasured, the synthetic zoom's levels
    are confirmed by their ORB matches alone; the same spot whose level 1 is a frame that
    shows another place (what a walk forward or a mover pulling the pairs gives: a scale
    the frames do not show) is dropped, with one line naming the frames; a deeper level
    that fails keeps the levels before it."""
    import copy

    from dmpano.multires.zoom import confirm_levels

    d, _, res = built("zoom2.5")
    (spot,) = res.zoom_spots
    assert len(spot.levels) >= 3
    index = [m.index for m in res.motions]
    images = {
        lv.pos: cv2.imread(str(d / "frames" / f"{index[lv.pos]:05d}.png")) for lv in spot.levels
    }
    alone = copy.deepcopy([spot])
    for lv in alone[0].levels:
        lv.measured = False
    assert confirm_levels(alone, images, MotionConfig(), index) == []
    assert [lv.pos for lv in alone[0].levels] == [lv.pos for lv in spot.levels]

    elsewhere = cv2.imread(str(d / "frames" / f"{index[5]:05d}.png"))  # the pan's start
    for k, want in ((1, 0), (2, 2)):
        spots = copy.deepcopy([spot])
        for lv in spots[0].levels:
            lv.measured = False
        moved = dict(images)
        moved[spots[0].levels[k].pos] = elsewhere
        said = confirm_levels(spots, moved, MotionConfig(), index)
        assert len(said) == 1 and f"to frame {index[spot.levels[k].pos]}," in said[0], said
        assert len(spots) == (1 if want else 0)
        if want:
            assert [lv.pos for lv in spots[0].levels] == [lv.pos for lv in spot.levels[:want]]


def test_zoom_out_levels(built):
    """A zoom out to 0.6x and back: level 0 is the widest frame (0.6x the panorama's
    scale), then 0.9x, then the base frame itself, each within 0.5 % of the truth."""
    _, truth, res = built("zoom-out")
    (spot,) = res.zoom_spots
    (z,) = truth.zoom_segments
    true = [truth.focal[lv.pos] / truth.focal[z.first] for lv in spot.levels]
    got = [lv.scale for lv in spot.levels]
    assert np.allclose(got, true, rtol=0.005), (got, true)
    assert true[0] == pytest.approx(0.6) and true[-1] == pytest.approx(1.0)
    assert z.hold[0] <= spot.levels[0].pos <= z.hold[1]
    assert len(spot.levels) == 3 and true[1] == pytest.approx(0.9, abs=0.03)


def _true_rect(pts):
    return np.array([*pts.min(axis=0), *pts.max(axis=0)])


@pytest.mark.parametrize("name", ["zoom2.5", "two-zooms", "zoom-out", "at-the-seam"])
def test_level_rectangles(built, name):
    """Each level's rectangle in the previous level's image, and in the panorama, within
    2 px of the true camera's (the panorama's placed through the segment's base frame:
    the panorama is the true cylinder up to an offset, measured at that frame)."""
    _, truth, res = built(name)
    w, h = truth.width, truth.height
    outline = _outline(w, h)
    pano_w = res.geometry.panorama_size[0]
    for spot in res.zoom_spots:
        base = spot.span.base
        ours = res.geometry.frame_to_panorama(base, outline)
        true = true_cylinder_coords(truth, base, outline, wrap=False)
        shift = true - ours
        shift[:, 0] = np.mod(shift[:, 0] + pano_w / 2, pano_w) - pano_w / 2
        offset = shift.mean(axis=0)
        for k, lv in enumerate(spot.levels):
            t = lv.pos
            tr = _true_rect(true_cylinder_coords(truth, t, outline, wrap=False))
            tr = tr - np.tile(offset, 2)
            got = np.array(lv.rect_in_panorama)
            dx = np.round((tr[0] - got[0]) / pano_w) * pano_w
            err = np.abs(got + np.array([dx, 0, dx, 0]) - tr).max()
            assert err < 2.0, (name, k, got, tr)
            if k == 0:
                assert lv.rect_in_parent == lv.rect_in_panorama
                continue
            p = spot.levels[k - 1].pos
            hom = relative_homography(truth.K[t], truth.R[t], truth.K[p], truth.R[p])
            ph = np.column_stack([outline, np.ones(len(outline))]) @ hom.T
            tp = _true_rect(ph[:, :2] / ph[:, 2:])
            assert np.abs(np.array(lv.rect_in_parent) - tp).max() < 2.0, (k, lv, tp)


def test_background_is_not_distorted_by_zooming(built, tmp_path):
    """The panorama of a sweep with a 2.5x zoom scores within 1 dB of the same sweep with
    its zoomed frames cut out (the pan stops during the zoom: what is left is that sweep
    without zoom, along the same camera path) against the true cylinder; the focal length
    and the geometry agree too."""
    d, truth, zoomed = built("zoom2.5")
    (z,) = truth.zoom_segments
    cut = tmp_path / "cut"
    cut.mkdir()
    for i, f in enumerate(sorted((d / "frames").glob("*.png"))):
        if not z.first < i < z.last:
            (cut / f.name).symlink_to(f)
    plain = run_pipeline(open_frames(cut))
    assert plain.zoom_spots == []
    cyl = cv2.imread(str(d / "cylinder.png"))
    ref = score_panorama(plain.panorama, cyl)
    ours = score_panorama(zoomed.panorama, cyl)
    print(f"zoom frames cut: {ref.summary()}\nzoom 2.5: {ours.summary()}")
    assert ours.psnr_db >= ref.psnr_db - 1.0
    assert abs(ours.scale - 1) < 0.005 and ours.spread <= 2.0
    assert abs(zoomed.geometry.focal / plain.geometry.focal - 1) < 0.002


def test_bundle_zoom_spots(built, tmp_path):
    """zoom/<spot>/level_<k>.jpg at full resolution and the manifest's zoom_spots in the
    agreed format; the frames of the zoom are marked out of the panorama."""
    _, truth, res = built("zoom2.5")
    out = tmp_path / "bundle"
    with BundleWriter(out) as writer:
        write_result(writer, res)
    b = Bundle.open(out)
    (spot,) = b.manifest["zoom_spots"]
    z = truth.zoom_segments[0]
    assert (spot["id"], spot["first"], spot["last"]) == (1, z.first, z.last)
    assert spot["panorama_rect"] == spot["levels"][0]["rect_in_panorama"]
    for k, lv in enumerate(spot["levels"]):
        assert lv["image"] == f"zoom/1/level_{k}.jpg"
        img = cv2.imread(str(out / lv["image"]))
        assert img.shape == (lv["height"], lv["width"], 3) == (truth.height, truth.width, 3)
        src = cv2.imread(str(truth.frame_path(lv["frame"])))
        other = cv2.imread(str(truth.frame_path(lv["frame"] + 2)))
        mad = np.abs(img.astype(float) - src).mean()
        assert mad < 4.0 and mad < np.abs(img.astype(float) - other).mean()  # that frame
        assert set(lv) == {
            "frame",
            "scale",
            "image",
            "width",
            "height",
            "rect_in_parent",
            "rect_in_panorama",
            "view",
        }
        view = cv2.imread(str(out / lv["view"]["image"]), cv2.IMREAD_UNCHANGED)
        assert view.shape == (lv["view"]["height"], lv["view"]["width"], 4)
    frames = b.manifest["frames"]
    assert not frames[z.first + 5]["in_panorama"] and frames[z.first]["in_panorama"]
    # a zoomed frame maps into the panorama as its camera at base scale, magnified: the
    # peak level's own placement agrees with its rectangle (found through the levels)
    peak = spot["levels"][-1]
    assert frames[peak["frame"]]["zoom_scale"] == pytest.approx(peak["scale"], rel=0.005)
    xy = b.frame_to_panorama(peak["frame"], _outline(truth.width, truth.height))
    box = np.array([*xy.min(axis=0), *xy.max(axis=0)])
    assert np.abs(box - peak["rect_in_panorama"]).max() < 1.5, (box, peak["rect_in_panorama"])
    back = b.panorama_to_frame(peak["frame"], xy)
    assert np.abs(back - _outline(truth.width, truth.height)).max() < 1e-6
    # the manifest's rules: a level outside its segment, a rectangle of 3 numbers
    for path, value, words in (
        (("levels", 1, "frame"), z.last + 1, "$.zoom_spots[0].levels[1].frame"),
        (("levels", 0, "rect_in_parent"), [0, 0, 1], "$.zoom_spots[0].levels[0].rect_in_parent"),
    ):
        bad = json.loads((out / "manifest.json").read_text())
        spot_doc = bad["zoom_spots"][0]
        spot_doc[path[0]][path[1]][path[2]] = value
        with pytest.raises(BundleError, match=re.escape(words)):
            validate_manifest(bad)
    # a level image that goes missing is named
    doc = json.loads((out / "manifest.json").read_text())
    (out / "zoom/1/level_1.jpg").unlink()
    msg = check_referenced_files(out, doc)
    assert msg is not None and "zoom_spots[0].levels[1].image" in msg and "level_1.jpg" in msg


def _view_against_truth(truth, res, bundle: Path, spot, spot_doc, k: int):
    """Level ``k``'s view next to the true cylinder seen in the same directions: the shift
    between them (view pixels, by phase correlation of the view blurred to the cylinder's
    resolution), their correlation, and the two images."""
    p = json.loads((bundle / "manifest.json").read_text())["panorama"]
    assert p["wraps"]
    cyl = cv2.imread(str(truth.frame_path(0).parent.parent / "cylinder.png"))
    w_true = cyl.shape[1]
    # our panorama is the true cylinder up to an offset, measured at the segment's base
    outline = _outline(truth.width, truth.height)
    base = spot.span.base
    shift = true_cylinder_coords(truth, base, outline, wrap=False)
    shift -= res.geometry.frame_to_panorama(base, outline)
    shift[:, 0] = np.mod(shift[:, 0] + w_true / 2, w_true) - w_true / 2
    offset = shift.mean(axis=0)
    lv = spot_doc["levels"][k]
    v = lv["view"]
    img = cv2.imread(str(bundle / v["image"]), cv2.IMREAD_UNCHANGED)
    h, w = img.shape[:2]
    # the directions of the view's pixels, as docs/bundle.md gives them (written out here,
    # not taken from the code under test): tangent point c, east e, down n = c x e
    yaw, pitch = math.radians(v["yaw_deg"]), math.radians(v["pitch_deg"])
    c = np.array(
        [math.cos(pitch) * math.sin(yaw), -math.sin(pitch), math.cos(pitch) * math.cos(yaw)]
    )
    e = np.array([math.cos(yaw), 0.0, -math.sin(yaw)])
    n = np.cross(c, e)
    a, b = v["half_extent"]
    jj, ii = np.mgrid[0:h, 0:w]
    u = 2 * a * (ii.ravel() + 0.5) / w - a
    t = 2 * b * (jj.ravel() + 0.5) / h - b
    d = c + u[:, None] * e + t[:, None] * n
    # ... and the panorama pixel in that direction: yaw 2 pi (x + 0.5) / W, as the tiles
    x = np.arctan2(d[:, 0], d[:, 2]) * p["width"] / (2 * np.pi) - 0.5
    y = p["horizon_row"] + p["focal_px"] * d[:, 1] / np.hypot(d[:, 0], d[:, 2])
    xy = np.column_stack([x, y]) + offset
    xy[:, 0] = np.mod(xy[:, 0] + 0.5, w_true) - 0.5
    maps = [xy[:, i].reshape(h, w).astype(np.float32) for i in (0, 1)]
    ref = cv2.remap(cyl, *maps, cv2.INTER_LINEAR)
    ours = cv2.GaussianBlur(img[..., :3], (0, 0), max(0.5, 0.5 * lv["scale"]))
    solid = cv2.erode((img[..., 3] > 250).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    g1, g2 = (cv2.cvtColor(x, cv2.COLOR_BGR2GRAY).astype(np.float32) for x in (ours, ref))
    g1, g2 = (np.where(solid, g, g[solid].mean()).astype(np.float32) for g in (g1, g2))
    (dx, dy), _ = cv2.phaseCorrelate(g2, g1, cv2.createHanningWindow((w, h), cv2.CV_32F))
    return (dx, dy), np.corrcoef(g1[solid], g2[solid])[0, 1], img, ref


@pytest.mark.parametrize("name", ["zoom2.5", "two-zooms", "at-the-seam"])
def test_level_views_sit_on_the_true_cylinder(built, tmp_path, name):
    """Every level's view, laid in the directions its manifest entry gives (the viewer's
    formulas), shows the true cylinder there within 1 pixel at the level's scale; its
    alpha is 1 inside the frame and falls to 0 at its edge."""
    _, truth, res = built(name)
    out = tmp_path / "bundle"
    with BundleWriter(out) as writer:
        write_result(writer, res)
    doc = Bundle.open(out).manifest["zoom_spots"]
    assert len(doc) == len(truth.zoom_segments)
    for spot, spot_doc in zip(res.zoom_spots, doc, strict=True):
        for k in range(len(spot.levels)):
            (dx, dy), ncc, img, _ = _view_against_truth(truth, res, out, spot, spot_doc, k)
            assert math.hypot(dx, dy) <= 1.0 and ncc > 0.95, (name, spot.id, k, dx, dy, ncc)
            alpha = img[..., 3]
            h, w = alpha.shape
            assert alpha[h // 2, w // 2] == 255 and alpha[0, 0] == 0
            # feathered: a ramp of intermediate values at the edge, not a hard step
            ramp = ((alpha > 20) & (alpha < 235)).sum() / (alpha > 20).sum()
            assert 0.05 < ramp < 0.5, ramp


@pytest.mark.parametrize("wraps", [True, False])
def test_panorama_directions_round_trip(wraps):
    """Panorama pixels -> directions -> pixels, across a 360° seam and over a partial span
    of more than half a turn (where a plain atan2 would jump)."""
    frame = PanoramaFrame(1200, 200, 1200 / (2 * math.pi) if wraps else 250.0, 90.0, wraps)
    xs = np.linspace(-0.4, 1199.4, 57) if wraps else np.linspace(-0.4, 250 * 4.5, 57)
    xy = np.column_stack([xs, np.linspace(3, 190, 57)])
    back = frame.pixels(frame.dirs(xy))
    assert np.abs(back - xy).max() < 1e-9
    # column x looks at yaw 2 pi (x + 0.5) / W, as the viewer's tiles do
    d = frame.dirs(np.array([[-0.5, 90.0]]))[0]
    assert np.allclose(d, [0, 0, 1])


def test_a_level_darker_than_the_panorama_is_brought_to_its_colours(built):
    """A zoom level whose exposure differs from the panorama's is scaled to it (the view's
    gain), so that no brightness step shows at its edge."""
    _, _, res = built("zoom2.5")
    geo = res.geometry
    (spot,) = res.zoom_spots
    lv = spot.levels[-1]
    frame = PanoramaFrame(
        res.panorama.shape[1], res.panorama.shape[0], geo.focal, _horizon_row(geo), geo.wraps
    )
    root = spot.levels[0].pos
    chain = np.eye(3)
    for level in spot.levels:
        chain = chain @ level.to_parent

    def place(xy):
        return geo.frame_to_panorama(root, apply_homography(chain, xy))

    img = res.zoom_images[lv.pos]
    plain = render_view(img, place, frame, lv.scale * geo.focal, res.panorama)
    dark = (img.astype(np.float32) * 0.7).astype(np.uint8)
    fixed = render_view(dark, place, frame, lv.scale * geo.focal, res.panorama)
    assert np.allclose(plain.gain, 1.0, atol=0.03)
    assert np.allclose(np.array(fixed.gain) * 0.7, plain.gain, rtol=0.03)
    solid = plain.image[..., 3] == 255
    a, b = (v.image[..., :3][solid].astype(float).mean() for v in (plain, fixed))
    assert abs(a - b) < 0.02 * a


def test_zoom_spots_can_be_switched_off(built):
    _, _, res = built("zoom2.5", BuildConfig(multires=MultiresConfig(zoom_spots=False)))
    # every frame up to the closing one is in: the zoom's too
    end = len(res.in_panorama) if res.geometry.closure is None else res.geometry.closure.frame + 1
    assert res.zoom_spots == [] and res.in_panorama[:end].all()


@pytest.mark.slow
def test_full_size_zoom_sweep(built):
    """384 x 288, f = 384, a 2.5x zoom: segment, scales and the background as above."""
    full = dict(width=384, height=288, focal_px=384.0, seed=2)
    _, truth, res = built("zoom2.5", BuildConfig(), full)
    (spot,) = res.zoom_spots
    (z,) = truth.zoom_segments
    assert abs(spot.span.first - z.first) <= 1 and abs(spot.span.last - z.last) <= 1
    for lv in spot.levels:
        true = truth.focal[lv.pos] / truth.focal[z.first]
        assert abs(lv.scale / true - 1) < 0.005
    assert len(spot.levels) == 4
