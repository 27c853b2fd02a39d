"""Bjøntegaard delta rate (VCEG-M33; the piecewise-cubic variant of JCTVC-K0175): the mean
difference in bit rate between two rate-distortion curves at equal quality.

Each curve's log rate is interpolated as a function of its PSNR by a monotone piecewise
cubic (SciPy's PCHIP, as the later common test conditions use instead of the original
cubic fit), both are integrated over the PSNR range they share, and the mean difference
of the log rates gives the rate ratio: ``BD-rate = exp(mean(ln R_test - ln R_ref)) - 1``
(negative: the test codec needs fewer bits).
"""

from __future__ import annotations

import numpy as np

from dmpano.errors import check_param


def bd_rate(ref_rate, ref_psnr, test_rate, test_psnr) -> float:
    """BD-rate of ``test`` against ``ref`` (a fraction: -0.2 is 20 % fewer bits).

    Parameters
    ----------
    ref_rate, test_rate : array_like, shape (K,)
        Rates (bytes or bits, any unit shared by both curves), K >= 2 points each.
    ref_psnr, test_psnr : array_like, shape (K,)
        The PSNR (dB) of each point.

    Returns
    -------
    float
        NaN when the two curves share no PSNR range.
    """
    from scipy.interpolate import PchipInterpolator

    curves = []
    for rate, psnr, name in ((ref_rate, ref_psnr, "ref"), (test_rate, test_psnr, "test")):
        r = np.asarray(rate, dtype=np.float64)
        q = np.asarray(psnr, dtype=np.float64)
        check_param(
            r.ndim == 1 and r.shape == q.shape and len(r) >= 2 and (r > 0).all(),
            f"{name}_rate",
            "at least 2 positive rates, one per PSNR",
            rate,
        )
        order = np.argsort(q)
        q, lr = q[order], np.log(r[order])
        keep = np.concatenate([[True], np.diff(q) > 1e-9])  # PCHIP needs increasing x
        curves.append((q[keep], lr[keep]))
    lo = max(c[0][0] for c in curves)
    hi = min(c[0][-1] for c in curves)
    if hi <= lo:
        return float("nan")
    means = []
    for q, lr in curves:
        f = PchipInterpolator(q, lr)
        means.append(float(f.integrate(lo, hi)) / (hi - lo))
    return float(np.exp(means[1] - means[0]) - 1.0)
