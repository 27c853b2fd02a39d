"""Benchmarks of the moving-object stage (§4); figures for the issue notes.

    python bench/objects.py snake       DP snake vs the raw mask outline vs scikit-image's
                                        active_contour: boundary F-measure, time per contour
    python bench/objects.py rereg       motion error with and without re-registration on
                                        sweeps with large movers
    python bench/objects.py fps         build frames/s with the object stage on and off
    python bench/objects.py stage       ms/frame of the stage alone (find_objects) on 384x288
                                        sweeps with two walkers and with none
    python bench/objects.py davis       F-measure on the DAVIS clips of ../shared/data
    python bench/objects.py subtractors the stage against OpenCV's MOG2 and KNN run in
                                        panorama coordinates, on turns with and without
                                        water and foliage
    python bench/objects.py all

Needs the ``bench`` extra (scikit-image) for ``snake``.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from dmpano.dynamic import ObjectsConfig, find_objects
from dmpano.dynamic.contour import image_energy, outline, spacing_for
from dmpano.dynamic.detect import difference_image, find_regions
from dmpano.dynamic.score import objects_of, read_davis, score_main_object, sweep_scores
from dmpano.dynamic.snake import SnakeParams, minimise, resample_closed
from dmpano.io import open_frames
from dmpano.mosaic.accumulate import estimate_focal
from dmpano.motion import MotionConfig, estimate_motion
from dmpano.motion.result import FrameMotion
from dmpano.synth import SweepConfig, bundled_panorama, load_truth, write_sweep

ROOT = Path(__file__).resolve().parents[1]
DAVIS = ROOT.parent / "shared" / "data" / "davis"
SEQS = ("bmx-trees", "scooter-black", "car-shadow")


def boundary_f(pred: np.ndarray, truth: np.ndarray, tol: int = 2) -> float:
    """DAVIS boundary F-measure: precision and recall of boundary pixels matched within
    ``tol`` px (a disc) of the other mask's boundary."""

    def edge(m):
        m = m.astype(np.uint8)
        return (m - cv2.erode(m, np.ones((3, 3), np.uint8))) > 0

    bp, bt = edge(pred), edge(truth)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * tol + 1, 2 * tol + 1))
    near_t = cv2.dilate(bt.astype(np.uint8), disc) > 0
    near_p = cv2.dilate(bp.astype(np.uint8), disc) > 0
    if not bp.any() or not bt.any():
        return 0.0
    p = (bp & near_t).sum() / bp.sum()
    r = (bt & near_p).sum() / bt.sum()
    return float(2 * p * r / max(p + r, 1e-9))


_EVERY_FRAME = MotionConfig(stride_frac=0.0)


def _motions(frames):
    # every frame registered (no frame stride): the masks are scored frame by frame
    return [FrameMotion(m.index, m.result) for m in estimate_motion(frames, _EVERY_FRAME)]


def _focal(motions, w, h):
    to_prev = np.array([m.result.to_prev for m in motions])
    ok = np.array([m.result.ok for m in motions])
    return estimate_focal(to_prev, ok, w, h) or float(w)


def _sweep(tmp: Path, name: str, **kw) -> Path:
    d = tmp / name
    if not d.exists():
        write_sweep(bundled_panorama(), d, SweepConfig(**kw), video="none")
    return d


def _fill(points: np.ndarray, shape) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    cv2.fillPoly(m, [np.round(points * 16).astype(np.int32)], 1, cv2.LINE_8, 4)
    return m > 0


def bench_snake(tmp: Path) -> None:
    """Contours of the detected regions of a sweep, refined three ways, scored against the
    true masks (boundary F within 2 px), only for regions overlapping one true sprite.
    scikit-image's row is left out when it is not installed (the ``bench`` extra)."""
    try:
        from skimage.segmentation import active_contour
    except ImportError:
        active_contour = None

    d = _sweep(tmp, "snake", pan_deg=90, overlap_deg=0, n_sprites=2, seed=1)
    frames = [f.image for f in open_frames(d / "frames")]
    motions = _motions(frames)
    h, w = frames[0].shape[:2]
    cfg = ObjectsConfig()
    res, _ = find_objects(frames, motions, _focal(motions, w, h), ObjectsConfig(snake=False))
    from dmpano.dynamic.stage import _Chain, _neighbours

    chain = _Chain(motions, res.focal, w, h)
    # the compiled passes loaded (or built) before any is timed
    ring = 20 + 8 * np.column_stack([np.cos(np.arange(12) / 2), np.sin(np.arange(12) / 2)])
    for exact in (False, True):
        minimise(ring, np.zeros((40, 40), np.float32), SnakeParams.automatic(ring, 4.0), 2, exact)
    scores = {"raw outline": [], "dp snake (ours)": [], "dp snake, exact passes": []}
    if active_contour is not None:
        scores["skimage active_contour"] = []
    times = {k: [] for k in scores}
    for t in sorted(res.frames)[::2]:
        truth = cv2.imread(str(d / "masks" / f"{t:05d}.png"), cv2.IMREAD_GRAYSCALE) > 127
        others = [(frames[s], *chain.to(t, s)) for s in _neighbours(t, len(frames), 1, chain)]
        regions, smooth = find_regions(difference_image(frames[t], others), cfg)
        emap_full = image_energy(frames[t], smooth, cfg.motion_weight)
        grey = cv2.cvtColor(frames[t], cv2.COLOR_BGR2GRAY)
        for reg in regions:
            full = np.zeros((h, w), bool)
            reg.paint(full)
            if not (full & truth).any():
                continue
            line = outline(full)
            sp = spacing_for(reg.area, cfg)
            pts = resample_closed(line, sp)
            t0 = time.perf_counter()
            raw = _fill(pts, (h, w))
            times["raw outline"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            params = SnakeParams.automatic(pts, sp, cfg.alpha, cfg.beta, cfg.corner_angle_deg)
            ours = minimise(pts, emap_full, params, cfg.max_iter).points
            times["dp snake (ours)"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            exact = minimise(pts, emap_full, params, cfg.max_iter, exact=True).points
            times["dp snake, exact passes"].append(time.perf_counter() - t0)
            scores["raw outline"].append(boundary_f(raw, truth))
            scores["dp snake (ours)"].append(boundary_f(_fill(ours, (h, w)), truth))
            scores["dp snake, exact passes"].append(boundary_f(_fill(exact, (h, w)), truth))
            if active_contour is None:
                continue
            t0 = time.perf_counter()
            sk = active_contour(
                cv2.GaussianBlur(grey, (0, 0), 1.0).astype(float) / 255.0,
                pts[:, ::-1],
                alpha=0.01,
                beta=0.1,
                w_edge=1.0,
                gamma=0.01,
                max_num_iter=500,
                boundary_condition="periodic",
            )[:, ::-1]
            times["skimage active_contour"].append(time.perf_counter() - t0)
            scores["skimage active_contour"].append(boundary_f(_fill(sk, (h, w)), truth))
    print(f"snake: {len(scores['raw outline'])} contours of a 384x288 sweep with 2 sprites")
    for k in scores:
        print(
            f"  {k:24s} boundary F {np.mean(scores[k]):.3f}   "
            f"{1000 * np.mean(times[k]):7.1f} ms / contour"
        )


def _corner_error(m_est: np.ndarray, m_true: np.ndarray, w: int, h: int) -> float:
    c = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float).T
    a, b = m_est @ c, m_true @ c
    return float(np.hypot(*(a[:2] / a[2] - b[:2] / b[2])).mean())


def _band_error(m_est: np.ndarray, m_true: np.ndarray, w: int, h: int) -> float:
    xs = np.linspace(w / 2 - w / 32, w / 2 + w / 32, 5)
    ys = np.linspace(0, h - 1, 9)
    p = np.array([[x, y, 1.0] for x in xs for y in ys]).T
    a, b = m_est @ p, m_true @ p
    return float(np.hypot(*(a[:2] / a[2] - b[:2] / b[2])).mean())


def bench_rereg(tmp: Path) -> None:
    """Centre-band motion error against the true motion, on the pairs with objects."""
    for seed in (1, 2):
        d = _sweep(
            tmp,
            f"large{seed}",
            pan_deg=60,
            overlap_deg=0,
            n_sprites=3,
            sprite_max_area_frac=0.3,
            seed=seed,
        )
        truth = load_truth(d)
        frames = [f.image for f in open_frames(d / "frames")]
        motions = _motions(frames)
        h, w = frames[0].shape[:2]
        _, new = find_objects(frames, motions, _focal(motions, w, h))
        touched = [t for t in range(1, len(frames)) if new[t].result is not motions[t].result]
        e0 = [_band_error(motions[t].result.to_prev, truth.to_prev[t], w, h) for t in touched]
        e1 = [_band_error(new[t].result.to_prev, truth.to_prev[t], w, h) for t in touched]
        print(
            f"rereg seed {seed}: {len(touched)} re-registered pairs; centre-band error "
            f"mean {np.mean(e0):.3f} -> {np.mean(e1):.3f} px, "
            f"worst {np.max(e0):.3f} -> {np.max(e1):.3f} px"
        )


def bench_fps(tmp: Path) -> None:
    from dmpano.pipeline import BuildConfig, run_pipeline

    d = _sweep(tmp, "fps", n_sprites=2, seed=1, pan_speed_deg=2.0)
    for on in (False, True, False, True):
        cfg = BuildConfig(objects=ObjectsConfig(enabled=on))
        t0 = time.perf_counter()
        res = run_pipeline(open_frames(d / "frames"), cfg)
        dt = time.perf_counter() - t0
        n = len(res.motions)
        extra = ""
        if on:
            extra = (
                f", objects stage {res.seconds['objects']:.1f} s, {len(res.objects.tracks)} tracks"
            )
        print(f"fps: objects {'on ' if on else 'off'}: {n / dt:.1f} frames/s ({n} frames{extra})")


def bench_stage(tmp: Path, repeats: int = 3) -> None:
    """The stage alone: motions estimated once, ``find_objects`` timed ``repeats`` times
    (best and median reported: other processes share the cores)."""
    for name, n_sprites in (("two walkers", 2), ("no movers", 0)):
        d = _sweep(tmp, f"stage{n_sprites}", n_sprites=n_sprites, seed=1, pan_speed_deg=2.0)
        frames = [f.image for f in open_frames(d / "frames")]
        motions = _motions(frames)
        h, w = frames[0].shape[:2]
        focal = _focal(motions, w, h)
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            res, _ = find_objects(frames, motions, focal)
            times.append(1000 * (time.perf_counter() - t0) / len(frames))
        print(
            f"stage, {name}: {len(frames)} frames {w}x{h}, {res.count} objects; "
            f"ms/frame best {min(times):.1f}, median {np.median(times):.1f}"
        )


def davis_score(seq: str, scale: float = 0.5) -> dict:
    """F-measure of the detected objects against the main object's masks of one DAVIS clip
    (other movers counted apart: :func:`dmpano.dynamic.score.score_main_object`)."""
    frames, masks = read_davis(DAVIS, seq, scale)
    sc = score_main_object(objects_of(frames), masks)
    return {
        "P": round(sc.precision, 3),
        "R": round(sc.recall, 3),
        "F": round(sc.f, 3),
        "other_movers": sc.other,
        "frames": len(frames),
    }


def bench_davis(tmp: Path) -> None:
    for seq in SEQS:
        if (DAVIS / "JPEGImages" / seq).is_dir():
            print(f"davis {seq}: {davis_score(seq)}")


def _subtract(res, frames: list, make) -> tuple[dict, float]:
    """An OpenCV background subtractor run in panorama coordinates, the usual way for a
    turning camera (CDnet's PTZ methods): each frame warped onto the cylinder by the
    build's own cameras, pasted over the build's background panorama (so that what the
    frame does not show stays still), the subtractor's foreground read back into the
    frame. The subtractor starts from that background (learning rate 1 on it), a head
    start dmpano's stage does not get. Returns (t -> (H, W) bool, ms per frame for warp,
    subtraction and read-back)."""
    from dmpano.mosaic.rotations import frame_map

    geo = res.geometry
    cyl, model = geo.cylinder, geo.rotations
    pano = res.panorama
    ph, pw = pano.shape[:2]
    h, w = frames[0].shape[:2]
    pad = w  # a frame across the seam is laid past the right edge
    canvas = np.concatenate([pano, pano[:, :pad]], axis=1)
    sub = make()
    sub.apply(canvas, learningRate=1.0)
    ys, xs = np.mgrid[0:ph, 0 : pw + pad].astype(np.float64)
    dirs = cyl.dirs(np.stack([xs, ys], axis=-1))
    out, spent = {}, 0.0
    for t, img in enumerate(frames):
        if t >= len(model.v):
            break
        t0 = time.perf_counter()
        mx, my = frame_map(cyl, model.v[t], model.focal, w, h)
        # the frame's columns on the padded canvas: past the seam when it straddles it
        if mx.max() - mx.min() > pw / 2:
            mx = np.where(mx < pw / 2, mx + pw, mx)
        x0, x1 = int(max(np.floor(mx.min()), 0)), int(min(np.ceil(mx.max()) + 1, pw + pad))
        y0, y1 = int(max(np.floor(my.min()), 0)), int(min(np.ceil(my.max()) + 1, ph))
        xy, front = model.dirs_to_frame(t, dirs[y0:y1, x0:x1])
        fx, fy = xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32)
        inside = front & (fx >= 0) & (fx <= w - 1) & (fy >= 0) & (fy <= h - 1)
        warped = cv2.remap(img, fx, fy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        view = canvas.copy()
        patch = view[y0:y1, x0:x1]
        patch[inside] = warped[inside]
        fg = sub.apply(view)
        back = cv2.remap(fg, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)
        out[t] = back > 127
        spent += time.perf_counter() - t0
    return out, 1000 * spent / max(len(out), 1)


def bench_subtractors(tmp: Path) -> None:
    """dmpano's stage against OpenCV's MOG2 and KNN subtractors on the same frames and
    cameras, on 384x288 turns (H.264 at 3.5 Mbit/s) with four walkers: the plain turn and
    the same over water and foliage (:mod:`dmpano.synth.textures`), and each with no
    mover; F and IoU against the true masks, the share of pixels flagged where there is
    no mover, ms per frame (dmpano: the objects stage of the build)."""
    from dmpano.pipeline import run_pipeline
    from dmpano.synth.textures import TURN_TEXTURES as boxes

    print("| turn | method | F | IoU | flagged, no mover | ms/frame |")
    print("|---|---|---|---|---|---|")
    for name, textures in (("plain", ()), ("water and foliage", boxes)):
        for sprites in (4, 0):
            d = tmp / f"sub-{len(textures)}-{sprites}"
            if not d.exists():
                cfg = SweepConfig(n_sprites=sprites, seed=7, dynamic_textures=textures)
                write_sweep(bundled_panorama(), d, cfg, video="h264", bitrate="3.5M")
            frames = [f.image for f in open_frames(d / "sweep.mp4")]
            res = run_pipeline(open_frames(d / "sweep.mp4"))
            n, shape = len(res.motions), frames[0].shape[:2]
            ours = {t: res.objects.mask(t, 0) for t in res.objects.frames}
            rows = [("dmpano", ours, 1000 * res.seconds["objects"] / n)]
            for label, make in (
                ("MOG2", lambda: cv2.createBackgroundSubtractorMOG2(detectShadows=False)),
                ("KNN", lambda: cv2.createBackgroundSubtractorKNN(detectShadows=False)),
            ):
                masks, ms = _subtract(res, frames, make)
                rows.append((label, masks, ms))
            what = f"{name}, {'4 walkers' if sprites else 'no mover'}"
            for label, masks, ms in rows:
                f, iou, flagged = sweep_scores(d / "masks", masks.get, n, shape)
                fs = f"{f:.3f} | {iou:.3f}" if sprites else "- | -"
                print(f"| {what} | {label} | {fs} | {100 * flagged:.3f} % | {ms:.1f} |")


def main(argv: list[str]) -> None:
    what = argv[1] if len(argv) > 1 else "all"
    tmp = Path(argv[2]) if len(argv) > 2 else Path(tempfile.mkdtemp(prefix="dmpano-bench-objects-"))
    tmp.mkdir(parents=True, exist_ok=True)
    todo = {
        "snake": bench_snake,
        "rereg": bench_rereg,
        "fps": bench_fps,
        "stage": bench_stage,
        "davis": bench_davis,
        "subtractors": bench_subtractors,
    }
    for name, fn in todo.items():
        if what in (name, "all"):
            fn(tmp)


if __name__ == "__main__":
    main(sys.argv)
