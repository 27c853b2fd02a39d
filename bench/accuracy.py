"""Score a ``motion.json`` against the truth of a synthetic sweep (the last step of `make demo`).

Usage: python bench/accuracy.py SWEEP_DIR MOTION_JSON
Exits non-zero when the registration targets (mean <= 0.1 px, p95 <= 0.3 px, max <= 3 px)
are missed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from dmpano.motion.score import score_motion_json
from dmpano.synth.truth import load_truth


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    truth = load_truth(Path(argv[0]))
    doc = json.loads(Path(argv[1]).read_text())
    score = score_motion_json(doc, truth.to_prev, truth.width, truth.height)
    ok = score.meets()
    print(f"registration vs truth (central band): {score.summary()} -> {'OK' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
