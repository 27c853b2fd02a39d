"""What the cameras' solve costs as the video grows: 1, 2 and 4 turns.

Usage: python bench/solve_cost.py [--turns 1 2 4] [--work DIR]

Renders the bundled panorama's sweep (384x288, f = 384, the default wobble and pan
speed; ``pan_deg`` = 360 times the turns, FFV1) and runs
:func:`dmpano.pipeline.run_pipeline` on each (objects off), timing inside the build:

* the whole build and its "closure" stage (the chain, the closing match, the cameras);
* the least-squares solves (:func:`dmpano.mosaic.rotations.build_rotation_model`,
  ``scipy.optimize.least_squares`` with a sparse Jacobian): their count and seconds;
* the pairs and links measured again on the cameras (``remeasure_on_rotation``).

Prints one row per video: frames, links, seconds of each, and per frame.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="bench/solve_cost.py")
    ap.add_argument("--turns", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--work", type=Path)
    a = ap.parse_args(argv)
    import dmpano.pipeline as pl
    from dmpano.io import open_frames
    from dmpano.synth import SweepConfig, bundled_panorama, write_sweep

    work = a.work or Path(tempfile.mkdtemp(prefix="dmpano-solve-"))
    spent = {"solve": 0.0, "solves": 0, "remeasure": 0.0, "remeasures": 0}

    def timed(fn, key):
        """``fn`` adding its seconds to ``spent[key]`` and its calls to ``spent[key + 's']``."""

        def wrapper(*args, **kw):
            t0 = time.perf_counter()
            try:
                return fn(*args, **kw)
            finally:
                spent[key] += time.perf_counter() - t0
                spent[key + "s"] += 1

        return wrapper

    pl.build_rotation_model = timed(pl.build_rotation_model, "solve")
    pl.remeasure_on_rotation = timed(pl.remeasure_on_rotation, "remeasure")
    config = replace(pl.BuildConfig(), objects=replace(pl.BuildConfig().objects, enabled=False))
    print(
        "| turns | frames | links | build s | closure stage s | solves | solve s | remeasure s "
        "| solve ms/frame |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for turns in a.turns:
        d = work / f"turns{turns}"
        if not (d / "sweep.mp4").is_file():
            write_sweep(bundled_panorama(), d, SweepConfig(pan_deg=360.0 * turns), cylinder=False)
        spent.update(solve=0.0, solves=0, remeasure=0.0, remeasures=0)
        links = []
        chain = pl._chain

        def keep_chain(run, motion, _chain=chain, _links=links):
            c = _chain(run, motion)
            _links.append(len(c.links))
            return c

        pl._chain = keep_chain
        t0 = time.perf_counter()
        res = pl.run_pipeline(open_frames(d / "sweep.mp4"), config)
        total = time.perf_counter() - t0
        pl._chain = chain
        n = len(res.motions)
        print(
            f"| {turns} | {n} | {links[0]} | {total:.1f} | {res.seconds['closure']:.2f} | "
            f"{spent['solves']} | {spent['solve']:.2f} | {spent['remeasure']:.2f} | "
            f"{1000 * spent['solve'] / n:.2f} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
