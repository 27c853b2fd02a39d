"""Moving objects (§4): the DP snake, detection against the true sprite masks of synthetic
sweeps (with estimated motion), the background without movers, and the bundle's tracks."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from dmpano.dynamic import ObjectsConfig, find_objects
from dmpano.dynamic.score import sweep_scores
from dmpano.dynamic.snake import SnakeParams, contour_energy, minimise, resample_closed
from dmpano.io import open_frames
from dmpano.mosaic.accumulate import estimate_focal
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.motion.result import FrameMotion
from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

SHORT = dict(pan_deg=60, overlap_deg=0, pan_speed_deg=1.8, n_sprites=2, seed=1)

#: the objects stage on a list of frames needs a motion for every one (no frame stride)
EVERY_FRAME = MotionConfig(stride_frac=0.0)


def _star(n: int = 240) -> tuple[np.ndarray, np.ndarray]:
    """A non-convex five-armed star: its polygon and its filled 200x200 image."""
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 60 - 25 * (0.5 - 0.5 * np.cos(5 * th))
    poly = np.column_stack([100 + r * np.cos(th), 100 + r * np.sin(th)])
    img = np.zeros((200, 200), np.uint8)
    cv2.fillPoly(img, [np.round(poly * 16).astype(np.int32)], 255, cv2.LINE_AA, 4)
    return poly, img


def _iou(points: np.ndarray, truth: np.ndarray) -> float:
    m = np.zeros_like(truth)
    cv2.fillPoly(m, [np.round(points * 16).astype(np.int32)], 255, cv2.LINE_8, 4)
    a, b = m > 127, truth > 127
    return float((a & b).sum() / (a | b).sum())


def _edge_energy(img: np.ndarray) -> np.ndarray:
    g = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    mag = np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1))
    return -np.clip(mag / np.percentile(mag, 99.5), 0, 1).astype(np.float32)


def _noisy_star_start():
    """The star, a start outside it (its mask grown by 4 px, 1 px of noise), the snake's
    parameters and the image energy."""
    _, img = _star()
    grown = cv2.dilate(img, np.ones((9, 9), np.uint8)) > 127
    cs, _ = cv2.findContours(grown.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    start = resample_closed(cs[0][:, 0].astype(float), 3.0)
    start += np.random.default_rng(0).normal(0, 1.0, start.shape)
    return img, start, SnakeParams.automatic(start, 3.0), _edge_energy(img)


def test_snake_finds_a_non_convex_outline_from_a_noisy_start():
    img, start, params, emap = _noisy_star_start()
    res = minimise(start, emap, params, max_iter=60)
    assert res.converged and res.iterations < 60
    assert np.all(np.diff(res.energies) <= 1e-9), res.energies  # never increases
    assert res.energies[-1] < res.energies[0]
    assert abs(contour_energy(res.points, emap, params) - res.energies[-1]) < 1e-6
    before, after = _iou(start, img), _iou(res.points, img)
    assert before < 0.8 and after > 0.94, (before, after)
    # the arms' tips and the notches between them are kept (not rounded off)
    r = np.hypot(*(res.points - 100).T)
    assert r.max() > 56 and r.min() < 40, (r.min(), r.max())


def test_snake_that_starts_on_the_outline_stays():
    poly, img = _star()
    start = resample_closed(poly, 3.0)
    params = SnakeParams.automatic(start, 3.0)
    res = minimise(start, _edge_energy(img), params)
    assert res.converged
    assert np.abs(res.points - start).max() <= 2 * params.radius + 1e-9
    assert _iou(res.points, img) > 0.95


def _reference_difference(cur, others):
    """The three-frame difference written plainly: float warps of every neighbour over
    the whole frame; each pixel takes the smaller difference of the first two neighbours
    (in the given order) that cover it."""
    hh, ww = cur.shape[:2]
    firsts, outs = np.full((hh, ww), -1.0), np.full((hh, ww), -1.0)
    for img, h, gain in others:
        warped = cv2.warpPerspective(
            img.astype(np.float32), h, (ww, hh), borderMode=cv2.BORDER_CONSTANT, borderValue=-1e4
        )
        valid = cv2.erode((warped[..., 0] > -1).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        d = np.abs(cur.astype(np.float32) - gain * warped).max(axis=2)
        d = np.where(valid, d, -1.0)
        second = (d >= 0) & (firsts >= 0) & (outs < 0)
        outs[second] = np.minimum(firsts, d)[second]
        firsts = np.where((d >= 0) & (firsts < 0), d, firsts)
    return outs


def test_difference_image_matches_the_plain_definition(texture):
    """Four neighbours shifted and turned (the further two only warped over the bands the
    nearer two leave uncovered, in 16-bit): the same values and coverage as the plain
    float computation."""
    from dmpano.dynamic.detect import difference_image

    cur = np.ascontiguousarray(texture[100:388, 200:584])
    others = []
    for dx, dy, rot, gain in (
        (-9, 2, 0.004, 1.02),
        (8, -3, -0.003, 0.97),
        (-19, 5, 0.0, 1.0),
        (17, -1, 0.006, 1.05),
    ):
        src = np.ascontiguousarray(texture[100 + dy : 388 + dy, 200 + dx : 584 + dx])
        # the neighbour's content seen in cur's pixels, slightly turned about the centre
        c, s_ = np.cos(rot), np.sin(rot)
        turn = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        centre = np.array([[1.0, 0.0, 191.5], [0.0, 1.0, 143.5], [0.0, 0.0, 1.0]])
        h = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])
        h = centre @ turn @ np.linalg.inv(centre) @ h
        img = np.clip(src.astype(np.float32) / gain, 0, 255).astype(np.uint8)
        others.append((img, h, gain))
    got = difference_image(cur, others)
    want = _reference_difference(cur, others)
    nearest = difference_image(cur, others[:2])
    assert (nearest < 0).sum() > 3000  # the frame's edges: uncovered by the nearest two
    assert ((got >= 0) != (want >= 0)).sum() <= 0.001 * got.size
    both = (got >= 0) & (want >= 0)
    err = np.abs(got - want)[both]
    # (a pixel whose coverage by one neighbour differs may take another neighbour's value)
    assert np.mean(err < 0.05) > 0.999 and np.median(err) < 0.01, (err.max(), np.median(err))
    assert (got < 0).sum() < 0.2 * (nearest < 0).sum()  # the further two cover most
    assert np.median(got[got >= 0]) < 8  # aligned: the turn and gain are compensated


def test_a_shift_tolerance_forgives_a_misplaced_line_but_not_a_mover():
    """With ``tolerance_px`` 1, a one-pixel grid line that the motion compensation puts a
    pixel off no longer differs (it differed by its whole contrast), while a block that
    moves 40 px a frame still differs inside, where the neighbours show the ground."""
    from dmpano.dynamic.detect import difference_image

    h, w = 120, 160
    ground = np.tile(np.linspace(80, 120, w, dtype=np.float32), (h, 1))
    frames = []
    for k, line_x in enumerate((130, 131, 130)):  # the middle frame's line a pixel off
        img = ground.copy()
        img[:, line_x] = 240.0
        x0 = 5 + 40 * k
        img[50:80, x0 : x0 + 30] = 10.0  # the mover
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    eye = np.eye(3)
    others = [(frames[0], eye, 1.0), (frames[2], eye, 1.0)]
    for tol, line_differs in ((0, True), (1, False)):
        d = difference_image(frames[1], others, tol)
        line = d[10:40, 129:133].max()
        assert (line > 100) == line_differs, (tol, line)
        # the block (x 45-74 here): ground in both neighbours
        assert d[55:75, 48:72].min() > 60, tol


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    out = {}

    def get(name, **kw):
        if name not in out:
            d = tmp_path_factory.mktemp("dyn") / name
            write_sweep(bundled_panorama(), d, SweepConfig(**kw), video="none")
            out[name] = d
        return out[name]

    return get


def _objects(d, config=None):
    frames = [f.image for f in open_frames(d / "frames")]
    motions = [FrameMotion(m.index, m.result) for m in estimate_motion(frames, EVERY_FRAME)]
    h, w = frames[0].shape[:2]
    to_prev = np.array([m.result.to_prev for m in motions])
    ok = np.array([m.result.ok for m in motions])
    focal = estimate_focal(to_prev, ok, w, h) or float(w)
    res, new = find_objects(frames, motions, focal, config or ObjectsConfig())
    return frames, res, motions, new


def _scores(d, res, n, shape):
    return sweep_scores(d / "masks", lambda t: res.mask(t, 0), n, shape)


def test_detection_matches_the_true_sprite_masks(sweeps):
    """Estimated motion, two walking sprites: pixel F-measure (confusion matrix summed over
    the frames with objects, as CDnet's tools do) and mean IoU."""
    d = sweeps("short", **SHORT)
    frames, res, _, _ = _objects(d)
    f, miou, flagged = _scores(d, res, len(frames), frames[0].shape[:2])
    print(f"F {f:.3f}, mean IoU {miou:.3f}, flagged without objects {100 * flagged:.3f} %")
    assert f >= 0.9 and miou >= 0.8, (f, miou)
    assert flagged <= 0.001
    assert res.reregistered > 0


def test_specks_seed_no_object_and_a_blob_does():
    """Sun glints on water leave specks of residual (a pixel or two, blurred), thousands
    over a region: with the seeds opened they are no object, and a walker-sized blob
    beside them still is, whole. With the opening off the specks group into regions."""
    from dmpano.dynamic.detect import find_regions

    rng = np.random.default_rng(5)
    diff = rng.normal(3.0, 1.0, (288, 384)).astype(np.float32).clip(0)
    # glints: single pixels 6-10 px apart (blurred to about 20 at their peaks)
    gy, gx = np.mgrid[150:280:8, 10:250:8]
    ys = (gy + rng.integers(-1, 2, gy.shape)).ravel()
    xs = (gx + rng.integers(-1, 2, gx.shape)).ravel()
    diff[ys, xs] = 200.0
    diff[40:100, 300:330] += 40.0  # a mover: 30 x 60 px
    got, _ = find_regions(diff, ObjectsConfig())
    assert len(got) == 1
    x0, y0, x1, y1 = got[0].bbox
    assert abs(x0 - 300) <= 3 and abs(x1 - 329) <= 3 and abs(y0 - 40) <= 3 and abs(y1 - 99) <= 3
    off, _ = find_regions(diff, ObjectsConfig(seed_px=0))
    assert len(off) > 1 and any(r.bbox[1] >= 140 for r in off)


def test_the_focal_length_is_found_from_far_off(sweeps):
    """The first focal length can be far off (water and leaves throw the pairs' scale: 166
    px for 384 on a test sweep): the calibration goes on past its range of 0.6-1.6 times
    that while the frames align better, and lands within 5 %."""
    from dmpano.dynamic.stage import calibrate_focal

    d = sweeps("empty", **{**SHORT, "n_sprites": 0})
    frames = [f.image for f in open_frames(d / "frames")][:12]
    motions = [FrameMotion(m.index, m.result) for m in estimate_motion(frames, EVERY_FRAME)]
    for first in (384 / 2.3, 384 * 2.0, 384 * 0.9):
        got = calibrate_focal(frames, motions, first)
        assert abs(got / 384 - 1) < 0.05, (first, got)


def test_sprite_alpha_is_feathered_inside_the_contour():
    """A disc's sprite alpha: 0 outside the mask, 255 two pixels in, a ramp between whose
    sum is the disc's area within about a pixel of perimeter (the edge is not thickened)."""
    from dmpano.dynamic.stage import sprite_alpha

    yy, xx = np.mgrid[0:41, 0:41]
    r = 15.0
    mask = (xx - 20) ** 2 + (yy - 20) ** 2 <= r**2
    alpha = sprite_alpha(mask).astype(float) / 255
    assert (alpha[~mask] == 0).all() and alpha[20, 20] == 1
    ring = mask & (alpha < 1)
    assert ring.any() and (alpha[ring] > 0).all()
    # soft, and inside: the ramp takes off about one pixel of the disc's radius
    area = alpha.sum()
    assert math.pi * (r - 1.5) ** 2 < area < math.pi * r**2


@pytest.mark.slow
def test_large_frames_are_analysed_shrunk_and_answered_at_full_size(sweeps):
    """768x576 (twice the tuned size): analysed at 384x288, masks back at full size."""
    d = sweeps("large", **SHORT, width=768, height=576, focal_px=768.0)
    frames, res, _, _ = _objects(d)
    assert (res.width, res.height) == (768, 576)
    f, miou, flagged = _scores(d, res, len(frames), frames[0].shape[:2])
    print(f"768x576: F {f:.3f}, mean IoU {miou:.3f}, flagged {100 * flagged:.3f} %")
    assert f >= 0.9 and miou >= 0.8, (f, miou)
    assert flagged <= 0.001
    obj = max((o for objs in res.frames.values() for o in objs), key=lambda o: o.region.area)
    sprite = cv2.imdecode(np.frombuffer(obj.sprite_png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert sprite.shape[:2] == obj.region.mask.shape  # cut from the full-size frame
    # cut along the contour with a feathered edge: opaque inside, a ramp at the contour
    alpha = sprite[..., 3]
    mask = obj.region.mask
    assert (alpha[~mask] == 0).all()

    # (outside the box is outside the contour: erode with a zero border)
    def eroded(k):
        m = cv2.erode(np.pad(mask.astype(np.uint8), k), np.ones((2 * k + 1, 2 * k + 1), np.uint8))
        return m[k:-k, k:-k] > 0

    assert (alpha[eroded(3)] == 255).all()
    edge = mask & ~eroded(1)
    assert 0 < np.median(alpha[edge]) < 255
    x0, y0, x1, y1 = obj.region.bbox  # the contour lies on the full-size region
    assert x0 - 2 <= obj.contour[:, 0].min() and obj.contour[:, 0].max() <= x1 + 2
    assert y0 - 2 <= obj.contour[:, 1].min() and obj.contour[:, 1].max() <= y1 + 2


def test_no_movers_no_objects(sweeps):
    d = sweeps("empty", **{**SHORT, "n_sprites": 0})
    frames, res, motions, new = _objects(d)
    _, _, flagged = _scores(d, res, len(frames), frames[0].shape[:2])
    assert flagged <= 0.001, flagged
    # (almost) nothing to exclude: the motions are the motion stage's own, except after
    # a frame with a (false) object
    assert res.count <= 2, res.count
    for t, (a, b) in enumerate(zip(motions, new, strict=True)):
        assert a.result is b.result or t - 1 in res.frames


def test_exclusion_mask_keeps_the_default_motion_and_ignores_pixels(sweeps):
    from dmpano.motion.pair import prepare, refine_motion, register_pair

    d = sweeps("short", **SHORT)
    frames = [f.image for f in open_frames(d / "frames", stop=3)]
    a, b = prepare(frames[0]), prepare(frames[1])
    base = register_pair(a, b)
    none = np.zeros(frames[0].shape[:2], bool)
    same = register_pair(a, b, exclude=none)
    assert np.allclose(base.to_prev, same.to_prev)
    m0, _ = refine_motion(a, b, base.to_prev)
    m1, _ = refine_motion(a, b, base.to_prev, exclude=none)
    assert np.allclose(m0, m1)
    everything = np.ones_like(none)
    m2, _ = refine_motion(a, b, base.to_prev, exclude=everything)
    assert np.allclose(m2, base.to_prev)  # no pixel may pull: the motion stays


@pytest.mark.slow
def test_build_bundle_tracks_and_background(tmp_path):
    """A full turn with slow sprites, through the whole build: the masks match the true
    ones over the whole sweep, the bundle's tracks follow the agreed format, the sprites
    exist, and where the sprites passed the background matches the true cylinder better
    with the object stage than without it."""
    from dmpano.bundle import Bundle, BundleWriter
    from dmpano.pipeline import BuildConfig, run_pipeline, write_result

    d = tmp_path / "sweep"
    write_sweep(
        bundled_panorama(),
        d,
        SweepConfig(pan_speed_deg=2.0, n_sprites=2, seed=1, tilt_deg=1.0, roll_deg=1.0),
    )
    bundles = {}
    for name, cfg in (
        ("on", BuildConfig()),
        ("off", BuildConfig(objects=ObjectsConfig(enabled=False))),
    ):
        res = run_pipeline(open_frames(d / "sweep.mp4"), cfg)
        with BundleWriter(tmp_path / name) as w:
            write_result(w, res)
        bundles[name] = Bundle.open(tmp_path / name)
        if name == "on":
            f, miou, flagged = _scores(d, res.objects, len(res.motions), (288, 384))
            print(f"full sweep: F {f:.3f}, mean IoU {miou:.3f}, flagged {100 * flagged:.3f} %")
            assert f >= 0.9 and miou >= 0.8 and flagged <= 0.001, (f, miou, flagged)
    on, off = bundles["on"], bundles["off"]
    doc = on.manifest["objects"]
    assert doc["dynamic_mosaic"] == "dynamic_mosaic.jpg"
    assert (on.path / "dynamic_mosaic.jpg").is_file()
    assert off.manifest["objects"] == {"tracks": [], "dynamic_mosaic": None}
    tracks = doc["tracks"]
    assert 1 <= len(tracks) <= 6, [len(t["frames"]) for t in tracks]
    # each walker is one track, also the one the camera left at the start and met again
    # 130 frames later (joined by its colours)
    owners = [_true_sprite(d, on, tr) for tr in tracks]
    print("true sprite of each track:", owners)
    assert 0 not in owners and len(set(owners)) == len(owners), owners
    assert [t["id"] for t in tracks] == list(range(1, len(tracks) + 1))
    long = max(tracks, key=lambda t: len(t["frames"]))
    assert len(long["frames"]) >= 20
    for e in long["frames"]:
        sprite = cv2.imread(str(on.path / e["sprite"]), cv2.IMREAD_UNCHANGED)
        assert sprite.shape[2] == 4 and sprite[..., 3].max() == 255
        x0, y0, x1, y1 = e["bbox"]
        assert x0 <= e["sprite_origin"][0] + 1 and y0 <= e["sprite_origin"][1] + 1
        t = on.position(e["index"])
        c = np.array(e["contour"]).mean(axis=0)
        px = on.frame_to_panorama(t, c[None])[0]
        assert np.hypot(*(px - np.array(e["panorama_xy"]))) < 0.3 * (x1 - x0 + y1 - y0)
    # the background where the sprites walked: the panorama pixels their boxes covered
    cyl = cv2.imread(str(d / "cylinder.png"))
    errs = {}
    for name, b in (("on", on), ("off", off)):
        pano = b.panorama_image()
        errs[name] = _sprite_region_error(pano, cyl, tracks)
    print(errs)
    assert errs["on"] < 0.7 * errs["off"], errs


@pytest.mark.slow
def test_a_slow_walker_leaves_no_ghost_in_the_background(tmp_path):
    """A walker 12° wide moving 0.2°/frame, so that most frames that see a place behind it
    see the walker there: where it walked, the background is the true one (what no frame
    saw is inpainted), not the walker. The detection drops it for a few frames at the
    still phase of its gait; those frames keep the neighbours' objects out of the median.
    (Ghost pixels, more than 80 grey levels off the truth, 2.9 % of the walker's region
    when written, 14.5 % with hold_frames=0, 18.2 % without the objects stage; the
    region's mean error 13.5 grey levels against 9.0 elsewhere, 36.3 with hold_frames=0.)"""
    from dmpano.pipeline import run_pipeline

    d = tmp_path / "slow"
    cfg = SweepConfig(n_sprites=1, seed=3, sprite_speed_deg=0.2, tilt_deg=1.0, roll_deg=1.0)
    write_sweep(bundled_panorama(), d, cfg)
    res = run_pipeline(open_frames(d / "sweep.mp4"))
    assert res.objects.tracks
    cyl = cv2.imread(str(d / "cylinder.png"))
    boxes = [o.panorama_bbox for track in res.objects.tracks for o in track]
    diff, region, seen = _against_truth(res.panorama, cyl, boxes)
    there, rest = diff[region & seen], diff[~region & seen]
    ghost = float((there > 80).mean())
    print(f"ghost {100 * ghost:.2f} %, error {there.mean():.1f} there, {rest.mean():.1f} elsewhere")
    assert ghost < 0.05, ghost
    assert there.mean() < 2.0 * rest.mean(), (there.mean(), rest.mean())


def _true_sprite(d, bundle, track) -> int:
    """The synthetic sprite most of a bundle track's pixels belong to (0 = none)."""
    votes = np.zeros(256, np.int64)
    for e in track["frames"]:
        ids = cv2.imread(str(d / "sprite_ids" / f"{e['index']:05d}.png"), cv2.IMREAD_UNCHANGED)
        alpha = cv2.imread(str(bundle.path / e["sprite"]), cv2.IMREAD_UNCHANGED)[..., 3] > 0
        x0, y0 = (int(v) for v in e["sprite_origin"])
        crop = ids[y0 : y0 + alpha.shape[0], x0 : x0 + alpha.shape[1]]
        votes += np.bincount(crop[alpha[: crop.shape[0], : crop.shape[1]]].ravel(), minlength=256)
    votes[0] = 0
    return int(votes.argmax()) if votes.any() else 0


def _against_truth(pano, cyl, boxes):
    """The panorama aligned to the true cylinder by phase correlation (same width scale):
    its largest channel difference to the truth (H, W) float32, the union of ``boxes``
    (panorama ``[x0, y0, x1, y1]``, in the truth's pixels) and where both images have
    content, both (H, W) bool."""
    from dmpano.mosaic.score import score_panorama

    s = score_panorama(pano, cyl)
    tw, th = cyl.shape[1], cyl.shape[0]
    ours = cv2.resize(pano, (tw, round(pano.shape[0] * s.scale)), interpolation=cv2.INTER_AREA)
    dx, dy = s.offset
    wrapped = np.concatenate([ours, ours, ours], axis=1)
    al = cv2.warpAffine(wrapped, np.float32([[1, 0, -dx - tw], [0, 1, -dy]]), (tw, th))
    region = np.zeros((th, tw), bool)
    for box in boxes:
        x0, y0, x1, y1 = (np.array(box) * s.scale).tolist()
        xs = np.arange(int(x0 - dx), int(x1 - dx) + 1) % tw
        region[max(int(y0 - dy), 0) : max(int(y1 - dy) + 1, 0), xs] = True
    seen = (al.max(axis=2) > 0) & (cyl.max(axis=2) > 0)
    diff = np.abs(al.astype(np.float32) - cyl.astype(np.float32)).max(axis=2)
    return diff, region, seen


def _sprite_region_error(pano, cyl, tracks):
    """Mean absolute difference to the true cylinder over the sprites' panorama boxes."""
    boxes = [e["panorama_bbox"] for tr in tracks for e in tr["frames"]]
    diff, region, seen = _against_truth(pano, cyl, boxes)
    return float(diff[region & seen].mean())


def _blob(t: int, x: float, bgr, seed: int):
    """A located FrameObject: a 12x16 textured sprite of colour ``bgr`` at panorama x."""
    from dmpano.dynamic.detect import Region
    from dmpano.dynamic.stage import FrameObject

    rng = np.random.default_rng(seed * 1000 + t)
    img = np.clip(np.array(bgr) + rng.normal(0, 12, (16, 12, 3)), 0, 255).astype(np.uint8)
    _, png = cv2.imencode(".png", np.dstack([img, np.full((16, 12), 255, np.uint8)]))
    # in the middle of its 384x288 frame (an object at the frame's edge in most of its
    # frames is taken for the border's misregistration, link_tracks)
    square = np.array([[180.0, 130.0], [191.0, 130.0], [191.0, 145.0], [180.0, 145.0]])
    return FrameObject(
        t=t,
        index=t,
        contour=square,
        region=Region(180, 130, np.ones((16, 12), bool)),
        sprite_png=png.tobytes(),
        panorama_xy=np.array([x, 100.0]),
        panorama_bbox=np.array([x - 6, 92.0, x + 6, 108.0]),
    )


def test_tracks_of_one_object_seen_twice_are_joined():
    """A red walker leaves the view at the panorama's right end and is met again past its
    left edge (a wrapping panorama), 50 frames later; a blue one is another object; a
    later red one too far away for the time it had is a third."""
    from types import SimpleNamespace

    from dmpano.dynamic import ObjectsResult, link_tracks

    red, blue = (30, 30, 200), (200, 60, 20)
    frames: dict = {}
    for t in range(10):
        frames.setdefault(t, []).append(_blob(t, 950.0 + 5 * t, red, 1))
    for t in range(30, 46):
        frames.setdefault(t, []).append(_blob(t, 500.0 + t, blue, 2))
    for t in range(60, 70):
        frames.setdefault(t, []).append(_blob(t, 20.0 + 5 * (t - 60), red, 3))
    for t in range(70, 80):  # 495 px from the first one's end in 61 frames: too fast
        frames.setdefault(t, []).append(_blob(t, 500.0 + 5 * (t - 70), red, 4))
    geo = SimpleNamespace(panorama_size=(1000, 200), wraps=True)
    spans = {}
    for distance in (0.3, 0.0):
        res = ObjectsResult(width=384, height=288, frames=frames)
        tracks = link_tracks(res, geo, ObjectsConfig(join_max_distance=distance))
        spans[distance] = [[o.t for o in tr] for tr in tracks]
        assert [o.track for o in tracks[0]] == [1] * len(tracks[0])
    assert spans[0.0] == [
        list(range(10)),
        list(range(30, 46)),
        list(range(60, 70)),
        list(range(70, 80)),
    ]
    assert spans[0.3] == [
        list(range(10)) + list(range(60, 70)),
        list(range(30, 46)),
        list(range(70, 80)),
    ]


def _track(tid: int, indices) -> dict:
    return {
        "id": tid,
        "frames": [
            {
                "index": i,
                "contour": [[10.0, 10.0], [20.0, 10.0], [15.0, 20.0]],
                "bbox": [10.0, 10.0, 20.0, 20.0],
                "sprite": f"objects/{tid}/{i:05d}.png",
                "sprite_origin": [10.0, 10.0],
                "panorama_xy": [15.0 + i, 13.0],
                "panorama_bbox": [10.0 + i, 10.0, 20.0 + i, 20.0],
            }
            for i in indices
        ],
    }


def test_manifest_objects_section_rules(tmp_path):
    from dmpano.bundle import BundleWriter
    from dmpano.bundle.manifest import manifest_problem
    from dmpano.errors import BundleError
    from test_bundle import make_manifest

    doc = make_manifest(None)
    doc["objects"] = {"tracks": [_track(1, [0, 1, 2])], "dynamic_mosaic": "dynamic_mosaic.jpg"}
    assert manifest_problem(doc) is None
    bad = json.loads(json.dumps(doc))
    bad["objects"]["tracks"].append(_track(1, [1]))
    assert "appears twice" in manifest_problem(bad)
    bad = json.loads(json.dumps(doc))
    bad["objects"]["tracks"][0]["frames"][1]["index"] = 7
    assert "not the index of any frame" in manifest_problem(bad)
    bad = json.loads(json.dumps(doc))
    bad["objects"]["tracks"][0]["frames"][0]["contour"] = [[1.0, 2.0]]
    assert "contour" in manifest_problem(bad)
    bad = json.loads(json.dumps(doc))
    bad["objects"]["tracks"][0]["frames"][0]["sprite"] = "../x.png"
    assert "sprite" in manifest_problem(bad)
    # a sprite the manifest names must exist
    img = np.zeros((60, 340, 3), np.uint8)
    where = r"objects\.tracks\[0\]\.frames\[2\]\.sprite"
    with pytest.raises(BundleError, match=where), BundleWriter(tmp_path / "b") as w:
        w.write_image("panorama.jpg", img)
        w.write_image("mosaic_conic.jpg", img)
        w.write_image("dynamic_mosaic.jpg", img)
        for i in (0, 1):
            w.write_image(f"objects/1/{i:05d}.png", np.zeros((4, 4, 4), np.uint8))
        w.write_json("manifest.json", doc)
    assert not (tmp_path / "b").exists()


def test_cli_no_objects_reaches_the_config(monkeypatch, tmp_path):
    """``dmpano build --no-objects`` (and the ``--objects-*`` options) reach BuildConfig."""
    import dmpano.pipeline
    from dmpano.cli import main

    seen = {}

    def fake_build(input_path, output, config, **kw):
        seen["config"] = config
        raise KeyboardInterrupt  # stop before any work

    monkeypatch.setattr(dmpano.pipeline, "build", fake_build)
    for argv, enabled, gap in (
        (["--no-objects"], False, 1),
        (["--objects-frame-gap", "2"], True, 2),
        ([], True, 1),
    ):
        main(["build", "in.mp4", "-o", str(tmp_path / "out"), "-q", *argv])
        cfg = seen.pop("config").objects
        assert (cfg.enabled, cfg.frame_gap) == (enabled, gap)


@pytest.mark.parametrize("seed", range(4))
def test_dp_step_is_the_exact_minimum_over_every_combination(seed):
    """The DP pass against brute force on small closed contours: every one of the m**n
    choices of candidates scored with the contour energy itself."""
    import itertools

    from dmpano.dynamic.snake import dp_step

    rng = np.random.default_rng(seed)
    emap = rng.normal(0.0, 1.0, (40, 40)).astype(np.float32)
    n, m = 5 + seed % 2, 3
    centre = np.array([20.0, 20.0])
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = centre + 8.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    cand = base[:, None, :] + rng.uniform(-3, 3, (n, m, 2))
    params = SnakeParams.automatic(base, 8.0 * 2 * np.pi / n, radius=1)
    x, e = dp_step(cand, emap, params)
    best = min(
        (contour_energy(cand[np.arange(n), list(c)], emap, params), c)
        for c in itertools.product(range(m), repeat=n)
    )
    assert e == pytest.approx(best[0], rel=1e-9, abs=1e-9)
    assert contour_energy(cand[np.arange(n), x], emap, params) == pytest.approx(e, abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_a_held_dp_pass_is_the_exact_minimum_with_its_pair_held(seed):
    """The default pass holds two consecutive points: against brute force over every
    choice that keeps them, for each place of the held pair."""
    import itertools

    from dmpano.dynamic.snake import dp_step_held

    rng = np.random.default_rng(seed)
    emap = rng.normal(0.0, 1.0, (40, 40)).astype(np.float32)
    n, m = 5 + seed % 2, 3
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = 20.0 + 8.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    cand = base[:, None, :] + rng.uniform(-3, 3, (n, m, 2))
    params = SnakeParams.automatic(base, 8.0 * 2 * np.pi / n, radius=1)
    for start in range(n):
        x, e = dp_step_held(cand, emap, params, start, 1)
        assert x[start] == 1 and x[(start + 1) % n] == 1
        best = min(
            contour_energy(cand[np.arange(n), list(c)], emap, params)
            for c in itertools.product(range(m), repeat=n)
            if c[start] == 1 and c[(start + 1) % n] == 1
        )
        assert e == pytest.approx(best, rel=1e-9, abs=1e-9)
        assert contour_energy(cand[np.arange(n), x], emap, params) == pytest.approx(e, abs=1e-9)


def test_held_passes_find_the_outline_the_exact_ones_find():
    """The star from a noisy start: the held passes (the default) and the exact ones end
    on the same outline, to within the candidates' step."""
    img, start, params, emap = _noisy_star_start()
    held = minimise(start, emap, params, max_iter=60)
    exact = minimise(start, emap, params, max_iter=60, exact=True)
    assert held.converged and exact.converged
    assert abs(_iou(held.points, img) - _iou(exact.points, img)) < 0.01
    print(f"energy {held.energies[-1]:.2f} held, {exact.energies[-1]:.2f} exact")
    print(f"IoU {_iou(held.points, img):.4f} held, {_iou(exact.points, img):.4f} exact")
    assert abs(held.energies[-1] - exact.energies[-1]) <= 0.02 * abs(exact.energies[-1])


def test_tracks_that_do_not_move_through_the_scene_are_dropped():
    """Static scenes reported tracks: a high-contrast part of the background (still in the
    panorama) and the frame's border moving with the camera (its box at the frame's edge
    in every frame). A walker entering at that edge and walking in stays a track."""
    from dataclasses import replace as copy
    from types import SimpleNamespace

    from dmpano.dynamic import ObjectsResult, link_tracks
    from dmpano.dynamic.detect import Region

    def at(o, x_frame: float, x_pano: float):
        contour = o.contour - o.contour.min(axis=0) + np.array([x_frame, 130.0])
        return copy(
            o,
            contour=contour,
            region=Region(int(x_frame), 130, o.region.mask),
            panorama_xy=np.array([x_pano, 100.0]),
            panorama_bbox=np.array([x_pano - 6, 92.0, x_pano + 6, 108.0]),
        )

    frames: dict = {}
    for t in range(10):  # background: the panorama position jitters by a pixel
        frames.setdefault(t, []).append(at(_blob(t, 0, (30, 30, 200), 1), 200 - 8 * t, 300 + t % 2))
    for t in range(20, 30):  # the border: at the frame's right edge, 8 px a frame in the pano
        frames.setdefault(t, []).append(at(_blob(t, 0, (200, 60, 20), 2), 372, 600 + 8 * t))
    for t in range(40, 52):  # a walker: in at the right edge, then 10 px a frame inwards
        x = 372 - 10 * (t - 40)
        frames.setdefault(t, []).append(
            at(_blob(t, 0, (20, 200, 20), 3), x, 800 + 8 * t - 10 * (t - 40))
        )
    geo = SimpleNamespace(panorama_size=(2000, 200), wraps=False)
    res = ObjectsResult(width=384, height=288, frames=frames)
    kept = link_tracks(res, geo, ObjectsConfig(join_max_distance=0.0))
    assert [[o.t for o in tr] for tr in kept] == [list(range(40, 52))]
    res = ObjectsResult(width=384, height=288, frames=frames)
    every = link_tracks(res, geo, ObjectsConfig(join_max_distance=0.0, still_frac=0.0))
    assert len(every) == 3


def _pan_with_a_mover(n: int = 7, step: int = 3, speed: int = 15):
    """Frames (120, 160, 3) uint8 cut from one textured scene, the camera panning ``step``
    px a frame to the right, with a 16x16 checkerboard moving ``speed`` px a frame
    against the scene, and a thin white line at scene column 140 (static). Returns the
    frames and the exact homography s -> t (a translation)."""
    rng = np.random.default_rng(5)
    scene = cv2.GaussianBlur(rng.integers(0, 255, (120, 160 + n * step, 3), np.uint8), (0, 0), 2)
    scene[:, 140] = 255
    frames = []
    for t in range(n):
        f = scene[:, t * step : t * step + 160].copy()
        x = 20 + t * (speed - step)
        f[50:66, x : x + 16] = np.kron([[250, 0], [0, 250]], np.ones((8, 8)))[..., None]
        frames.append(f)

    def homography(s: int, t: int) -> np.ndarray:
        return np.array([[1.0, 0, (s - t) * step], [0, 1.0, 0], [0, 0, 1.0]])

    return frames, homography


def test_the_solved_cameras_drop_the_objects_they_explain():
    """An object on the scene's static line (the pairs' misregistration read as a mover)
    vanishes when the frames are differenced through exact cameras and is dropped; the
    moving square is kept, in every frame with two neighbours."""
    from dmpano.dynamic.confirm import confirm_objects
    from dmpano.dynamic.detect import Region
    from dmpano.dynamic.stage import FrameObject, ObjectsResult

    frames, homography = _pan_with_a_mover()
    result = ObjectsResult(width=160, height=120)
    for t in range(1, 6):
        box = np.ones((16, 16), bool)
        mover = Region(x0=20 + 12 * t, y0=50, mask=box)
        line = Region(x0=140 - 3 * t - 3, y0=10, mask=np.ones((80, 7), bool))
        result.frames[t] = [
            FrameObject(t=t, index=t, contour=np.zeros((0, 2)), region=r, sprite_png=b"")
            for r in (mover, line)
        ]
    dropped = confirm_objects(
        result, enumerate(frames), homography, lambda s, t: 1.0, ObjectsConfig()
    )
    assert dropped == 5 and result.unconfirmed == 5
    assert sorted(result.frames) == [1, 2, 3, 4, 5]
    for t, objs in result.frames.items():
        assert [o.region.x0 for o in objs] == [20 + 12 * t]
    # a camera that does not say (a zoomed frame): the frame keeps its objects
    kept = ObjectsResult(width=160, height=120, frames={3: list(result.frames[3])})
    assert confirm_objects(kept, enumerate(frames), lambda s, t: None, lambda s, t: 1.0) == 0
    assert len(kept.frames[3]) == 1
