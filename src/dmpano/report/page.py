"""The HTML of ``report.html``: one self-contained page (inline CSS, SVG and JPEG data
URIs; no script runs, nothing is fetched)."""

from __future__ import annotations

import base64
import json
import math
from html import escape
from pathlib import Path

from dmpano.report.data import NOT_FAILED, registered_count

_CSS = """
body{font:14px/1.45 system-ui,sans-serif;margin:0 auto;max-width:1240px;padding:12px 20px;
color:#222;background:#fafafa}
h1{font-size:22px;margin:8px 0 2px}h2{font-size:18px;margin:26px 0 8px;border-bottom:1px solid
#ccc}h3{font-size:15px;margin:14px 0 6px}
.sub{color:#666;margin:0 0 10px}
.banner{border-radius:5px;padding:8px 12px;margin:6px 0;border-left:6px solid}
.banner b{display:block}
.error{background:#fdecea;border-color:#c62828}.warning{background:#fff4e0;border-color:#ef6c00}
.info{background:#e8f1fb;border-color:#1f5fa8}.ok{background:#e8f5e9;border-color:#2e7d32}
table{border-collapse:collapse;margin:4px 0}td,th{border:1px solid #ddd;padding:2px 8px;
text-align:left;vertical-align:top}th{background:#eee}td.num{text-align:right;
font-variant-numeric:tabular-nums}
.pair{background:#fff;border:1px solid #ddd;border-radius:5px;padding:6px 10px;margin:10px 0}
.imgs{display:grid;grid-template-columns:repeat(5,1fr);gap:6px}.imgs figure{margin:0}
.imgs figcaption{font-size:11px;color:#555}
.imgs img{display:block;width:100%;height:auto;border:1px solid #ccc}
.wide img{max-width:100%;height:auto;border:1px solid #ccc;display:block}
.muted{color:#777}.plot svg{max-width:100%;height:auto;background:#fff}
code{font-size:12px}
"""

_CAPTIONS = {
    "prev": "reference (previous frame)",
    "cur": "current frame",
    "flow": "block motion vectors (green kept, red rejected)",
    "diff_before": "|difference| ×3, before",
    "diff_after": "|difference| ×3, after",
}

_CLOSURE_CAPTIONS = {
    "prev": "frame E (the closing frame)",
    "cur": "frame 0",
    "flow": "block motion vectors over E (green kept, red rejected)",
    "diff_before": "|E − frame 0| ×3, initial match",
    "diff_after": "|E − frame 0| ×3, refined M_E1",
}


def _frames_row(manifest: dict) -> str:
    """The frames, and how many were registered when the frame stride left some out."""
    n, k = len(manifest["frames"]), registered_count(manifest)
    if k == n:
        return str(n)
    return f"{n} ({k} registered; the frame stride gave the other {n - k} interpolated cameras)"


def _fmt(x, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return escape(str(x))


def _img(data: bytes, alt: str) -> str:
    b64 = base64.b64encode(data).decode("ascii")
    return f'<img alt="{escape(alt)}" src="data:image/jpeg;base64,{b64}">'


def _rows(pairs) -> str:
    return "".join(f"<tr><th>{escape(k)}</th><td>{v}</td></tr>" for k, v in pairs)


def _pair_block(
    root: Path, entry: dict, fig: dict, headline: str, anchor: str, captions: dict | None = None
) -> str:
    p = entry.get("params")
    facts = (
        f"status <b>{escape(entry['status'])}</b>"
        + (f" ({escape(entry['reason'])})" if entry.get("reason") else "")
        + f" · residual {_fmt(entry['residual_sad'])}"
        + ("" if entry.get("confidence") is None else f" · confidence {_fmt(entry['confidence'])}")
        + (
            ""
            if p is None
            else f" · Tu {_fmt(p['tu'], 2)} Tv {_fmt(p['tv'], 2)} "
            f"α {_fmt(math.degrees(p['alpha']), 3)}° s {_fmt(p['s'], 4)}"
        )
        + (" · <b>corrected</b>" if entry.get("corrected") else "")
    )
    out = [
        f'<div class="pair" id="{anchor}" data-index="{int(entry["index"])}">',
        f"<h3>{headline}</h3><div>{facts}</div>",
    ]
    if "missing" in fig:
        out.append(f'<p class="muted">images not available: {escape(fig["missing"])}</p>')
    else:
        before = escape(fig.get("before", ""))
        after = "the build's motion"
        if entry["status"] not in NOT_FAILED:
            after = "the stored identity (not registered)"
        out.append(
            f'<div class="muted">difference before: {before}, mean '
            f"{_fmt(fig.get('residual_before'), 2)}; after: {after}, mean "
            f"{_fmt(fig.get('residual_after'), 2)} grey levels"
            + (
                f"; {fig['inliers']} of {fig['blocks']} blocks kept"
                if fig.get("blocks") is not None
                else ""
            )
            + "</div>"
        )
        out.append('<div class="imgs">')
        for kind, rel in fig["images"].items():
            data = (root / rel).read_bytes()
            caption = (captions or _CAPTIONS)[kind]
            out.append(f"<figure>{_img(data, kind)}<figcaption>{caption}</figcaption></figure>")
        out.append("</div>")
    out.append("</div>")
    return "".join(out)


def render(
    root: Path,
    manifest: dict,
    data: dict,
    svg: str,
    pair_figs: dict[int, dict],
    closure_fig: dict | None,
    outputs: list[dict],
    frames_note: str | None,
) -> str:
    """The whole page (see :func:`dmpano.report.write_report`)."""
    src = manifest["source"]
    pano = manifest["panorama"]
    build = manifest["build"]
    frames = manifest["frames"]
    closure = pano["closure"]
    h = []
    h.append('<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">')
    h.append('<meta name="viewport" content="width=device-width, initial-scale=1">')
    name = Path(str(src["path"])).name
    h.append(f"<title>dmpano report — {escape(name)}</title><style>{_CSS}</style></head><body>")
    h.append(f"<h1>dmpano build report — {escape(name)}</h1>")
    h.append(
        f'<p class="sub">{escape(str(src["path"]))} · built {escape(build["created"])} by dmpano '
        f"{escape(build['dmpano_version'])}</p>"
    )
    # the banner: what went wrong, and where
    h.append('<section id="problems">')
    for p in data["problems"]:
        h.append(
            f'<div class="banner {p["level"]}" data-level="{p["level"]}"><b>{escape(p["title"])}'
            f"</b>{escape(p['detail'])}</div>"
        )
    h.append("</section>")
    ok = sum(f["status"] == "ok" for f in frames)
    sel = f"start {src.get('start', 0)}, stop {_fmt(src.get('stop'))}, step {src.get('step', 1)}"
    h.append('<h2>Summary</h2><table id="summary">')
    h.append(
        _rows(
            [
                (
                    "source",
                    f"{escape(str(src.get('kind', '')))} {src['width']}x{src['height']}"
                    f" at {_fmt(float(src['fps']), 2)} fps; {escape(sel)}",
                ),
                ("frames", _frames_row(manifest)),
                ("pairs registered", f"{ok} of {max(0, registered_count(manifest) - 1)}"),
                ("corrected pairs", str(len(data["corrected"]))),
                (
                    "panorama",
                    f"{pano['width']} x {pano['height']} px, "
                    + ("wraps (360°)" if pano["wraps"] else f"partial, {pano['span_deg']:.1f}°"),
                ),
                (
                    "focal length",
                    f"{_fmt(pano['focal_px'], 1)} px ({escape(pano.get('focal_source', ''))})",
                ),
                ("projection", escape((pano.get("projection") or {}).get("kind", "cone"))),
                ("moving objects", f"{len(data['object_frames'])} tracks"),
                ("zoom spots", str(len(data["zoom_segments"]))),
            ]
        )
    )
    h.append("</table>")
    # plots over the frames
    h.append(
        '<h2>Motion over the frames</h2><p class="muted">θ = (Tu, Tv, α, s) of each '
        "pair (current → previous frame, §2.2), its confidence (eq. 8) and residual "
        "(mean absolute grey difference after registration). Red lines: failed pairs; "
        "orange circles: match correction; purple bands: zoom segments; green ticks: "
        "frames with a moving object.</p>"
    )
    h.append(f'<div class="plot" id="motion-plot">{svg}</div>')
    # failed pairs, corrections
    h.append(f"<h2>Failed pairs ({len(data['failed'])})</h2>")
    if data["failed"]:
        h.append('<table id="failed-pairs"><tr><th>frame</th><th>status</th><th>reason</th></tr>')
        for f in data["failed"]:
            h.append(
                f'<tr><td class="num">{f["index"]}</td><td>{escape(f["status"])}</td>'
                f"<td>{escape(f['reason'])}</td></tr>"
            )
        h.append("</table>")
    else:
        h.append('<p class="muted">none</p>')
    h.append(f"<h2>Match corrections ({len(data['corrected'])})</h2>")
    h.append(f'<p id="corrections">{", ".join(map(str, data["corrected"])) or "none"}</p>')
    # the chosen pairs
    h.append("<h2>Frames worth a look</h2>")
    h.append(
        '<p class="muted">Like the paper\'s modeling system (§6): the two successive '
        "frames, the block motion vectors over the first, the difference images "
        "(×3) before and after. Chosen: the worst residuals, the corrections and the "
        "failures (capped; all are listed above).</p>"
    )
    if frames_note:
        h.append(f'<div class="banner warning" id="frames-note">{escape(frames_note)}</div>')
    for c in data["chosen"]:
        entry = frames[c["position"]]
        why = escape(", ".join(c["why"]))
        headline = f'frame {c["index"]} <span class="muted">({why})</span>'
        h.append(_pair_block(root, entry, pair_figs[c["position"]], headline, f"pair-{c['index']}"))
    # the head-tail closure
    h.append('<h2 id="closure-title">Head-tail closure (§3.3)</h2><section id="closure">')
    cone = pano.get("cone")
    proj = pano.get("projection") or {"kind": "cone" if cone else "mosaic"}
    rows = [
        ("closing frame", _fmt(closure["frame"])),
        ("match residual (grey levels)", _fmt(closure.get("residual_sad"), 2)),
        (
            "closure residual before rectification (px)",
            f'<span id="closure-before">{_fmt(closure.get("residual_before_px"), 2)}</span>',
        ),
        (
            "closure residual after rectification (px)",
            f'<span id="closure-after">{_fmt(closure.get("residual_after_px"), 2)}</span>',
        ),
    ]
    rows += [(f"projection: {k}", _fmt(v, 4)) for k, v in proj.items()]
    if cone:
        rows += [(f"cone: {k}", escape(json.dumps(v))) for k, v in cone.items()]
    h.append(f'<table id="closure-table">{_rows(rows)}</table>')
    if closure["frame"] is None:
        h.append(
            '<p class="muted">no closing frame: the pan never returns to frame 0\'s '
            "view (a partial panorama).</p>"
        )
    elif closure_fig is not None:
        entry = {
            "index": closure["frame"],
            "status": closure_fig.get("match_status", "ok"),
            "reason": "",
            "residual_sad": closure_fig.get("match_residual_sad"),
        }
        fig = dict(closure_fig)
        h.append(
            '<p class="muted">Frame E (left, as read) matched to frame 0 (second) after '
            "histogram specification, as the closure search does; the differences are E "
            "against frame 0 warped by the initial match and by the refined M<sub>E1</sub> "
            "(eq. 22).</p>"
        )
        h.append(
            _pair_block(
                root,
                entry,
                fig,
                f"frame {closure['frame']} against frame 0",
                "closure-pair",
                _CLOSURE_CAPTIONS,
            )
        )
    h.append("</section>")
    # the outputs
    h.append('<h2>Outputs</h2><section id="outputs">')
    for o in outputs:
        body = (
            f'<p class="muted">{escape(o["missing"])}</p>'
            if "missing" in o
            else f'<div class="wide">{_img(o["jpeg"], o["title"])}</div>'
        )
        if o["file"] == pano["image"] and data.get("panorama_marks"):
            body += (
                '<p class="muted" id="panorama-marks">Outlined, with their frame numbers: '
                "the frames shown above — failed (red), corrected (orange), worst residual "
                "(yellow) — and the closing frame (blue).</p>"
            )
        h.append(
            f'<h3>{escape(o["title"])} <span class="muted">{escape(o["file"])}</span></h3>{body}'
        )
    h.append("</section>")
    # time, memory, versions, config
    h.append(
        '<h2>Build</h2><table id="stages"><tr><th>stage</th><th>seconds</th>'
        "<th>peak memory (MB)</th></tr>"
    )
    for st in data["stages"]:
        h.append(
            f'<tr><td>{escape(st["stage"])}</td><td class="num">{_fmt(st["seconds"], 2)}'
            f'</td><td class="num">{_fmt(st["peak_rss_mb"], 0)}</td></tr>'
        )
    h.append("</table>")
    vers = [("dmpano (build)", escape(build["dmpano_version"]))]
    vers += [(f"{k} (this report)", escape(v)) for k, v in data["versions"].items()]
    h.append(f'<h3>Versions</h3><table id="versions">{_rows(vers)}</table>')
    cfg = json.dumps(build.get("config", {}), indent=1)
    h.append(f"<details><summary>configuration</summary><pre>{escape(cfg)}</pre></details>")
    blob = json.dumps(data, allow_nan=False, separators=(",", ":")).replace("</", "<\\/")
    h.append(f'<script type="application/json" id="dmpano-report-data">{blob}</script>')
    h.append("</body></html>\n")
    return "\n".join(h)
