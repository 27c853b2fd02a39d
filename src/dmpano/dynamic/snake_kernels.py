"""The DP snake's passes compiled (:mod:`dmpano.dynamic.snake`): imported on first use, so
that the commands without a contour start without Numba; the machine code is cached
beside the module after the first build.

Coordinates are pixel (x, y), the origin at the centre of the top-left pixel.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def bilinear(img, x, y):
    """The float32 image ``img`` (H, W) at (x, y), bilinear, the point clamped to it
    (as :func:`dmpano.dynamic.snake.sample`)."""
    h, w = img.shape
    x = min(max(x, 0.0), w - 1.0)
    y = min(max(y, 0.0), h - 1.0)
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    top = np.float64(img[y0, x0]) * (1.0 - fx) + np.float64(img[y0, x1]) * fx
    bottom = np.float64(img[y1, x0]) * (1.0 - fx) + np.float64(img[y1, x1]) * fx
    return top * (1.0 - fy) + bottom * fy


@njit(cache=True, nogil=True)
def energy(px, py, emap, beta, alpha, d):
    """The closed contour's energy (:func:`dmpano.dynamic.snake.contour_energy`), points
    ``px``, ``py`` (n,) float64."""
    n = px.shape[0]
    inv = 1.0 / (d * d)
    total = 0.0
    for i in range(n):
        a, c = (i - 1) % n, (i + 1) % n
        g = np.hypot(px[i] - px[a], py[i] - py[a]) - d
        sx = px[a] - 2.0 * px[i] + px[c]
        sy = py[a] - 2.0 * py[i] + py[c]
        total += bilinear(emap, px[i], py[i]) + alpha * g * g * inv
        total += beta[i] * (sx * sx + sy * sy) * inv
    return total


@njit(cache=True, nogil=True)
def dp_held(unary, cx, cy, beta, alpha, d, held):
    """The exact minimum over a closed contour's candidates (n, m) with points 0 and 1
    held at candidate ``held`` (Amini et al.'s recursion, ``S[p, q]`` the least energy of
    points 0..i with (x_{i-1}, x_i) = (p, q)). Returns the choice (n,) and its energy."""
    n, m = unary.shape
    inv = 1.0 / (d * d)
    a = held
    S = np.full((m, m), np.inf)
    g = np.hypot(cx[1, a] - cx[0, a], cy[1, a] - cy[0, a]) - d
    S[a, a] = unary[0, a] + unary[1, a] + alpha * g * g * inv
    nxt = np.empty_like(S)
    back = np.zeros((n, m, m), np.int64)
    for i in range(2, n):
        j = i - 1
        for q in range(m):
            for r in range(m):
                best, arg = np.inf, 0
                for p in range(m):
                    if S[p, q] < np.inf:  # curvature at point i-1
                        sx = cx[j - 1, p] - 2.0 * cx[j, q] + cx[i, r]
                        sy = cy[j - 1, p] - 2.0 * cy[j, q] + cy[i, r]
                        v = S[p, q] + beta[j] * (sx * sx + sy * sy) * inv
                        if v < best:
                            best, arg = v, p
                g = np.hypot(cx[i, r] - cx[j, q], cy[i, r] - cy[j, q]) - d
                nxt[q, r] = best + alpha * g * g * inv + unary[i, r]
                back[i, q, r] = arg
        S, nxt = nxt, S
    # closing: the curvature at x_{n-1} and x_0, the continuity from x_{n-1} to x_0
    best, bp, bq = np.inf, 0, 0
    for p in range(m):
        for q in range(m):
            if S[p, q] < np.inf:
                sx = cx[n - 2, p] - 2.0 * cx[n - 1, q] + cx[0, a]
                sy = cy[n - 2, p] - 2.0 * cy[n - 1, q] + cy[0, a]
                v = S[p, q] + beta[n - 1] * (sx * sx + sy * sy) * inv
                g = np.hypot(cx[0, a] - cx[n - 1, q], cy[0, a] - cy[n - 1, q]) - d
                v += alpha * g * g * inv
                sx = cx[n - 1, q] - 2.0 * cx[0, a] + cx[1, a]
                sy = cy[n - 1, q] - 2.0 * cy[0, a] + cy[1, a]
                v += beta[0] * (sx * sx + sy * sy) * inv
                if v < best:
                    best, bp, bq = v, p, q
    x = np.empty(n, np.int64)
    x[n - 1], x[n - 2] = bq, bp
    for i in range(n - 1, 1, -1):
        x[i - 2] = back[i, x[i - 1], x[i]]
    return x, best


@njit(cache=True, nogil=True)
def minimise_held(p, emap, beta, alpha, d, r, max_iter):
    """:func:`dmpano.dynamic.snake.minimise`'s held passes: each pass moves every point to
    one of ``2 r + 1`` positions along its normal (clamped to the map), two consecutive
    points held, the pair held half the contour further on each pass; done when two
    passes in a row move no point. Returns (points (n, 2), energies, passes, converged)."""
    n = p.shape[0]
    m = 2 * r + 1
    h, w = emap.shape
    p = p.copy()
    energies = np.empty(max_iter + 1)
    energies[0] = energy(p[:, 0], p[:, 1], emap, beta, alpha, d)
    ne = 1
    candx, candy = np.empty((n, m)), np.empty((n, m))
    cx, cy, un, be = np.empty((n, m)), np.empty((n, m)), np.empty((n, m)), np.empty(n)
    it, still, converged = 0, 0, False
    while it < max_iter:
        for i in range(n):
            tx = p[(i + 1) % n, 0] - p[(i - 1) % n, 0]
            ty = p[(i + 1) % n, 1] - p[(i - 1) % n, 1]
            length = max(np.hypot(tx, ty), 1e-9)
            nx, ny = ty / length, -tx / length
            for k in range(m):
                candx[i, k] = min(max(p[i, 0] + (k - r) * nx, 0.0), w - 1.0)
                candy[i, k] = min(max(p[i, 1] + (k - r) * ny, 0.0), h - 1.0)
            candx[i, r], candy[i, r] = p[i, 0], p[i, 1]  # the energy cannot rise
        start = (it * (n // 2)) % n
        for k in range(n):
            i = (start + k) % n
            be[k] = beta[i]
            for c in range(m):
                cx[k, c], cy[k, c] = candx[i, c], candy[i, c]
                un[k, c] = bilinear(emap, candx[i, c], candy[i, c])
        x, e = dp_held(un, cx, cy, be, alpha, d, r)
        it += 1
        moved = False
        for k in range(n):
            if x[k] != r:
                moved = True
        if not moved or e >= energies[ne - 1]:
            still += 1
            if still >= 2:
                converged = True
                break
            continue
        still = 0
        for k in range(n):
            i = (start + k) % n
            p[i, 0], p[i, 1] = cx[k, x[k]], cy[k, x[k]]
        energies[ne] = e
        ne += 1
    return p, energies[:ne], it, converged
