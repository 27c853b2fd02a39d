"""``dmpano export``: the site as a static folder (any static web server can host it)."""

from __future__ import annotations

import gzip
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from dmpano.errors import OutputError
from dmpano.io.atomic import (
    check_apart,
    check_replaceable,
    make_incomplete_folder,
    put_in_place,
    remove_stale_folders,
    temporary_folder,
    undo_put_in_place,
)
from dmpano.view.site import Site, content_type


def is_site_folder(folder: Path) -> bool:
    """Whether ``folder`` looks like an exported site (``site.json`` and ``index.html`` at
    its root)."""
    return (Path(folder) / "site.json").is_file() and (Path(folder) / "index.html").is_file()


def export_site(
    site: Site, out_dir: str | os.PathLike, force: bool = False, protect: Iterable = ()
) -> Path:
    """Write every file of ``site`` under ``out_dir``, atomically.

    The tree is written into a hidden sibling folder which is renamed to ``out_dir`` when
    complete; with ``force`` an existing ``out_dir`` is replaced only then, and only when
    it is an exported site or empty. An error leaves no temporary folder and ``out_dir``
    as it was.

    Parameters
    ----------
    site : Site
        What to write (see :func:`dmpano.view.site.assemble`).
    out_dir : str or os.PathLike
        The folder to create.
    force : bool
        Replace an existing ``out_dir`` that is an exported site or empty.
    protect : iterable of str or os.PathLike
        More paths ``out_dir`` may not be, contain or lie inside (the tour given on the
        command line); the site's bundles, map, events folder and viewer files are always
        protected.

    Raises
    ------
    OutputError
        ``out_dir`` is, contains or lies inside an input; exists (without ``force``), or
        is neither a site nor empty; its folder does not exist; or a file cannot be
        written (read-only folder, full disk).
    """
    out = Path(out_dir)
    inputs = [*protect, site.dist, *(p.bundle for p in site.panoramas.values())]
    if site.map_file is not None:
        inputs.append(site.map_file)
    if site.events is not None:
        inputs.append(site.events.folder)
    check_apart(out, inputs)
    remove_stale_folders(out, "site-tmp", "site-old")
    check_replaceable(out, force, is_site_folder, "an exported site")
    if not out.parent.is_dir():
        raise OutputError(f"cannot write {out}: the folder {out.parent} does not exist")
    tmp = temporary_folder(out, "site-tmp")
    old = temporary_folder(out, "site-old")
    try:
        make_incomplete_folder(tmp)
        for url, src in site.files():
            dest = tmp.joinpath(*url.lstrip("/").split("/"))
            dest.parent.mkdir(parents=True, exist_ok=True)
            size = len(src) if isinstance(src, bytes) else Path(src).stat().st_size
            if not isinstance(src, bytes) and not _worth_gzip(dest.name, size):
                shutil.copyfile(src, dest)  # images, media: copied as they are
                continue
            data = src if isinstance(src, bytes) else Path(src).read_bytes()  # read once
            dest.write_bytes(data)
            if _worth_gzip(dest.name, size):
                gz = dest.with_name(dest.name + ".gz")
                gz.write_bytes(gzip.compress(data, compresslevel=9, mtime=0))
        check_replaceable(out, force, is_site_folder, "an exported site")  # changed meanwhile?
        put_in_place(tmp, out, old)
    except OSError as exc:
        undo_put_in_place(tmp, old, out)
        raise OutputError(
            f"cannot write the site {out}: {exc.strerror or exc}; "
            "check the free space and the permissions of the output folder"
        ) from exc
    except BaseException:
        undo_put_in_place(tmp, old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return out


#: text files smaller than this are sent as they are (gzip would save a packet at most)
GZIP_MIN_BYTES = 1024


def _worth_gzip(name: str, size: int) -> bool:
    """Whether a site file gets a ``.gz`` beside it, for a web server that sends
    precompressed files (nginx's ``gzip_static``, Caddy's ``precompressed``): text of
    :data:`GZIP_MIN_BYTES` or more."""
    from dmpano.view.server import compressible

    return size >= GZIP_MIN_BYTES and compressible(content_type(name))
