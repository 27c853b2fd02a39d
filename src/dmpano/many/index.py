"""What a batch writes beside its bundles: the tour, the viewer site, thumbnails and
``index.html``.

``tour.json`` lists every complete bundle of the batch (ids = the bundles' names);
links a user added by hand are kept while both ends remain, and ``tour`` asks
``dmpano tour autolink`` for travel links between the panoramas that see a common
region. ``_site/`` is that tour's viewer, exported (``dmpano export``), so that
``index.html`` opens straight in any static web server; each card links
``_site/index.html?pano=<id>``, which the viewer opens on that panorama.
"""

from __future__ import annotations

import html
import logging
import shutil
from pathlib import Path

import cv2

from dmpano.errors import DmpanoError

_log = logging.getLogger(__name__)

THUMBS = "_thumbs"
SITE = "_site"
#: width of the thumbnails (pixels)
THUMB_WIDTH = 480


def write_index(out: Path, records: list[dict], *, tour: bool, site: bool) -> None:
    """Write ``tour.json``, ``_site/`` (when ``site`` and the viewer is built),
    ``_thumbs/`` and ``index.html`` for the batch folder ``out``.

    Parameters
    ----------
    out : Path
        The batch folder.
    records : list of dict
        The batch's records (:func:`dmpano.many.run.batch`).
    tour : bool
        Add travel links between the panoramas (``dmpano tour autolink``).
    site : bool
        Export the viewer site.
    """
    good = [r for r in records if r["status"] in ("built", "skipped")]
    has_tour = _write_tour(out, good, autolink=tour)
    note = None
    if not site:
        shutil.rmtree(out / SITE, ignore_errors=True)
    elif has_tour:
        note = _export_site(out)
    thumbs = {r["name"]: _thumbnail(out, r["name"]) for r in good}
    page = _page(out, records, thumbs, has_site=(out / SITE / "index.html").is_file(), note=note)
    from dmpano.io.atomic import atomic_write_text

    atomic_write_text(out / "index.html", page)


def _write_tour(out: Path, good: list[dict], autolink: bool) -> bool:
    """``tour.json`` of the complete bundles (False, and no file, when there is none)."""
    from dmpano.bundle.tour import empty_tour, read_tour, save_tour

    file = out / "tour.json"
    if not good:
        file.unlink(missing_ok=True)
        return False
    ids = [r["name"] for r in good]
    links: list = []
    title = f"{out.resolve().name}: {len(good)} panoramas"
    if file.is_file():
        try:
            _, old = read_tour(file)
            links = [x for x in old["links"] if x["from"] in ids and x["to"] in ids]
        except DmpanoError:
            links = []  # damaged: written anew
    doc = empty_tour(title)
    doc["start"] = ids[0]
    doc["panoramas"] = [{"id": i, "bundle": i, "title": i, "map_xy": None} for i in ids]
    doc["links"] = links
    save_tour(file, doc)
    if autolink and len(ids) > 1:
        from dmpano.cli import main

        if main(["tour", "autolink", str(out), "--quiet"]) != 0:
            _log.warning("the travel links between the batch's panoramas were not made")
    return True


def _export_site(out: Path) -> str | None:
    """Export the tour's viewer into ``_site``; a note (None: done) when it cannot be."""
    from dmpano.view.export import export_site
    from dmpano.view.site import assemble

    try:
        site = assemble(out)
    except DmpanoError as exc:
        return str(exc)
    try:
        export_site(site, out / SITE, force=True)
    except DmpanoError as exc:
        return str(exc)
    finally:
        site.close()
    return None


def _thumbnail(out: Path, name: str) -> str | None:
    """``_thumbs/<name>.jpg`` from the bundle's panorama (relative URL; None if none)."""
    from dmpano.io.atomic import atomic_write_bytes

    pano = out / name / "panorama.jpg"
    thumb = out / THUMBS / f"{name}.jpg"
    try:
        if thumb.stat().st_mtime_ns >= pano.stat().st_mtime_ns:
            return f"{THUMBS}/{name}.jpg"  # made by an earlier batch from this panorama
    except OSError:
        pass
    image = cv2.imread(str(pano), cv2.IMREAD_REDUCED_COLOR_2)
    if image is None:
        return None
    h, w = image.shape[:2]
    if w > THUMB_WIDTH:
        image = cv2.resize(
            image, (THUMB_WIDTH, max(1, round(h * THUMB_WIDTH / w))), interpolation=cv2.INTER_AREA
        )
    (out / THUMBS).mkdir(exist_ok=True)
    _, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    atomic_write_bytes(thumb, data.tobytes())
    return f"{THUMBS}/{name}.jpg"


def _figures(r: dict) -> str:
    if r["status"] == "failed":
        return f'<p class="error">{html.escape(r["error"] or "failed")}</p>'
    span = "closed 360°" if r["wraps"] else f"{r['span_deg']:.0f}°, partial"
    built = "skipped (complete)" if r["status"] == "skipped" else f"built in {r['seconds']:.1f} s"
    return f"<p>{r['frames']} frames · {span} · {built}</p>"


def _page(out: Path, records: list[dict], thumbs: dict, has_site: bool, note: str | None) -> str:
    esc = html.escape
    cards = []
    for r in records:
        name = r["name"]
        thumb = thumbs.get(name)
        img = f'<img src="{esc(thumb)}" alt="panorama {esc(name)}">' if thumb else ""
        links = []
        if r["status"] != "failed":
            if has_site:
                links.append(f'<a href="{SITE}/index.html?pano={esc(name)}">view</a>')
            if (out / name / "report.html").is_file():
                links.append(f'<a href="{esc(name)}/report.html">report</a>')
            links.append(f'<a href="{esc(name)}/">bundle</a>')
        cards.append(
            f'<li class="{esc(r["status"])}">{img}<h2>{esc(name)}</h2>'
            f'<p class="input">{esc(r["input"])}</p>{_figures(r)}'
            f'<p class="links">{" · ".join(links)}</p></li>'
        )
    counts = {s: sum(r["status"] == s for r in records) for s in ("built", "skipped", "failed")}
    summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
    hint = ""
    if not has_site:
        why = f" ({esc(note)})" if note else ""
        hint = (
            f"<p>No viewer site was exported{why}: run <code>dmpano view "
            f"{esc(str(out))}</code> to look around.</p>"
        )
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{esc(out.resolve().name)} — dmpano batch</title>
<style>
body{{font:15px/1.4 system-ui,sans-serif;margin:1.5rem;background:#111;color:#eee}}
a{{color:#7cb8ff}} ul{{list-style:none;padding:0;display:grid;gap:1rem;
grid-template-columns:repeat(auto-fill,minmax(320px,1fr))}}
li{{background:#1d1d1d;border-radius:6px;padding:.75rem;border-left:4px solid #3a7}}
li.failed{{border-left-color:#d44}} li.skipped{{border-left-color:#579}}
img{{width:100%;height:120px;object-fit:cover;border-radius:4px}}
h2{{font-size:1.05rem;margin:.4rem 0}} .input{{color:#999;font-size:.8rem;word-break:break-all}}
.error{{color:#f88}}
</style></head><body>
<h1>{esc(out.resolve().name)}</h1>
<p>{len(records)} inputs: {summary}. Records in <a href="batch.json">batch.json</a>.</p>
{hint}<ul>
{chr(10).join(cards)}
</ul></body></html>
"""
