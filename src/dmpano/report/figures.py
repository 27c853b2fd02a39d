"""The report's images: the chosen pairs as the paper's modeling system shows them (§6,
Fig. 10: two successive frames, the block motion vectors over the first, their difference
image), the head-tail match, thumbnails of the outputs, and the motion plots (SVG).

Pair thumbnails are JPEG files in ``BUNDLE/report/`` (so that ``dmpano report`` can
rebuild the page without the source video); the page inlines them.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from dmpano.errors import InputError
from dmpano.io import atomic_write_text, imread, imwrite
from dmpano.mosaic.closure import match_histogram, match_return
from dmpano.motion import MotionConfig, register_pair
from dmpano.motion.debug import diff_image, draw_block_vectors, initial_motion, to_bgr
from dmpano.motion.pair import Prepared, prepare, residual
from dmpano.report.config import ReportConfig
from dmpano.report.data import SERIES

#: folder of the thumbnails inside the bundle
THUMB_DIR = "report"
#: the images of one pair, in the order shown
PAIR_KINDS = ("prev", "cur", "flow", "diff_before", "diff_after")
_INDEX = "index.json"

FrameReader = Callable[[int], np.ndarray]


def resize_to_width(img: np.ndarray, width: int, height: int | None = None) -> np.ndarray:
    """``img`` scaled to fit ``width`` x ``height`` (default a square; aspect kept, never
    enlarged), so that a portrait frame costs no more than a landscape one."""
    h, w = img.shape[:2]
    scale = min(width / w, (width if height is None else height) / h)
    if scale >= 1.0:
        return img
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def _motion_config(manifest: dict) -> MotionConfig:
    """The build's motion configuration (unknown keys of another version dropped)."""
    stored = (manifest["build"].get("config") or {}).get("motion") or {}
    known = MotionConfig().to_dict()
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in stored.items() if k in known}
    try:
        return MotionConfig(**kw)
    except Exception:  # a config this version refuses: the defaults still draw the vectors
        return MotionConfig()


def _mad(ref: Prepared, cur: Prepared, m: np.ndarray | None) -> float | None:
    """Mean absolute grey difference over the overlap after ``m`` (current -> reference),
    as the motion stage measures ``residual_sad``."""
    if m is None:
        return None
    mad, _, _ = residual(ref, cur, m)
    return float(mad) if np.isfinite(mad) else None


def pair_images(
    ref: np.ndarray,
    cur: np.ndarray,
    final: np.ndarray,
    config: MotionConfig,
    thumb_width: int,
    before_is_rejected: bool = False,
    ref_shown: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """The five thumbnails of one pair and their figures.

    The pair is registered again (``register_pair``) for its block vectors and its initial
    match; the "after" difference uses ``final``, the motion the build kept.

    Parameters
    ----------
    ref, cur : ndarray (H, W, 3) uint8
        Reference (previous) and current frame, BGR.
    final : ndarray (3, 3)
        The build's motion current pixel -> reference pixel.
    before_is_rejected : bool
        For a corrected pair: "before" is the match the correction replaced (what a
        registration without the history finds), not the initial block match.
    ref_shown : ndarray, optional
        What to show as the reference (default ``ref``; the closure shows frame E as read,
        ``ref`` being it after histogram specification).

    Returns
    -------
    (dict, dict)
        Kind (see :data:`PAIR_KINDS`) -> BGR thumbnail; ``before`` (label),
        ``residual_before`` / ``residual_after`` (grey levels, None when unknown),
        ``blocks`` and ``inliers`` of the re-registration.
    """
    h, w = ref.shape[:2]
    pref, pcur = prepare(ref, config), prepare(cur, config)
    again = register_pair(pref, pcur, config)
    if before_is_rejected:
        before = again.to_prev if again.ok else None
        label = "the match correction replaced"
    else:
        before = initial_motion(again, w, h)
        label = "initial block match, before refinement"
    shown = ref if ref_shown is None else ref_shown
    small = resize_to_width(to_bgr(shown), thumb_width)
    blank = np.zeros_like(small)
    images = {
        "prev": small,
        "cur": resize_to_width(to_bgr(cur), thumb_width),
        "flow": draw_block_vectors(small, again, (w, h)),
        "diff_before": blank
        if before is None
        else resize_to_width(diff_image(ref, cur, before), thumb_width),
        "diff_after": resize_to_width(diff_image(ref, cur, final), thumb_width),
    }
    weights = (again.diagnostics.get("initial") or {}).get("weights")
    info = {
        "before": label if before is not None else "no initial match",
        "residual_before": _mad(pref, pcur, before),
        "residual_after": _mad(pref, pcur, final),
        "blocks": None if weights is None else len(weights),
        "inliers": None if weights is None else int((np.asarray(weights) > 0.05).sum()),
        "reregistered_status": again.status.value,
    }
    return images, info


class Thumbnails:
    """The thumbnails of ``BUNDLE/report/``: reused when present, made when the frames
    can be read, else reported missing.

    Parameters
    ----------
    root : Path
        The bundle folder (or the writer's temporary folder during a build).
    frames : callable(index) -> ndarray, or None
        Reads an input frame (BGR); None when the source is gone.
    refresh : bool
        Make every thumbnail again even when present.
    """

    def __init__(self, root: Path, frames: FrameReader | None, refresh: bool = False) -> None:
        self.root = Path(root)
        self.dir = self.root / THUMB_DIR
        self.frames = frames
        self.refresh = refresh
        self.index: dict = {"pairs": {}, "closure": None}
        f = self.dir / _INDEX
        if f.is_file() and not refresh:
            with contextlib.suppress(ValueError):  # a damaged index: make the figures again
                self.index.update(json.loads(f.read_text(encoding="utf-8")))
        self._cache: dict[int, np.ndarray] = {}

    def _read(self, index: int) -> np.ndarray:
        if index not in self._cache:
            if len(self._cache) > 8:
                self._cache.clear()
            self._cache[index] = self.frames(index)
        return self._cache[index]

    def _paths(self, stem: str) -> dict[str, str]:
        return {k: f"{THUMB_DIR}/{stem}_{k}.jpg" for k in PAIR_KINDS}

    def _have(self, paths: dict[str, str]) -> bool:
        return not self.refresh and all((self.root / p).is_file() for p in paths.values())

    def _save(self, paths: dict[str, str], images: dict[str, np.ndarray], quality: int) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        for k, p in paths.items():
            imwrite(self.root / p, images[k], [cv2.IMWRITE_JPEG_QUALITY, quality])

    def pair(self, manifest: dict, position: int, config: ReportConfig) -> dict:
        """Thumbnails of pair (position - 1, position): ``images`` (kind -> path) or
        ``missing`` (why), plus the figures of :func:`pair_images`."""
        frames = manifest["frames"]
        entry = frames[position]
        stem = f"pair_{int(entry['index']):05d}"
        paths = self._paths(stem)
        meta = self.index["pairs"].get(str(entry["index"]))
        made_for = {"status": entry["status"], "corrected": bool(entry.get("corrected"))}
        if self._have(paths) and meta is not None and meta.get("made_for") == made_for:
            return {"images": paths, **meta}
        if self.frames is None:
            return {"missing": "the source frames are not available"}
        try:
            # the pair as registered: after a stride, with the frame it was
            # registered to, not the interpolated one before it
            ref = self._read(int(entry.get("registered_to", frames[position - 1]["index"])))
            cur = self._read(int(entry["index"]))
            images, meta = pair_images(
                ref,
                cur,
                np.array(entry.get("to_registered", entry["to_prev"]), np.float64),
                _motion_config(manifest),
                config.thumb_width,
                before_is_rejected=bool(entry.get("corrected")),
            )
        except Exception as exc:  # one unreadable frame costs its figure, not the report
            return {"missing": f"cannot make its images: {' '.join(str(exc).split())}"}
        meta["made_for"] = made_for
        self._save(paths, images, config.jpeg_quality)
        self.index["pairs"][str(entry["index"])] = meta
        return {"images": paths, **meta}

    def closure(self, manifest: dict, config: ReportConfig) -> dict | None:
        """Thumbnails of the head-tail match (frame E against frame 0, as §3.3.1 matches
        them: E after histogram specification to frame 0); None for a partial pan."""
        e = manifest["panorama"]["closure"]["frame"]
        if e is None:
            return None
        paths = self._paths("closure")
        meta = self.index.get("closure")
        made_for = {"frame": int(e), "first": int(manifest["frames"][0]["index"])}
        if self._have(paths) and meta is not None and meta.get("made_for") == made_for:
            return {"images": paths, **meta}
        if self.frames is None:
            return {"missing": "the source frames are not available"}
        try:
            first = self._read(int(manifest["frames"][0]["index"]))
            late = self._read(int(e))
            spec = match_histogram(late, first)
            cfg = _motion_config(manifest)
            # matched as the build matched it (from the features, read as a rotation)
            focal = float(manifest["panorama"]["focal_px"])
            match = match_return(first, late, int(e), [focal], cfg)
            m_e1 = np.eye(3) if match is None else match.m_e1  # frame 0 px -> frame E px
            images, meta = pair_images(spec, first, m_e1, cfg, config.thumb_width, ref_shown=late)
        except Exception as exc:
            return {"missing": f"cannot make its images: {' '.join(str(exc).split())}"}
        meta["made_for"] = made_for
        meta["match_status"] = "no_overlap" if match is None else "ok"
        ok = match is not None and math.isfinite(match.residual_sad)
        meta["match_residual_sad"] = float(match.residual_sad) if ok else None
        self._save(paths, images, config.jpeg_quality)
        self.index["closure"] = meta
        return {"images": paths, **meta}

    def save_index(self) -> None:
        """Write ``report/index.json`` (the figures of the stored thumbnails)."""
        if self.dir.is_dir():
            text = json.dumps(self.index, indent=1, allow_nan=False) + "\n"
            atomic_write_text(self.dir / _INDEX, text)


#: outline colours (BGR) of the frames marked on the panorama, by why they were chosen
MARK_COLOURS = {
    "failed": (40, 40, 198),
    "corrected": (0, 108, 239),
    "worst": (0, 190, 255),
    "closure": (168, 95, 31),
}


def frame_outlines(root: Path, manifest: dict, chosen: list[dict]) -> list[dict]:
    """Where the chosen frames (and the closing frame) lie in the panorama.

    Returns
    -------
    list of dict
        ``index``, ``kind`` (a key of :data:`MARK_COLOURS`), ``centre`` (panorama pixel
        of the frame's centre) and ``outline`` (panorama pixels of the frame's border,
        (K, 2) as lists). Empty when the bundle's geometry cannot be read.
    """
    from dmpano.bundle import Bundle
    from dmpano.geometry import image_centre

    try:
        bundle = Bundle(Path(root), manifest)
        w, h = manifest["source"]["width"], manifest["source"]["height"]
        k = 12
        xs, ys = np.linspace(0, w - 1, k), np.linspace(0, h - 1, k)
        border = np.concatenate(
            [
                np.column_stack([xs, np.zeros(k)]),
                np.column_stack([np.full(k, w - 1.0), ys]),
                np.column_stack([xs[::-1], np.full(k, h - 1.0)]),
                np.column_stack([np.zeros(k), ys[::-1]]),
            ]
        )
        marks = []
        for c in chosen:
            why = " ".join(c["why"])
            kind = next(k for k in ("failed", "corrected", "worst") if k in why)
            marks.append((c["position"], c["index"], kind))
        e = manifest["panorama"]["closure"]["frame"]
        if e is not None:
            pos = [int(f["index"]) for f in manifest["frames"]].index(int(e))
            marks.append((pos, int(e), "closure"))
        out = []
        for t, index, kind in marks:
            centre = bundle.frame_to_panorama(t, np.array([image_centre(w, h)]))[0]
            outline = bundle.frame_to_panorama(t, border)
            out.append(
                {
                    "index": int(index),
                    "kind": kind,
                    "centre": [float(v) for v in centre],
                    "outline": [[float(a), float(b)] for a, b in outline],
                }
            )
        return out
    except Exception:  # a geometry this version cannot read: the thumbnail stays unmarked
        return []


def _draw_outlines(img: np.ndarray, outlines: list[dict], scale: float, width: int) -> None:
    """Draw the outlines (panorama pixels) on the thumbnail ``img`` (``scale`` of it),
    split where they cross the seam of a wrapping panorama (``width`` px)."""
    for o in outlines:
        pts = np.array(o["outline"]) * scale
        colour = MARK_COLOURS[o["kind"]]
        jumps = np.flatnonzero(np.abs(np.diff(pts[:, 0])) > 0.5 * width * scale) + 1
        for run in np.split(pts, jumps):
            if len(run) > 1:
                cv2.polylines(img, [np.round(run).astype(np.int32)], False, colour, 1, cv2.LINE_AA)
        cx, cy = (np.array(o["centre"]) * scale).round().astype(int)
        cv2.putText(
            img,
            str(o["index"]),
            (int(cx) - 8, int(cy)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            colour,
            1,
            cv2.LINE_AA,
        )


def output_thumbnails(
    root: Path, manifest: dict, config: ReportConfig, outlines: list[dict] | None = None
) -> list[dict]:
    """``title``, ``jpeg`` (bytes) or ``missing`` for the bundle's images: the conic mosaic,
    the panorama (with ``outlines`` drawn, see :func:`frame_outlines`), the dynamic mosaic
    and every zoom level (when present)."""
    pano = manifest["panorama"]
    wide = (config.mosaic_width, config.mosaic_width // 4)  # a tall partial pan stays small
    items = [
        ("conic mosaic (§3.2)", pano["mosaic"]["image"], wide),
        ("360° panorama (§3.3)" if pano["wraps"] else "partial panorama", pano["image"], wide),
    ]
    dyn = (manifest.get("objects") or {}).get("dynamic_mosaic")
    if dyn:
        items.append(("dynamic mosaic (§4)", dyn, wide))
    for z in manifest.get("zoom_spots") or []:
        for n, lv in enumerate(z.get("levels") or []):
            if lv.get("image"):
                title = (
                    f"zoom spot {z.get('id')} level {n} (frame {lv.get('frame')}, "
                    f"scale {lv.get('scale', float('nan')):.2f})"
                )
                items.append((title, lv["image"], (config.thumb_width, config.thumb_width)))
    out = []
    for title, name, (width, height) in items:
        try:  # dmpano's imread takes any file name (cv2.imread crashes on non-UTF-8 ones)
            img = imread(Path(root) / name)
        except InputError:
            img = None
        if img is None:
            out.append({"title": title, "file": name, "missing": "file missing or unreadable"})
            continue
        small = resize_to_width(img, width, height)
        if name == pano["image"] and outlines:
            _draw_outlines(small, outlines, small.shape[1] / img.shape[1], img.shape[1])
        ok, buf = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
        out.append({"title": title, "file": name, "jpeg": buf.tobytes() if ok else b""})
    return out


# ---- the plots ------------------------------------------------------------------------


#: the plot's layout, SVG user units (the page scales the whole figure to its width)
_PLOT_W, _PANEL_H, _LEFT, _RIGHT, _GAP, _BOTTOM = 1100, 92, 92, 14, 14, 34


def _nice_ticks(lo: float, hi: float, n: int = 4) -> list[float]:
    """About ``n`` round tick values (1, 2 or 5 times a power of ten apart) in [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        return [lo] if math.isfinite(lo) else []
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + k * step for k in range(int((hi - first) / step + 1e-9) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.6g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def motion_plot_svg(data: dict) -> str:
    """The per-frame plots as one inline SVG element.

    One panel per series of :data:`dmpano.report.data.SERIES` plus an event strip
    (failed pairs, corrections, zoom segments, moving objects), drawn directly as SVG (a
    plotting library cost the report more than a second to import and render). Each
    series' line is the path inside the group with SVG id ``series-<key>``; its vertices
    are the finite values, one per frame, a gap (a new ``M``) where a value is missing.
    """
    from html import escape

    s = data["series"]
    x = np.array(s["index"], dtype=np.float64)
    failed = [f["index"] for f in data["failed"]]
    corrected = data["corrected"]
    zooms = data["zoom_segments"]
    objects = data["object_frames"]
    rows = ["failed", "corrected", "zoom", *[f"object {k}" for k in objects]]
    event_h = max(_PANEL_H * 0.6, 14 * len(rows) + 10)
    height = len(SERIES) * (_PANEL_H + _GAP) + event_h + _BOTTOM
    x0, x1 = (float(x.min()) - 0.5, float(x.max()) + 0.5) if len(x) else (0.0, 1.0)
    left, right = _LEFT, _PLOT_W - _RIGHT

    def sx(v):
        return left + (np.asarray(v, dtype=np.float64) - x0) / (x1 - x0) * (right - left)

    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {_PLOT_W} {height:.0f}" '
        'width="100%" font-family="sans-serif" font-size="10" role="img" '
        'aria-label="per-frame motion parameters">'
    ]
    xticks = _nice_ticks(x0, x1, 10)

    def panel(top: float, h: float) -> None:
        out.append(
            f'<rect x="{left}" y="{top:.1f}" width="{right - left}" height="{h:.1f}" '
            'fill="none" stroke="#999" stroke-width="0.6"/>'
        )
        for t in xticks:
            out.append(
                f'<line x1="{sx(t):.2f}" y1="{top:.1f}" x2="{sx(t):.2f}" y2="{top + h:.1f}" '
                'stroke="#ddd" stroke-width="0.4"/>'
            )
        for a, b in ((z["first"], z["last"]) for z in zooms):
            out.append(
                f'<rect x="{sx(a):.2f}" y="{top:.1f}" width="{sx(b) - sx(a):.2f}" '
                f'height="{h:.1f}" fill="#7b3fa0" fill-opacity="0.12"/>'
            )

    for k, (key, label) in enumerate(SERIES):
        top = k * (_PANEL_H + _GAP) + 4
        y = np.array([np.nan if v is None else v for v in s[key]], dtype=np.float64)
        fin = y[np.isfinite(y)]
        lo, hi = (float(fin.min()), float(fin.max())) if fin.size else (0.0, 1.0)
        if hi - lo < 1e-12:
            lo, hi = lo - 1.0, hi + 1.0
        pad = 0.06 * (hi - lo)
        lo, hi = lo - pad, hi + pad

        def sy(v, top=top, lo=lo, hi=hi):
            return top + _PANEL_H - (np.asarray(v, dtype=np.float64) - lo) / (hi - lo) * _PANEL_H

        panel(top, _PANEL_H)
        for t in _nice_ticks(lo, hi, 3):
            ty = float(sy(t))
            out.append(
                f'<line x1="{left}" y1="{ty:.2f}" x2="{right}" y2="{ty:.2f}" stroke="#eee" '
                f'stroke-width="0.4"/><text x="{left - 4}" y="{ty + 3:.2f}" '
                f'text-anchor="end">{_fmt(t)}</text>'
            )
        out.append(
            f'<text x="12" y="{top + _PANEL_H / 2:.1f}" text-anchor="middle" '
            f'transform="rotate(-90 12 {top + _PANEL_H / 2:.1f})">{escape(label)}</text>'
        )
        for i in failed:
            out.append(
                f'<line x1="{sx(i):.2f}" y1="{top:.1f}" x2="{sx(i):.2f}" '
                f'y2="{top + _PANEL_H:.1f}" stroke="#c62828" stroke-opacity="0.6"/>'
            )
        d, pen = [], "M"
        for xv, yv in zip(sx(x), sy(y), strict=True):
            if not math.isfinite(yv):
                pen = "M"
                continue
            d.append(f"{pen}{xv:.2f} {yv:.2f}")
            pen = "L"
        out.append(
            f'<g id="series-{key}">\n<path d="{" ".join(d)}" fill="none" stroke="#1f5fa8" '
            'stroke-width="0.9"/></g>'
        )
        if key == "residual_sad" and corrected:
            pos = {int(v): j for j, v in enumerate(s["index"])}
            for c in corrected:
                if c in pos and math.isfinite(y[pos[c]]):
                    out.append(
                        f'<circle cx="{sx(c):.2f}" cy="{float(sy(y[pos[c]])):.2f}" r="3" '
                        'fill="none" stroke="#ef6c00"/>'
                    )
    top = len(SERIES) * (_PANEL_H + _GAP) + 4
    panel(top, event_h)

    def row_y(r: int) -> float:
        return top + 8 + r * (event_h - 16) / max(1, len(rows) - 1)

    for r, name in enumerate(rows):
        out.append(
            f'<text x="{left - 4}" y="{row_y(r) + 3:.1f}" text-anchor="end">{escape(name)}</text>'
        )

    def ticks(idx, r: int, colour: str) -> None:
        for i in idx:
            out.append(
                f'<line x1="{sx(i):.2f}" y1="{row_y(r) - 5:.1f}" x2="{sx(i):.2f}" '
                f'y2="{row_y(r) + 5:.1f}" stroke="{colour}" stroke-width="1.5"/>'
            )

    ticks(failed, 0, "#c62828")
    ticks(corrected, 1, "#ef6c00")
    for z in zooms:
        out.append(
            f'<line x1="{sx(z["first"]):.2f}" y1="{row_y(2):.1f}" x2="{sx(z["last"]):.2f}" '
            f'y2="{row_y(2):.1f}" stroke="#7b3fa0" stroke-width="5"/>'
        )
    for r, idx in enumerate(objects.values(), 3):
        ticks(idx or [], r, "#2e7d32")
    base = top + event_h
    for t in xticks:
        out.append(
            f'<text x="{sx(t):.2f}" y="{base + 13:.1f}" text-anchor="middle">{_fmt(t)}</text>'
        )
    out.append(
        f'<text x="{(left + right) / 2:.1f}" y="{base + 28:.1f}" text-anchor="middle">'
        "input frame</text></svg>"
    )
    return "\n".join(out)
