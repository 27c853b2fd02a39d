"""``dmpano watch``: a later video from the same spot placed in a built panorama, and what
changed. A first sweep of the bundled panorama builds the bundle; later sweeps from the
same centre (other wobble, drifting tilt and roll, other exposure, a zoom-in, the other
direction, lossy H.264) bring walkers and a change of the scene, or nothing new. The truth
of every later frame's camera, of the walkers' masks and of the change's place is exact."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from cli_helpers import assert_one_error_line
from dmpano.bundle import Bundle
from dmpano.errors import ParameterError
from dmpano.mosaic.rotations import CylinderProjection, frame_map
from dmpano.pipeline import build
from dmpano.synth import SweepConfig, bundled_panorama, load_panorama, write_sweep
from dmpano.synth.camera import equirect_to_lonlat, lonlat_to_directions
from dmpano.synth.sweep import change_box
from dmpano.synth.truth import load_truth
from dmpano.watch.config import WatchConfig
from dmpano.watch.locate import Camera, Reference, fit_camera, rays_of
from dmpano.watch.output import write_events
from dmpano.watch.run import file_frames, watch

#: the change of the scene in the busy sweep: lon, lat, width, height (deg), first frame
#: (it appears out of view and stays, like a car parked behind the camera's back)
CHANGE = (-10.0, -5.0, 8.0, 6.0, 10)
#: the same change where the first walker passes in front of it
CROSSED = (20.0, -5.0, 8.0, 6.0, 10)
#: the later sweeps share: drifting tilt and roll, exposure, a zoom-in, the other direction
LATER = dict(
    wobble="drift",
    tilt_deg=6.0,
    roll_deg=4.0,
    exposure_drift=0.15,
    zoom_segments=((0.55, 1.8),),
    pan_direction=-1,
    pan_deg=200.0,
    overlap_deg=0.0,
    pan_step_min_deg=0.8,
    pan_step_max_deg=3.5,
    max_pan_deg_per_frame=3.5,
)


def dmpano(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dmpano", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The bundle and the two later sweeps (busy: two walkers and a change; quiet:
    nothing new), each watched once."""
    work = tmp_path_factory.mktemp("watch")
    pano = bundled_panorama()
    write_sweep(pano, work / "first", SweepConfig(seed=1), video="h264")
    bundle = build(work / "first" / "sweep.mp4", work / "bundle")
    busy = SweepConfig(seed=7, start_yaw_deg=100.0, n_sprites=2, scene_change=CHANGE, **LATER)
    write_sweep(pano, work / "busy", busy, video="h264", bitrate="2M")
    quiet = SweepConfig(seed=11, start_yaw_deg=250.0, **{**LATER, "pan_direction": 1})
    write_sweep(pano, work / "quiet", quiet, video="h264", bitrate="2M")
    crossed = SweepConfig(seed=7, start_yaw_deg=100.0, n_sprites=2, scene_change=CROSSED, **LATER)
    write_sweep(pano, work / "crossed", crossed, video="h264", bitrate="2M")
    results = {
        name: watch(bundle, file_frames(work / name / "sweep.mp4"))
        for name in ("busy", "quiet", "crossed")
    }
    return work, bundle, results


def world_to_bundle(bundle: Bundle, truth) -> np.ndarray:
    """The rotation (3, 3) taking the synthetic world's rays to the bundle's levelled
    world (the bundle's cameras against the first sweep's true cameras)."""
    v = np.array([f["rotation"] for f in bundle.manifest["frames"]])
    idx = [f["index"] for f in bundle.manifest["frames"]]
    m = sum(v[k] @ truth.R[i] for k, i in enumerate(idx))
    u, _, vt = np.linalg.svd(m)
    return u @ vt


def placement_errors(result, a: np.ndarray, truth) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: yaw error (deg) and median reprojection error (px) of the placed camera
    over a 9 x 7 grid of the frame, against the true camera (nan: not placed)."""
    w, h = result.size
    xs, ys = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 7))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    yaw_err, rep = [], []
    for t, p in enumerate(result.placed):
        if p.camera is None:
            yaw_err.append(np.nan)
            rep.append(np.nan)
            continue
        want = a @ truth.R[t].T
        got = p.camera.rotation
        e = math.degrees(math.atan2(got[0, 2], got[2, 2]) - math.atan2(want[0, 2], want[2, 2]))
        yaw_err.append(abs((e + 180) % 360 - 180))
        cam = rays_of(grid, truth.focal[t], w, h) @ want.T @ got
        f = p.camera.focal
        q = np.column_stack(
            [f * cam[:, 0] / cam[:, 2] + (w - 1) / 2, f * cam[:, 1] / cam[:, 2] + (h - 1) / 2]
        )
        rep.append(float(np.median(np.linalg.norm(q - grid, axis=1))))
    return np.array(yaw_err), np.array(rep)


def walker_scores(result, sweep_dir: Path, min_px: int = 50) -> dict:
    """Per true walker: the F-measure of the object events over the frames it is visible
    in (at least ``min_px`` pixels). A track's frame counts for the walker whose true mask
    covers a fifth of its box; each track belongs to the walker it covers most (a walker
    seen twice, before and after the camera turned away, may have two tracks)."""
    truth = load_truth(sweep_dir)
    ids = {}
    visible: dict[int, set] = {}
    for t in range(truth.n_frames):
        im = cv2.imread(str(truth.sprite_ids_path(t)), cv2.IMREAD_GRAYSCALE)
        ids[t] = im
        for k in np.unique(im):
            if k and (im == k).sum() >= min_px:
                visible.setdefault(int(k), set()).add(t)
    hits: dict[int, set] = {k: set() for k in visible}
    track_frames: dict[int, int] = {k: 0 for k in visible}
    for ev in result.events:
        if ev.kind != "object":
            continue
        per: dict[int, set] = {}
        for p in ev.points:
            x0, y0, x1, y1 = (round(v / result.compare_scale) for v in p["box"])
            box = ids[p["frame"]][y0 : y1 + 1, x0 : x1 + 1]
            for k in visible:
                if (box == k).mean() >= 0.2:
                    per.setdefault(k, set()).add(p["frame"])
        owner = max(per, key=lambda k: len(per[k]), default=None)
        if owner is not None:
            hits[owner] |= per[owner]
            track_frames[owner] += len(ev.points)
    out = {}
    for k, frames in visible.items():
        prec = len(hits[k]) / track_frames[k] if track_frames[k] else 0.0
        rec = len(hits[k] & frames) / len(frames)
        out[k] = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    return out


def true_change_rect(
    bundle: Bundle, work: Path, change: tuple = CHANGE
) -> tuple[float, float, float, float]:
    """The change's box in the bundle's panorama pixels (x contiguous), from its box in the
    source equirect through the true world and the bundle's cylinder."""
    eq = load_panorama(bundled_panorama())
    x0, y0, x1, y1 = change_box(eq, change)
    xs, ys = np.meshgrid(np.linspace(x0, x1, 9), np.linspace(y0, y1, 7))
    lam, phi = equirect_to_lonlat(np.stack([xs, ys], axis=-1).reshape(-1, 2), eq.width, eq.height)
    a = world_to_bundle(bundle, load_truth(work / "first"))
    ref = Reference.from_bundle(bundle)
    lr = ref.cylinder.to_panorama(lonlat_to_directions(lam, phi) @ a.T)
    x = np.unwrap(lr[:, 0] * 2 * np.pi / ref.cylinder.width) * ref.cylinder.width / (2 * np.pi)
    return float(x.min()), float(lr[:, 1].min()), float(x.max()), float(lr[:, 1].max())


# --- placing the frames ---------------------------------------------------------------------


@pytest.mark.parametrize("name", ["busy", "quiet"])
def test_every_frame_is_placed_where_its_camera_looked(site, name):
    work, bundle, results = site
    result = results[name]
    a = world_to_bundle(bundle, load_truth(work / "first"))
    yaw_err, rep = placement_errors(result, a, load_truth(work / name))
    print(
        f"{name}: yaw error max {np.nanmax(yaw_err):.3f} deg, median {np.nanmedian(yaw_err):.4f};"
        f" reprojection median {np.nanmedian(rep):.2f} px, max {np.nanmax(rep):.2f}"
    )
    assert not np.isnan(yaw_err).any(), "every frame is placed"
    assert np.nanmax(yaw_err) <= 0.1
    assert np.nanmax(rep) <= 1.0  # the median over each frame, in every frame
    # the zoom-in is seen as one: 1.8x at its peak
    zoom = np.array([p.zoom for p in result.placed])
    assert 1.7 < zoom.max() < 1.9 and abs(np.median(zoom) - 1) < 0.01


def test_a_cut_is_found_again_and_a_start_mid_turn_is_found(site):
    """The quiet sweep from its middle, then a cut back to its start, then one to its end:
    every frame after a cut is placed at once (the issue allows three frames)."""
    work, bundle, _ = site
    frames = list(file_frames(work / "quiet" / "sweep.mp4"))
    n = len(frames)
    order = [*range(n // 2, n // 2 + 30), *range(5, 35), *range(n - 20, n)]
    result = watch(bundle, iter([frames[i] for i in order]))
    truth = load_truth(work / "quiet")

    class Picked:  # the truth in the cut video's order
        R = truth.R[order]
        focal = truth.focal[order]

    a = world_to_bundle(bundle, load_truth(work / "first"))
    yaw_err, rep = placement_errors(result, a, Picked)
    assert [t for t, p in enumerate(result.placed) if p.method == "found"] == [0, 30, 60]
    assert not np.isnan(yaw_err).any() and np.nanmax(yaw_err) <= 0.1 and np.nanmax(rep) <= 1.0
    assert result.events == []


def test_a_frame_of_another_place_is_not_placed(site):
    _, bundle, _ = site
    rng = np.random.default_rng(3)
    noise = [(rng.integers(0, 255, (288, 384, 3), dtype=np.uint8), 30.0) for _ in range(3)]
    result = watch(bundle, iter(noise))
    assert all(p.camera is None and p.reason for p in result.placed)


# --- what changed ---------------------------------------------------------------------------


def test_every_walker_is_tracked(site):
    work, _, results = site
    scores = walker_scores(results["busy"], work / "busy")
    print("walker F:", {k: round(v, 3) for k, v in scores.items()})
    assert len(scores) == 2
    assert min(scores.values()) >= 0.85


def check_one_change(bundle, work, result, name: str, change: tuple) -> None:
    """One change event, over the true change (IoU > 0.6), dated from when it came into
    view, and no mover reported standing on it."""
    changes = [e for e in result.events if e.kind == "change"]
    assert len(changes) == 1, [(e.kind, e.rect) for e in result.events]
    ev = changes[0]
    want = true_change_rect(bundle, work, change)
    x0, y0, x1, y1 = ev.rect
    w = bundle.manifest["panorama"]["width"]
    shift = round(((want[0] + want[2]) - (x0 + x1)) / 2 / w) * w  # the same turn
    ix = max(0.0, min(x1 + shift, want[2]) - max(x0 + shift, want[0]))
    iy = max(0.0, min(y1, want[3]) - max(y0, want[1]))
    inter = ix * iy
    union = (x1 - x0) * (y1 - y0) + (want[2] - want[0]) * (want[3] - want[1]) - inter
    print(f"{name}: change rect {[round(v) for v in ev.rect]}, true {[round(v) for v in want]}")
    assert inter / union > 0.6
    # it is dated from when it came into view: at the latest when its centre did
    truth = load_truth(work / name)
    a = world_to_bundle(bundle, load_truth(work / "first"))
    ref = Reference.from_bundle(bundle)
    centre = ref.dirs(np.array([[(want[0] + want[2]) / 2, (want[1] + want[3]) / 2]]))
    seen = []
    for t in range(change[4], truth.n_frames):
        cam = centre @ a @ truth.R[t].T  # world -> camera t: R (a^T d)
        x = truth.focal[t] * cam[0, 0] / cam[0, 2] + (truth.width - 1) / 2
        if cam[0, 2] > 0 and 0 <= x <= truth.width - 1:
            seen.append(t)
    print(f"{name}: change from frame {ev.first}, its centre in view from {seen[0]}")
    assert change[4] <= ev.first <= seen[0] + 3
    # no mover is reported standing on it
    for e in result.events:
        if e.kind == "object":
            inside = 0
            for p in e.points:
                x, y = p["pano"]
                x = (x - want[0]) % w + want[0]
                inside += want[0] <= x <= want[2] and want[1] <= y <= want[3]
            assert inside < 0.5 * len(e.points), e.id


def test_the_change_of_the_scene_is_reported_once_as_a_change(site):
    work, bundle, results = site
    check_one_change(bundle, work, results["busy"], "busy", CHANGE)


def test_a_walker_passing_in_front_of_the_change(site):
    """The first walker crosses in front of the change, at nearly its speed in the world
    (the camera follows it): one change still, and the walker a mover; its boxes take in
    a part of the change where they overlap (F 0.77 when written, against 0.98 apart)."""
    work, bundle, results = site
    check_one_change(bundle, work, results["crossed"], "crossed", CROSSED)
    scores = walker_scores(results["crossed"], work / "crossed")
    print("crossed walker F:", {k: round(v, 3) for k, v in scores.items()})
    assert min(scores.values()) >= 0.7 and max(scores.values()) >= 0.85


def test_a_later_sweep_with_nothing_new_reports_nothing(site):
    _, _, results = site
    assert results["quiet"].events == []
    assert not results["quiet"].change_cells.any()


# --- the output and the command line --------------------------------------------------------


def test_events_folder_holds_what_events_json_names(site, tmp_path):
    _, bundle, results = site
    out = write_events(results["busy"], bundle, "busy.mp4", tmp_path / "events")
    doc = json.loads((out / "events.json").read_text())
    assert doc["format"] == "dmpano-watch" and doc["frames"] == len(results["busy"].placed)
    assert doc["placed_frames"] == doc["frames"]
    assert [e["id"] for e in doc["events"]] == list(range(1, len(doc["events"]) + 1))
    kinds = sorted(e["kind"] for e in doc["events"])
    assert kinds.count("change") == 1 and kinds.count("object") >= 2
    for e in doc["events"]:
        assert e["frames"], e["id"]
        for f in e["frames"]:
            crop = cv2.imread(str(out / f["sprite"]), cv2.IMREAD_UNCHANGED)
            assert crop is not None and crop.shape[2] == 4 and crop[..., 3].max() == 255
    cmap = cv2.imread(str(out / "change_map.png"))
    assert cmap.shape[:2] == (bundle.manifest["panorama"]["height"], doc["panorama"]["width"])
    cams = doc["cameras"]
    assert len(cams) == doc["frames"] and all(c["placed"] for c in cams)
    assert cams[0]["how"] == "found" and cams[1]["how"] == "tracked"


def test_watch_on_the_command_line(site, tmp_path):
    work, bundle, results = site
    out = tmp_path / "ev"
    video = str(work / "busy" / "sweep.mp4")
    proc = dmpano("watch", str(bundle.path), video, "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "events.json").read_text())
    want = [(e.kind, e.first, e.last) for e in results["busy"].events]
    assert [(e["kind"], e["first_frame"], e["last_frame"]) for e in doc["events"]] == want
    assert all(e["frames"] for e in doc["events"])
    named = {f["sprite"] for e in doc["events"] for f in e["frames"]}
    assert named == {f"crops/{p.name}" for p in (out / "crops").iterdir()}
    assert f"{len(doc['cameras'])} of {len(doc['cameras'])} frames placed" in proc.stdout
    # --live on a file: the same events, one JSON line as each starts and ends
    live = dmpano("watch", str(bundle.path), video, "-o", str(tmp_path / "live"), "--live")
    assert live.returncode == 0, live.stderr
    lines = [json.loads(s) for s in live.stdout.splitlines()]
    starts = [(d["kind"], d["first_frame"]) for d in lines if d["event"] == "start"]
    assert starts == [(k, f) for k, f, _ in want]
    assert sorted(d["id"] for d in lines if d["event"] == "end") == list(range(1, len(want) + 1))
    # an existing output is kept without --force, replaced with it
    again = dmpano("watch", str(bundle.path), video, "-o", str(out))
    assert_one_error_line(again, "--force")
    forced = dmpano("watch", str(bundle.path), video, "-o", str(out), "--force", "-q")
    assert forced.returncode == 0 and (out / "events.json").is_file()


def test_bad_input_gets_one_line_and_leaves_nothing(site, tmp_path):
    work, bundle, _ = site
    video = str(work / "quiet" / "sweep.mp4")
    out = tmp_path / "ev"
    cases = [
        ((str(tmp_path / "nope"), video), "does not exist"),
        ((str(bundle.path), str(tmp_path / "none.mp4")), "does not exist"),
        ((str(bundle.path), video, "--max-residual", "-1"), "--max-residual"),
    ]
    for args, fragment in cases:
        assert_one_error_line(dmpano("watch", *args, "-o", str(out)), fragment)
        assert not out.exists()
    inside = dmpano("watch", str(bundle.path), video, "-o", str(bundle.path / "ev"))
    assert_one_error_line(inside, "inside the input")
    assert list(tmp_path.iterdir()) == []


# --- units ----------------------------------------------------------------------------------


def test_the_fitted_camera_is_the_one_that_saw_the_rays():
    rng = np.random.default_rng(0)
    w, h, f = 640, 360, 530.0
    rot = cv2.Rodrigues(np.array([0.05, 1.2, -0.08]))[0]
    xy = rng.uniform([0, 0], [w - 1, h - 1], (40, 2))
    dirs = rays_of(xy, f, w, h) @ rot.T
    cam, err = fit_camera(xy, dirs, f * 1.1, w, h)
    assert err < 1e-3 and abs(cam.focal - f) < 0.05
    assert np.abs(cam.rotation - rot).max() < 1e-6
    yaw = Camera(rot, f).angles_deg()[0]
    assert abs(yaw - math.degrees(math.atan2(rot[0, 2], rot[2, 2]))) < 1e-9


def test_the_grid_map_is_the_exact_map_within_a_hundredth_of_a_pixel():
    """frame_map interpolates the exact map between grid points 8 px apart: for frames of
    4K at 50°, of 384 x 288 zoomed 3x and at 65°, within 0.01, 0.01 and 0.03 px (0.025)."""
    for w, h, f, most in (
        (3840, 2160, 4100.0, 0.01),
        (384, 288, 1150.0, 0.01),
        (384, 288, 300.0, 0.03),
    ):
        cyl = CylinderProjection(
            focal=400.0, width=2513, height=600, horizon=300, yaw0=0, wraps=True
        )
        rot = cv2.Rodrigues(np.array([0.1, 0.7, 0.05]))[0]
        mx, my = frame_map(cyl, rot, f, w, h)
        ys, xs = np.mgrid[0:h:7, 0:w:7]
        xy = np.stack([xs, ys], axis=-1).reshape(-1, 2).astype(float)
        exact = cyl.to_panorama(rays_of(xy, f, w, h) @ rot.T)
        dx = (mx[ys, xs].ravel() - exact[:, 0] + cyl.width / 2) % cyl.width - cyl.width / 2
        dy = my[ys, xs].ravel() - exact[:, 1]
        assert max(np.abs(dx).max(), np.abs(dy).max()) < most, (w, h, f)


def test_watch_config_and_scene_change_are_checked():
    with pytest.raises(ParameterError, match="moving_frac"):
        WatchConfig(moving_frac=1.5)
    with pytest.raises(ParameterError, match="scene_change"):
        SweepConfig(scene_change=(0.0, 95.0, 5.0, 5.0, 3))
    cfg = SweepConfig(scene_change=(10, 0, 5, 5, 3))
    assert SweepConfig.from_dict(cfg.to_dict()) == cfg


# --- a real clip ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def winter(tmp_path_factory) -> Bundle:
    """The real winter clip built (every third frame): another day's reference."""
    from conftest import shared_path

    root = tmp_path_factory.mktemp("real-watch")
    return build(shared_path("videos", "winter.mp4"), root / "winter", step=3)


@pytest.mark.slow
@pytest.mark.shared
def test_another_day_from_the_same_spot_is_placed(winter):
    """The real clips of one viewpoint on two days: winter (built, every third frame) and
    sample-cut (watched, every frame; sunrise light, frost, fog on the lake, a caption).
    No ground truth: the placed frames must follow the motorised pan smoothly, see it
    through one focal length (the build's, scaled to 640 px), and most must be placed.

    The camera flies: the trees below it shift against the mountains (parallax), so no
    one rotation fits a frame exactly, and a frame's placement may sit a few pixels off
    its neighbours' path. Tracking carries the last camera on, so a run's outcome hangs
    on digits the platform does not fix (bit-level differences in sums change which
    blocks agree): the spread is measured by its root mean square, with a loose bound
    on the worst frame."""
    from conftest import shared_path

    bundle = winter
    result = watch(bundle, file_frames(shared_path("videos", "sample-cut.mp4")))
    placed = [(t, p.camera) for t, p in enumerate(result.placed) if p.camera is not None]
    n = len(result.placed)
    print(f"{len(placed)} of {n} frames placed, {len(result.events)} events")
    # 584-587 of 639 in six runs, two of them beside another (frames 0-51, before the
    # sun, are not found; a track lost in the fog at the end once lost the last 79 of
    # them, 505-510, before it resumed from its last camera)
    assert len(placed) >= 0.8 * n
    t = np.array([k for k, _ in placed])
    yaw = np.unwrap(np.radians([c.angles_deg()[0] for _, c in placed]))
    # a smooth pan: yaw is a parabola in time to within a pixel or two
    fit = np.polyval(np.polyfit(t, yaw, 2), t)
    focal = np.array([c.focal for _, c in placed])
    off = np.abs(yaw - fit) * np.median(focal)
    rms = float(np.sqrt(np.mean(off**2)))
    want = float(bundle.manifest["panorama"]["projection"]["focal_px"]) * 640 / 854
    print(f"yaw off a smooth pan by {rms:.2f} px rms, {off.max():.1f} px at most; focal")
    print(f"{focal.min():.0f}-{focal.max():.0f} px against {want:.0f}")
    # four runs: 0.39-0.58 px rms, 3.1-6.5 px at most (before a track kept the
    # best-fitting camera of its passes: 0.47-0.57 px rms, 3.2-7.4 px at most)
    assert rms < 1.0
    assert off.max() < 10.0
    # one focal length: the median within 2 % (1.2 %), every frame within 8 % (2.9-3.0 %
    # in three runs, 6.2-6.5 % before: the fog over the lake leaves a few frames' scale
    # loose)
    assert np.abs(np.median(focal) / want - 1) < 0.02
    assert np.abs(focal / want - 1).max() < 0.08


@pytest.mark.slow
@pytest.mark.shared
def test_a_track_lost_for_a_moment_resumes_where_the_global_search_cannot(winter):
    """Three blank frames (a flash, a hand over the lens) while the camera looks at fog
    over the lake (sample-cut's last 80 frames, where ORB finds nothing to match): the
    track resumes from the last placed camera, predicted over the gap, and the frames
    after the blank ones are placed on the same smooth pan. Without resuming, every
    frame after the blank ones was lost (76 of 76)."""
    from conftest import shared_path

    first, blank = 400, range(560, 563)

    def frames():
        for t, (image, fps) in enumerate(file_frames(shared_path("videos", "sample-cut.mp4"))):
            if t >= first:
                yield (np.full_like(image, 128) if t in blank else image), fps

    result = watch(winter, frames())
    placed = [p.camera is not None for p in result.placed]
    after = placed[blank.stop - first :]
    assert not any(placed[blank.start - first : blank.stop - first])
    print(f"{sum(after)} of {len(after)} frames after the blank ones placed")
    assert sum(after) >= 0.95 * len(after)  # 76 of 76
    # on the pan the frames before the gap follow: yaw quadratic in time to a few px
    t = np.array([k for k, ok in enumerate(placed) if ok])
    cams = [p.camera for p in result.placed if p.camera is not None]
    yaw = np.unwrap(np.radians([c.angles_deg()[0] for c in cams]))
    off = np.abs(yaw - np.polyval(np.polyfit(t, yaw, 2), t)) * np.median([c.focal for c in cams])
    print(f"yaw off a smooth pan by {off.max():.1f} px at most")
    assert off.max() < 10.0


def test_a_zoomed_frame_names_the_zoom_level_it_falls_in():
    """A camera 1.9x zoomed at the middle of a zoom spot whose levels are 1.0, 1.5, 2.2
    and 3.3x falls in the 2.2x level (the nearest in log scale holding its centre); at
    base scale or beside the spot, in none."""
    cyl = CylinderProjection(focal=400.0, width=2513, height=600, horizon=300, yaw0=0, wraps=True)
    levels = [(1.0, [900.0, 200.0, 1300.0, 400.0]), (1.5, [970.0, 230.0, 1230.0, 370.0])]
    levels += [(2.2, [1020.0, 250.0, 1180.0, 350.0]), (3.3, [1050.0, 270.0, 1150.0, 330.0])]
    ref = Reference(
        np.zeros((600, 2513, 3), np.uint8), cyl, 400.0, (384, 288), zoom_spots=((4, levels),)
    )

    def looking_at(x: float, y: float, zoom: float) -> Camera:
        d = ref.dirs(np.array([[x, y]]))[0]
        yaw, pitch = math.atan2(d[0], d[2]), math.asin(-d[1])
        rot = (
            cv2.Rodrigues(np.array([0.0, yaw, 0.0]))[0] @ cv2.Rodrigues(np.array([-pitch, 0, 0]))[0]
        )
        return Camera(rot, 400.0 * zoom * 768 / 384)  # a video twice the build's width

    assert ref.zoom_level(looking_at(1100, 300, 1.9), 768, 576) == (4, 2)
    assert ref.zoom_level(looking_at(1100, 300, 1.6), 768, 576) == (4, 1)
    assert ref.zoom_level(looking_at(1100, 300, 1.0), 768, 576) is None
    assert ref.zoom_level(looking_at(300, 300, 2.0), 768, 576) is None
    assert abs(ref.zoom_of(looking_at(1100, 300, 1.9), 768) - 1.9) < 1e-9


def test_live_from_a_pipe_and_stopped_with_ctrl_c(site, tmp_path):
    """--live on a FIFO that ffmpeg streams MPEG-TS into, as a camera's stream would come:
    the same events as the file gives; and a live watch of a stream played at its own
    rate, stopped by SIGINT part way, writes what it saw and exits 0."""
    import os
    import signal
    import time

    work, bundle, results = site
    video = str(work / "busy" / "sweep.mp4")
    fifo = tmp_path / "feed.ts"
    os.mkfifo(fifo)
    cmd = [sys.executable, "-m", "dmpano", "watch", str(bundle.path), str(fifo), "--live"]
    watcher = subprocess.Popen(
        [*cmd, "-o", str(tmp_path / "a")], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    feed = ["ffmpeg", "-v", "error", "-i", video, "-c", "copy", "-f", "mpegts", "-y", str(fifo)]
    subprocess.run(feed, check=True, timeout=120)
    out, err = watcher.communicate(timeout=300)
    assert watcher.returncode == 0, err
    starts = [json.loads(s) for s in out.decode().splitlines()]
    got = [(d["kind"], d["first_frame"]) for d in starts if d["event"] == "start"]
    assert got == [(e.kind, e.first) for e in results["busy"].events]
    # played at its own rate (-re), stopped after 3 s of it
    watcher = subprocess.Popen(
        [*cmd, "-o", str(tmp_path / "b")], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    player = subprocess.Popen(["ffmpeg", "-v", "error", "-re", *feed[3:]])
    for _ in range(600):  # the watch has started when its output's temporary folder is there
        if any(p.name.startswith(".b.watch-tmp") for p in tmp_path.iterdir()):
            break
        time.sleep(0.1)
    time.sleep(2.0)  # about 2 s of the 4.7 s stream (not a timing assertion: any part will do)
    watcher.send_signal(signal.SIGINT)
    out, err = watcher.communicate(timeout=120)
    player.kill()
    player.wait()
    assert watcher.returncode == 0, err
    doc = json.loads((tmp_path / "b" / "events.json").read_text())
    assert 0 < doc["frames"] < len(results["busy"].placed)
    assert doc["placed_frames"] == doc["frames"]
