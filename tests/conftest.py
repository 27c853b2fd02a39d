"""Shared fixtures: paths to the real test material beside the project, small textures."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
BUNDLED = ROOT / "src" / "dmpano" / "data" / "examplepano.jpg"


def shared_path(*parts: str) -> Path:
    """A path under ../shared/data, skipping the test with a reason when it is absent."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} not present (the real test material lives beside the project)")
    return p


@pytest.fixture(scope="session")
def texture() -> np.ndarray:
    """A 600x800 BGR crop of the bundled panorama (rich natural texture)."""
    img = cv2.imread(str(BUNDLED))
    if img is None:
        pytest.skip("bundled panorama missing")
    small = cv2.resize(img, (2048, 1024), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small[250:850, 400:1200])
