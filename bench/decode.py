"""How fast ``dmpano decode`` rebuilds a video from its ``.dmpv``, at 384x288 and 1280x720.

Usage: python bench/decode.py [--work DIR]

For each size: a synthetic sweep of the bundled panorama (a full turn at 384x288, 157
frames; a 120° pan at 1280x720, 60 frames), built once, encoded at quality 50 (the fitted
panorama, the default). Then, each timed three times and the best kept:

* ``frames/s in process``: reading the file and rendering every frame (what a player
  embedding :func:`dmpano.coding.codec.frames` gets);
* ``dmpano decode -o out.mp4``: the whole command in a fresh process, start-up and the
  output's H.264 coding (CRF 12) included;
* ``dmpano decode -o folder``: the same writing PNG frames.

Also prints the encode time and the file's bytes.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _best(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> int:
    from dmpano.coding.codec import encode_file, frames, read_stream
    from dmpano.pipeline import build
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    ap = argparse.ArgumentParser(prog="bench/decode.py")
    ap.add_argument("--work", type=Path)
    a = ap.parse_args()
    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-decode-"))
    cases = {
        "384x288": SweepConfig(width=384, height=288, focal_px=384.0, pan_speed_deg=2.5, seed=5),
        "1280x720": SweepConfig(
            width=1280,
            height=720,
            focal_px=1100.0,
            pan_speed_deg=2.0,
            pan_deg=120.0,
            overlap_deg=0.0,
            seed=5,
        ),
    }
    print("| frames | size | bytes | encode (s) | frames/s in process "
          "| `dmpano decode -o out.mp4` (s, frames/s) | `-o folder` (s, frames/s) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, cfg in cases.items():
        d = work / name
        if not (d / "sweep" / "sweep.mp4").is_file():
            write_sweep(bundled_panorama(), d / "sweep", cfg, cylinder=False)
        bundle_dir = d / "bundle"
        if not bundle_dir.is_dir():
            build(d / "sweep" / "sweep.mp4", bundle_dir)
        from dmpano.bundle import Bundle

        bundle = Bundle.open(bundle_dir)
        clip = d / "clip.dmpv"
        t0 = time.perf_counter()
        encode_file(bundle, clip, 50)
        enc = time.perf_counter() - t0
        n = len(bundle.manifest["frames"])
        inproc = _best(lambda clip=clip: sum(1 for _ in frames(read_stream(clip))))

        def run(*out, clip=clip):
            proc = subprocess.run(
                [sys.executable, "-m", "dmpano", "decode", str(clip), "-o", *out, "-q"],
                capture_output=True,
                text=True,
            )
            if proc.returncode != 0:
                raise SystemExit(proc.stderr)

        mp4 = d / "out.mp4"
        whole = _best(lambda mp4=mp4: run(str(mp4)))
        folder = d / "frames"

        def to_folder(folder=folder):
            shutil.rmtree(folder, ignore_errors=True)
            run(str(folder))

        pngs = _best(to_folder)
        row = f"| {n} | {name} | {clip.stat().st_size:,} | {enc:.1f} | {n / inproc:.0f} "
        row += f"| {whole:.2f}, {n / whole:.0f} | {pngs:.2f}, {n / pngs:.0f} |"
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
