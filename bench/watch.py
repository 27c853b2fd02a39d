"""Speed, accuracy and memory of ``dmpano watch`` (full-view surveillance), against decoding
alone and against placing every frame by the global search (ORB + RANSAC over the whole
panorama, the usual way to locate an image in a mosaic).

Usage: python bench/watch.py [--work DIR] [--minutes M] [--no-memory]

Inputs: the bundle of a 384x288 sweep of the bundled panorama (as ``tests/test_watch.py``
builds it), then later sweeps from the same spot, lossy H.264 at 2 Mbit/s: ``384x288``
(drifting tilt and roll, uneven pan, a 1.8x zoom-in, two walkers, a change of the scene)
and ``1280x720`` (the same kind, 200 frames); with ``../shared/data`` also the real pair
``winter`` (built) / ``sample-cut`` (watched: another day). For each:

* ``dmpano watch``: a fresh process on the encoded file, start-up, decoding and writing
  the events folder included (wall time);
* decoding alone: ``ffmpeg -f null`` and an OpenCV read loop (the floor);
* ORB + RANSAC every frame: :func:`dmpano.watch.locate.find` on each frame, in-process;
* on the synthetic sweeps, the yaw error and the median reprojection error against the
  truth of both placements.

Memory: a feed of ``--minutes`` (20) minutes, the 384x288 sweep looped through a FIFO by
ffmpeg (MPEG-TS, at the speed the watch reads it), watched with ``--live``; the watch's
resident memory is sampled every 10 s. Prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "videos"
sys.path.insert(0, str(ROOT / "tests"))


def _material(work: Path) -> dict:
    from dmpano.bundle import Bundle
    from dmpano.pipeline import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep
    from test_watch import CHANGE, LATER

    pano = bundled_panorama()
    if not (work / "bundle" / "manifest.json").is_file():
        write_sweep(pano, work / "first", SweepConfig(seed=1), video="h264", force=True)
        build(work / "first" / "sweep.mp4", work / "bundle")
    cases = {
        "384x288": SweepConfig(
            seed=7, start_yaw_deg=100.0, n_sprites=2, scene_change=CHANGE, **LATER
        ),
        "1280x720": SweepConfig(
            **{**LATER, "pan_deg": 150.0},
            width=1280,
            height=720,
            focal_px=1100.0,
            seed=5,
            start_yaw_deg=40.0,
            n_sprites=2,
            supersample=1,
        ),
    }
    out = {"bundle": Bundle.open(work / "bundle"), "sweeps": {}}
    for name, cfg in cases.items():
        d = work / name
        if not (d / "sweep.mp4").is_file():
            write_sweep(pano, d, cfg, video="h264", bitrate="2M" if name == "384x288" else "6M")
        out["sweeps"][name] = d
    return out


def _wall(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def _frames(path: Path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.grab():
        n += 1
    return n


def _opencv_decode(path: Path) -> float:
    code = (
        "import cv2,sys; c=cv2.VideoCapture(sys.argv[1])\n"
        "while True:\n ok,f=c.read()\n if not ok: break"
    )
    return _wall([sys.executable, "-c", code, str(path)])


def _errors(placed: list, a: np.ndarray, truth) -> tuple[float, float]:
    from test_watch import placement_errors

    class Result:
        pass

    r = Result()
    r.size = (truth.width, truth.height)
    r.placed = placed
    yaw, rep = placement_errors(r, a, truth)
    return float(np.nanmax(yaw)), float(np.nanmedian(rep))


def _orb_every_frame(bundle, video: Path):
    """Every frame placed by the global search alone: (placements, seconds)."""
    from dmpano.watch.locate import Reference, find
    from dmpano.watch.run import Placed, _factor, _scaled, _shrink, file_frames

    ref = Reference.from_bundle(bundle)
    ref.features(6000)  # built once, as the watch does
    placed = []
    t0 = time.perf_counter()
    for image, _ in file_frames(video):
        w = image.shape[1]
        k = _factor(w, 2 * ref.frame_size[0])
        got = find(ref, _shrink(image, k), normalise=False)
        cam = None if got.camera is None else _scaled(got.camera, w / (w // k))
        placed.append(Placed(cam, got.gain, got.residual, "found"))
    return placed, time.perf_counter() - t0


def speed(work: Path) -> None:
    from dmpano.bundle import Bundle
    from dmpano.synth.truth import load_truth
    from dmpano.watch.output import EVENTS_NAME
    from test_watch import world_to_bundle

    m = _material(work)
    bundle = m["bundle"]
    rows = []
    clips = [(name, d / "sweep.mp4", bundle.path, d) for name, d in m["sweeps"].items()]
    if SHARED.is_dir():
        real = work / "winter"
        if not (real / "manifest.json").is_file():
            subprocess.run(
                [sys.executable, "-m", "dmpano", "build", str(SHARED / "winter.mp4"), "-o",
                 str(real), "-q", "--force"],
                check=True,
            )  # fmt: skip
        clips.append(("sample-cut (real)", SHARED / "sample-cut.mp4", real, None))
    for name, video, bpath, truth_dir in clips:
        n = _frames(video)
        out = work / f"events-{name.split()[0]}"
        cmd = [sys.executable, "-m", "dmpano", "watch", str(bpath), str(video), "-o", str(out)]
        watch_s = _wall([*cmd, "-q", "--force"])
        ffmpeg_s = _wall(["ffmpeg", "-v", "error", "-i", str(video), "-f", "null", "-"])
        cv_s = _opencv_decode(video)
        doc = json.loads((out / EVENTS_NAME).read_text())
        b = Bundle.open(bpath)
        orb_placed, orb_s = _orb_every_frame(b, video)
        row = {
            "clip": name,
            "frames": n,
            "watch": n / watch_s,
            "ffmpeg": n / ffmpeg_s,
            "opencv": n / cv_s,
            "orb": n / orb_s,
            "placed": doc["placed_frames"],
            "orb_placed": sum(p.camera is not None for p in orb_placed),
            "events": len(doc["events"]),
        }
        if truth_dir is not None:
            from dmpano.watch.locate import Camera
            from dmpano.watch.run import Placed

            a = world_to_bundle(bundle, load_truth(work / "first"))
            truth = load_truth(truth_dir)
            mine = [
                Placed(
                    Camera(np.array(c["rotation"]), c["focal_px"]) if c["placed"] else None,
                    1.0,
                    0.0,
                    "",
                )
                for c in doc["cameras"]
            ]
            row["err"] = _errors(mine, a, truth)
            row["orb_err"] = _errors(orb_placed, a, truth)
        rows.append(row)
    print("| clip | frames | `dmpano watch` (whole process) | decoding alone: ffmpeg / OpenCV "
          "| ORB + RANSAC every frame | frames placed: watch / ORB | yaw error max, median "
          "reprojection: watch / ORB | events |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        err = "no truth"
        if "err" in r:
            (ya, ra), (yb, rb) = r["err"], r["orb_err"]
            err = f"{ya:.3f}° / {ra:.2f} px; {yb:.3f}° / {rb:.2f} px"
        print(
            f"| {r['clip']} | {r['frames']} | {r['watch']:.1f} fps | {r['ffmpeg']:.0f} / "
            f"{r['opencv']:.0f} fps | {r['orb']:.1f} fps | {r['placed']} / {r['orb_placed']} "
            f"| {err} | {r['events']} |"
        )


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def memory(work: Path, minutes: float) -> None:
    """The 384x288 sweep looped for ``minutes`` of video through a FIFO into a live watch;
    its resident memory every 10 s of wall time."""
    m = _material(work)
    video = m["sweeps"]["384x288"] / "sweep.mp4"
    n = _frames(video)
    loops = math.ceil(minutes * 60 * 30 / n)
    with tempfile.TemporaryDirectory(prefix="dmpano-watch-feed-") as tmp:
        fifo = Path(tmp) / "feed.ts"
        os.mkfifo(fifo)
        watch = subprocess.Popen(
            [sys.executable, "-m", "dmpano", "watch", str(m["bundle"].path), str(fifo), "--live",
             "-o", str(Path(tmp) / "events"), "-q"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )  # fmt: skip
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(watch.stdout), daemon=True)
        reader.start()
        feed = subprocess.Popen(
            ["ffmpeg", "-v", "error", "-stream_loop", str(loops - 1), "-i", str(video),
             "-c", "copy", "-f", "mpegts", "-y", str(fifo)],
        )  # fmt: skip
        samples = []
        t0 = time.perf_counter()
        while watch.poll() is None:
            rss = _rss_mb(watch.pid)
            if rss is not None:
                samples.append((time.perf_counter() - t0, rss))
            time.sleep(10)
        feed.wait()
        reader.join(timeout=5)
        total = loops * n
        wall = time.perf_counter() - t0
    print(f"\n{total} frames ({total / 30 / 60:.1f} min at 30 fps) in {wall:.0f} s "
          f"({total / wall:.1f} fps), {len(lines)} event lines")  # fmt: skip
    print("| wall time (s) | feed watched (min) | resident memory (MB) |")
    print("|---|---|---|")
    step = max(1, len(samples) // 12)
    for t, rss in samples[::step] + samples[-1:]:
        print(f"| {t:.0f} | {min(t, wall) / wall * total / 30 / 60:.1f} | {rss:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=None)
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--no-memory", action="store_true")
    ap.add_argument("--only-memory", action="store_true")
    args = ap.parse_args()
    work = args.work or Path(tempfile.gettempdir()) / "dmpano-bench-watch"
    work.mkdir(parents=True, exist_ok=True)
    if not args.only_memory:
        speed(work)
    if not args.no_memory:
        memory(work, args.minutes)


if __name__ == "__main__":
    main()
