"""Multi-resolution (§5) on real zooms: DAVIS ``dance-twirl`` (a quick zoom-out of about
1.3x over frames 10-20) and ``soapbox`` (a pan with a gradual zoom-out over frames 30-99;
reversed, a zoom-in). An independent check (ORB features, RANSAC similarities chained
pair by pair) measures 1.28x for dance-twirl over frames 0-20 and 1.85x for soapbox over
frames 30-95."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from dmpano.io import open_frames
from dmpano.mosaic.accumulate import fill_failed
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.multires import MultiresConfig
from dmpano.multires.zoom import find_zoom_spans, measure_levels, plan_zoom_spots
from dmpano.pipeline import build

from conftest import shared_path

pytestmark = [pytest.mark.shared, pytest.mark.slow]


def _spots(images):
    """The zoom stage on its own: motion, segments, levels measured on the images."""
    h, w = images[0].shape[:2]
    ms = list(estimate_motion(images, MotionConfig(stride_frac=0.0)))  # pos = image
    ok = np.array([m.result.ok for m in ms])
    to_prev = fill_failed(np.array([m.result.to_prev for m in ms]), ok, w, h)
    spans = find_zoom_spans(to_prev, ok, w, h, MultiresConfig())
    spots = plan_zoom_spots(spans, to_prev, w, h)
    wanted = {lv.pos: images[lv.pos] for s in spots for lv in s.levels}
    measure_levels(spots, wanted, MotionConfig())
    return spots


def _ratios(spot):
    s = np.array([lv.scale for lv in spot.levels])
    return s[1:] / s[:-1]


def test_dance_twirl_bundle(tmp_path):
    """The zoom-out is one spot: level 0 the wide frame after it (base scale, where the
    longer pan is), level 1 the frame before it, about 1.3x; their images in the bundle."""
    src = shared_path("davis", "JPEGImages", "dance-twirl")
    b = build(src, tmp_path / "b")
    spot = b.manifest["zoom_spots"][0]
    print(json.dumps(spot, indent=1))
    assert spot["first"] <= 10 and 19 <= spot["last"] <= 22
    lv0, lv1 = spot["levels"][0], spot["levels"][-1]
    assert 19 <= lv0["frame"] <= 22 and lv0["scale"] == pytest.approx(1.0)
    assert lv1["frame"] <= 10 and 1.2 <= lv1["scale"] <= 1.4
    assert len(spot["levels"]) == 2  # 1.3x: no level between
    for lv in spot["levels"]:
        img = cv2.imread(str(tmp_path / "b" / lv["image"]))
        assert img.shape == (480, 854, 3)
    # the narrow frame is the middle of the wide one, shifted by the pan (rightwards)
    x0, y0, x1, y1 = lv1["rect_in_parent"]
    assert (x1 - x0) == pytest.approx(854 / lv1["scale"], rel=0.02)
    assert (y1 - y0) == pytest.approx(480 / lv1["scale"], rel=0.02)
    assert x0 > 100 and 0 < y0 < 120
    frames = b.manifest["frames"]
    assert [f["index"] for f in frames] == list(range(len(frames)))  # every frame listed
    assert not any(f["in_panorama"] for f in frames[:10])
    # the registered ones (the frame stride gives the others interpolated cameras)
    assert all(f["in_panorama"] for f in frames[22:80] if f["status"] != "interpolated")


@pytest.fixture(scope="module")
def soapbox():
    src = shared_path("davis", "JPEGImages", "soapbox")
    return [f.image for f in open_frames(src)]


def test_soapbox_zoom_out(soapbox):
    """The pairs' scale falls to the end as a zoom-out would: level 0 is the widest, last
    frame; the levels climb back towards the segment's start about 1.5x apart. (The
    frames themselves do not show it: see the test after these two.)"""
    spots = _spots(soapbox)
    spot = max(spots, key=lambda s: s.span.zoom)
    print([(lv.pos, round(lv.scale, 3), lv.measured) for lv in spot.levels], spot.span)
    n = len(soapbox)
    assert spot.span.last == n - 1 and 30 <= spot.span.first <= 60
    assert 1.4 <= spot.span.zoom <= 2.6
    assert spot.levels[0].pos >= n - 5 and 30 <= spot.levels[-1].pos <= 60
    r = _ratios(spot)
    assert len(spot.levels) >= 3
    assert np.all(np.abs(r[:-1] / 1.5 - 1) < 0.1) and r[-1] > 1.04, r


def test_soapbox_reversed_is_a_zoom_in(soapbox):
    spots = _spots(soapbox[::-1])
    spot = max(spots, key=lambda s: s.span.zoom)
    print([(lv.pos, round(lv.scale, 3), lv.measured) for lv in spot.levels], spot.span)
    assert spot.span.first == 0 and spot.levels[0].pos <= 5
    assert 1.4 <= spot.span.zoom <= 2.6
    pos = [lv.pos for lv in spot.levels]
    assert pos == sorted(pos)  # a zoom-in: the levels follow the video
    r = _ratios(spot)
    assert np.all(np.abs(r[:-1] / 1.5 - 1) < 0.1) and r[-1] > 1.04, r


def test_a_scale_gathered_over_a_walk_is_no_zoom(caplog):
    """On handheld-runners the camera walks down a path behind two runners: the pairs'
    scale climbs 1.5x over input frames 195-382 while the camera turns more than a frame
    width, which no zoom's frames do. That stretch was a zoom segment whose spot the
    frames refuted, and its frames stayed out of the panorama (half the clip: the path
    and the trees left of the fence); it is no segment now, and they are in."""
    import logging
    from dataclasses import replace

    from dmpano.pipeline import BuildConfig, run_pipeline

    cfg = BuildConfig()
    cfg = replace(cfg, objects=replace(cfg.objects, enabled=False))
    with caplog.at_level(logging.WARNING, logger="dmpano.pipeline"):
        res = run_pipeline(open_frames(shared_path("videos", "handheld-runners.mp4")), cfg)
    assert res.zoom_spots == [] and res.geometry.zoom is None
    assert not [r for r in caplog.records if "no zoom spot" in r.getMessage()]
    index = np.array([m.index for m in res.motions])
    walk = (index >= 195) & (index <= 382)
    assert walk.sum() > 50 and res.in_panorama[walk].all()


@pytest.mark.parametrize(
    "where, frames", [(("davis", "JPEGImages", "soapbox"), (53, 98))], ids=["soapbox"]
)
def test_a_scale_the_frames_do_not_show_is_no_zoom_spot(where, frames, caplog):
    """The pairs' scale climbs 1.5x on soapbox, but the level frames matched against each
    other do not show it, and the build makes no zoom spot there, saying so in one line
    naming the frames; the frames stay out of the panorama. soapbox is described as a zoom-out of
    about 1.5x over frames 30-99 (../shared/data/README.md), and some of it is: ORB on the
    background alone (the cart left out with its DAVIS mask) gives x1.08 from frame 98 to
    90 and x1.06 from 60 to 54. But the camera pans fast while the pairs follow the cart
    (a third of the frame), and from frame 98 to its next level, frame 84, the pairs give
    x1.49 where the two frames' background gives x0.91: a spot with those levels would lay
    frame 84 over the wrong place at the wrong scale. The synthetic zooms
    (tests/test_multires.py) and dance-twirl's zoom-out (above) keep their spots."""
    import logging
    from dataclasses import replace

    from dmpano.pipeline import BuildConfig, run_pipeline

    cfg = BuildConfig()
    cfg = replace(cfg, objects=replace(cfg.objects, enabled=False))
    with caplog.at_level(logging.WARNING, logger="dmpano.pipeline"):
        res = run_pipeline(open_frames(shared_path(*where)), cfg)
    assert res.zoom_spots == []
    said = [r.getMessage() for r in caplog.records if "no zoom spot" in r.getMessage()]
    # the stretch as the pairs' scale gives it: where it starts moves by a few frames with
    # the registration's details (soapbox: 53 or 57), where it ends does not
    first, last = (int(v) for v in said[0].split(":")[0].split()[1].split("-"))
    assert len(said) == 1 and abs(first - frames[0]) <= 8 and last == frames[1], said
    index = np.array([m.index for m in res.motions])
    out = index[~res.in_panorama]
    assert out.min() >= first and out.max() == frames[1]
