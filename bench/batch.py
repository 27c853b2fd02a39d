"""``dmpano batch`` on Dask against the same builds one after another.

Usage: python bench/batch.py [--sweeps N] [--work DIR] [--objects]

Renders N (default 8) short synthetic sweeps (384x288, f = 384, 100° open pans, tilt and
roll wobble, seeds 1..N, FFV1) from the bundled panorama into ``WORK/in/``, then times,
each as a fresh process (start-up, decoding and the cluster's start included):

1. ``dmpano build`` on every sweep, one after another (the user's shell loop);
2. ``dmpano batch WORK/in`` with ``--workers 1``;
3. ``dmpano batch WORK/in`` with ``--workers 2``.

The builds run with ``--no-objects`` unless ``--objects`` is given (the sweeps have no
movers). Prints the wall time, the speed-up against the serial loop and the peak
resident memory of one build process (serial: the largest child's max RSS; batch: the
largest ``worker_peak_mb`` of ``batch.json``, a worker's peak over all the builds it
ran), and checks that every batch built every sweep.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _dmpano(*args: str) -> list[str]:
    return [sys.executable, "-m", "dmpano", *args]


def render(work: Path, n: int) -> Path:
    src = work / "in"
    src.mkdir(parents=True, exist_ok=True)
    for i in range(1, n + 1):
        video = src / f"pan{i:02d}.mp4"
        if video.is_file():
            continue
        sweep = work / f"sweep{i:02d}"
        subprocess.run(
            [
                *_dmpano("synth", "bundled", "-o", str(sweep), "--pan", "100", "--overlap", "0"),
                "--seed",
                str(i),
                "--force",
                "--quiet",
            ],
            check=True,
        )
        shutil.copy(sweep / "sweep.mp4", video)
    return src


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="bench/batch.py")
    ap.add_argument("--sweeps", type=int, default=8)
    ap.add_argument("--work", type=Path)
    ap.add_argument("--objects", action="store_true", help="keep the moving-object stage on")
    a = ap.parse_args(argv)
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-bench-batch-"))
    src = render(work, a.sweeps)
    videos = sorted(src.glob("*.mp4"))
    extra = [] if a.objects else ["--no-objects"]
    rows = []

    out = work / "serial"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    t0 = time.perf_counter()
    for v in videos:
        subprocess.run(
            _dmpano("build", str(v), "-o", str(out / v.stem), "--quiet", *extra), check=True
        )
    serial = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
    rows.append(("dmpano build, one after another", serial, peak, len(videos)))

    for workers in (1, 2):
        out = work / f"batch{workers}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        subprocess.run(
            [
                *_dmpano("batch", str(src), "-o", str(out), "--workers", str(workers)),
                "--quiet",
                "--no-site",
                *extra,
            ],
            check=True,
        )
        secs = time.perf_counter() - t0
        recs = json.loads((out / "batch.json").read_text())["inputs"]
        built = sum(r["status"] == "built" for r in recs)
        peak = max(r["worker_peak_mb"] or 0.0 for r in recs)
        rows.append((f"dmpano batch --workers {workers}", secs, peak, built))

    print(f"{len(videos)} sweeps 384x288 (100° pans), {' '.join(extra) or 'objects on'}")
    print("| run | seconds | speed-up | peak MB per build process | built |")
    print("|---|---|---|---|---|")
    for name, secs, peak, built in rows:
        print(f"| {name} | {secs:.1f} | {serial / secs:.2f}x | {peak:.0f} | {built} |")
    ok = all(r[3] == len(videos) for r in rows)
    print("every sweep built" if ok else "MISSED: a sweep was not built")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
