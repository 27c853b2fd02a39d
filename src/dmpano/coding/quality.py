"""How close rebuilt frames are to the source: Y-PSNR and SSIM (on the luma, Gaussian
window of sigma 1.5, as Wang et al. 2004), over every frame."""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np


def luma(frame: np.ndarray) -> np.ndarray:
    """BT.601 luma (H, W) float64 of a BGR uint8 frame (H, W, 3)."""
    return cv2.cvtColor(frame, cv2.COLOR_BGR2YCrCb)[..., 0].astype(np.float64)


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """Mean SSIM of two luma images (H, W) float64 in 0-255."""
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(x):
        return cv2.GaussianBlur(x, (11, 11), 1.5)

    ma, mb = blur(a), blur(b)
    va, vb, cov = blur(a * a) - ma * ma, blur(b * b) - mb * mb, blur(a * b) - ma * mb
    num = (2 * ma * mb + c1) * (2 * cov + c2)
    den = (ma * ma + mb * mb + c1) * (va + vb + c2)
    return float((num / den).mean())


def score_frames(ours: Iterable[np.ndarray], truth: Iterable[np.ndarray]) -> tuple[float, float]:
    """(Y-PSNR in dB over all frames' pooled squared error, mean SSIM) of two sequences."""
    sq, count, ssims = 0.0, 0, []
    for a, b in zip(ours, truth, strict=True):
        ya, yb = luma(a), luma(b)
        sq += float(((ya - yb) ** 2).sum())
        count += ya.size
        ssims.append(ssim(ya, yb))
    mse = sq / max(count, 1)
    psnr = float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)
    return float(psnr), float(np.mean(ssims)) if ssims else float("nan")


def compare_to_source(rebuilt: Iterable[np.ndarray], bundle) -> tuple[float, float] | None:
    """Score the rebuilt frames against the bundle's source (None when it cannot be read)."""
    from dmpano.coding.codec import source_frames

    truth, _ = source_frames(bundle)
    return None if truth is None else score_frames(rebuilt, truth)
