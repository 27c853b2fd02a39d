"""What the report shows, computed from the manifest alone (no images).

Everything here is plain JSON-ready data; the page embeds it as a JSON block
(``<script type="application/json" id="dmpano-report-data">``) next to the plots drawn
from the same numbers, so what is plotted can be checked against the manifest.
"""

from __future__ import annotations

import math
import platform
from collections import Counter
from importlib import metadata

import numpy as np

from dmpano.bundle.manifest import INTERPOLATED, span_words
from dmpano.report.config import ReportConfig

#: the per-frame series plotted, in order: (key, axis label)
SERIES = (
    ("tu", "Tu (px)"),
    ("tv", "Tv (px)"),
    ("alpha_deg", "α (°)"),
    ("s", "s"),
    ("confidence", "confidence"),
    ("residual_sad", "residual (grey)"),
)

#: distributions whose versions the report lists (import name, distribution names)
PACKAGES = (
    ("numpy", ("numpy",)),
    ("opencv", ("opencv-python-headless", "opencv-python", "opencv-contrib-python")),
    ("scipy", ("scipy",)),
    ("rich", ("rich",)),
    ("jsonschema", ("jsonschema",)),
    ("numba", ("numba",)),
)


def _finite(x) -> float | None:
    return float(x) if x is not None and math.isfinite(float(x)) else None


def series(manifest: dict) -> dict:
    """The plotted series over the frames, one value per ``manifest["frames"]`` entry.

    A pair that was not registered (and frame 0, which has no pair) has ``None`` in
    every series: its stored motion is the identity, which plotted would look like a
    stop of the camera.

    Returns
    -------
    dict
        ``index`` (input frame numbers) and one list per key of :data:`SERIES`
        (``alpha_deg``: the rotation α in degrees).
    """
    out: dict[str, list] = {"index": []}
    for key, _ in SERIES:
        out[key] = []
    for f in manifest["frames"]:
        out["index"].append(int(f["index"]))
        ok = f["status"] == "ok"
        p = f["params"]
        values = {
            "tu": p["tu"],
            "tv": p["tv"],
            "alpha_deg": math.degrees(p["alpha"]),
            "s": p["s"],
            "confidence": f["confidence"],
            "residual_sad": f["residual_sad"],
        }
        for key, _ in SERIES:
            out[key].append(_finite(values[key]) if ok else None)
    return out


#: statuses of frames that are not a failed pair: the first, a registered one, and one
#: the frame stride left out (its camera interpolated, see dmpano.cameras.between)
NOT_FAILED = ("ok", "first", INTERPOLATED)


def registered_count(manifest: dict) -> int:
    """How many frames the build registered (the interpolated ones left out)."""
    return sum(f["status"] != INTERPOLATED for f in manifest["frames"])


def failed_pairs(manifest: dict) -> list[dict]:
    """Every pair not registered: ``position``, ``index``, ``status``, ``reason``."""
    return [
        {"position": t, "index": int(f["index"]), "status": f["status"], "reason": f["reason"]}
        for t, f in enumerate(manifest["frames"])
        if f["status"] not in NOT_FAILED
    ]


def corrected_pairs(manifest: dict) -> list[int]:
    """Input frame numbers of the pairs where match correction (Fig. 5) fired."""
    return [int(f["index"]) for f in manifest["frames"] if f.get("corrected")]


def worst_pairs(manifest: dict, k: int) -> list[int]:
    """Positions of the ``k`` registered pairs of largest residual, largest first
    (ties: earlier frame first)."""
    ok = [(t, f["residual_sad"]) for t, f in enumerate(manifest["frames"]) if f["status"] == "ok"]
    ok.sort(key=lambda it: (-it[1], it[0]))
    return [t for t, _ in ok[:k]]


def large_residuals(manifest: dict, ratio: float) -> tuple[float | None, list[int]]:
    """The median residual of the registered pairs and the input frame numbers of those
    above ``ratio`` times it."""
    res = [(int(f["index"]), f["residual_sad"]) for f in manifest["frames"] if f["status"] == "ok"]
    if not res:
        return None, []
    median = float(np.median([r for _, r in res]))
    return median, [i for i, r in res if r > ratio * max(median, 1e-6)]


def choose_frames(manifest: dict, config: ReportConfig) -> list[dict]:
    """The pairs shown with their images, in frame order.

    Returns
    -------
    list of dict
        ``position`` (in ``frames``), ``index`` (input frame number) and ``why`` (list of
        ``"worst residual #k"``, ``"corrected"``, ``"failed: <status>"``).
    """
    why: dict[int, list[str]] = {}
    for rank, t in enumerate(worst_pairs(manifest, config.worst_frames), 1):
        why.setdefault(t, []).append(f"worst residual #{rank}")
    frames = manifest["frames"]
    corrected = [t for t, f in enumerate(frames) if f.get("corrected")]
    for t in corrected[: config.max_corrections]:
        why.setdefault(t, []).append("corrected")
    for f in failed_pairs(manifest)[: config.max_failed]:
        why.setdefault(f["position"], []).append(f"failed: {f['status']}")
    return [{"position": t, "index": int(frames[t]["index"]), "why": why[t]} for t in sorted(why)]


def zoom_segments(manifest: dict) -> list[dict]:
    """``id``, ``first``, ``last`` and the level count of every zoom spot (agreed format)."""
    out = []
    for z in manifest.get("zoom_spots") or []:
        if "first" in z and "last" in z:
            out.append(
                {
                    "id": z.get("id"),
                    "first": int(z["first"]),
                    "last": int(z["last"]),
                    "levels": len(z.get("levels") or []),
                }
            )
    return out


def object_frames(manifest: dict) -> dict[str, list[int]]:
    """Track id (as str) -> sorted input frame numbers where the moving object was found."""
    out = {}
    for tr in (manifest.get("objects") or {}).get("tracks") or []:
        idx = sorted({int(f["index"]) for f in tr.get("frames") or [] if "index" in f})
        out[str(tr.get("id", len(out) + 1))] = idx
    return out


def scaled_without_spot(manifest: dict) -> list[int]:
    """Input frame numbers read as zoomed (a ``zoom_scale`` away from 1) and left out of
    the panorama that no zoom spot's frames take in: the stretches whose scale the images
    did not confirm (:func:`dmpano.multires.zoom.confirm_levels`)."""
    spots = [(int(z["first"]), int(z["last"])) for z in manifest.get("zoom_spots") or []]
    return [
        int(f["index"])
        for f in manifest["frames"]
        if abs(float(f.get("zoom_scale", 1.0)) - 1.0) > 1e-9
        and not f.get("in_panorama", True)
        and not any(a <= f["index"] <= b for a, b in spots)
    ]


def _ranges(indices: list[int]) -> str:
    """``[3, 4, 5, 9]`` -> ``"3-5, 9"`` (at most 12 runs, then ``…``)."""
    runs: list[list[int]] = []
    for i in indices:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    text = [str(a) if a == b else f"{a}-{b}" for a, b in runs[:12]]
    return ", ".join(text) + (", …" if len(runs) > 12 else "")


def problems(manifest: dict, config: ReportConfig) -> list[dict]:
    """The banner: what went wrong and where, worst first.

    Returns
    -------
    list of dict
        ``level`` (``"error"``, ``"warning"``, ``"info"`` or ``"ok"``), ``title``,
        ``detail``. An ``"ok"`` entry alone when nothing is wrong.
    """
    pano = manifest["panorama"]
    pairs = max(0, registered_count(manifest) - 1)
    out = []
    failed = failed_pairs(manifest)
    if failed:
        counts = Counter(f["status"] for f in failed)
        reasons = Counter(f["reason"] for f in failed)
        reason, n = reasons.most_common(1)[0]
        out.append(
            {
                "level": "error",
                "title": f"{len(failed)} of {pairs} pairs failed "
                f"({', '.join(f'{s} {c}' for s, c in sorted(counts.items()))})",
                "detail": f"at frames {_ranges([f['index'] for f in failed])}; their motion was "
                f"bridged from the neighbouring pairs. Most common reason ({n}x): {reason}",
            }
        )
    if not pano["wraps"]:
        out.append(
            {
                "level": "warning",
                "title": f"partial panorama: the pan covers {span_words(pano)}",
                "detail": "no frame returns to frame 0's view, so the circle is not closed, "
                "the panorama does not wrap and its focal length "
                f"({pano['focal_px']:.1f} px) is not measured by a closed turn; it comes "
                f"from {pano.get('focal_source', '')}",
            }
        )
    hidden = int(pano.get("object_only_px") or 0)
    if hidden:
        out.append(
            {
                "level": "warning",
                "title": f"{hidden} panorama pixels were never seen without a moving object",
                "detail": "a mover stayed in front of them in every frame that looked there; "
                "they are filled from the background around them (inpainted), not shown "
                "as seen",
            }
        )
    unzoomed = scaled_without_spot(manifest)
    if unzoomed:
        out.append(
            {
                "level": "warning",
                "title": f"{len(unzoomed)} frames left out of the panorama for a scale change "
                "that no zoom spot shows",
                "detail": f"at frames {_ranges(unzoomed)}: the pairs' scale changed as in a "
                "zoom, but the frames matched against each other did not confirm it (the "
                "camera moved forward or back, or a large mover pulled the motion), so no "
                "zoom spot was made of them",
            }
        )
    median, large = large_residuals(manifest, config.large_residual_ratio)
    if large:
        out.append(
            {
                "level": "warning",
                "title": f"{len(large)} pairs of large residual",
                "detail": f"above {config.large_residual_ratio:g} x the median "
                f"({median:.2f} grey levels) at frames {_ranges(large)}",
            }
        )
    closure = pano["closure"]
    after = closure.get("residual_after_px")
    if pano["wraps"] and after is not None and after > 1.0:
        out.append(
            {
                "level": "warning",
                "title": f"head-tail closure residual {after:.2f} px after rectification",
                "detail": "the seam of the panorama may show a step",
            }
        )
    corrected = corrected_pairs(manifest)
    if corrected:
        out.append(
            {
                "level": "info",
                "title": f"match correction fired on {len(corrected)} pairs",
                "detail": f"at frames {_ranges(corrected)} (re-matched from the average of "
                "the previous motions, Fig. 5)",
            }
        )
    if not any(p["level"] in ("error", "warning") for p in out):
        span = "a full 360° turn" if pano["wraps"] else f"{pano['span_deg']:.0f}°"
        out.insert(
            0,
            {
                "level": "ok",
                "title": "no problem found",
                "detail": f"every one of the {pairs} pairs registered; the panorama covers {span}",
            },
        )
    return out


def versions() -> dict[str, str]:
    """Versions of Python and the main dependencies in the environment writing the report."""
    out = {"python": platform.python_version()}
    for name, dists in PACKAGES:
        for dist in dists:
            try:
                out[name] = metadata.version(dist)
                break
            except metadata.PackageNotFoundError:
                continue
    return out


def stages(manifest: dict) -> list[dict]:
    """``stage``, ``seconds`` and ``peak_rss_mb`` (or None) per recorded build stage."""
    build = manifest["build"]
    secs = build.get("seconds_per_stage", {})
    mem = build.get("peak_rss_mb_per_stage", {}) or {}
    names = list(secs) + [k for k in mem if k not in secs]
    return [{"stage": k, "seconds": secs.get(k), "peak_rss_mb": mem.get(k)} for k in names]
