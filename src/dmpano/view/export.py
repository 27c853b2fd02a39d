"""``dmpano export``: the site as a static folder (any static web server can host it)."""

from __future__ import annotations

import os
import secrets
import shutil
from pathlib import Path

from dmpano.errors import OutputError
from dmpano.view.site import Site


def export_site(site: Site, out_dir: str | os.PathLike, force: bool = False) -> Path:
    """Write every file of ``site`` under ``out_dir``, atomically.

    The tree is written into a hidden sibling folder which is renamed to ``out_dir`` when
    complete; with ``force`` an existing ``out_dir`` is replaced only then. An error leaves
    no temporary folder and ``out_dir`` as it was.

    Raises
    ------
    OutputError
        ``out_dir`` exists (without ``force``), or its folder does not exist.
    """
    out = Path(out_dir)
    if out.exists() and not force:
        raise OutputError(f"{out} exists; pass --force to replace it")
    if not out.parent.is_dir():
        raise OutputError(f"cannot write {out}: the folder {out.parent} does not exist")
    tmp = out.with_name(f".{out.name}.site-tmp-{secrets.token_hex(4)}")
    old = out.with_name(f".{out.name}.site-old-{secrets.token_hex(4)}")
    try:
        tmp.mkdir()
        for url, src in site.files():
            dest = tmp.joinpath(*url.lstrip("/").split("/"))
            dest.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(src, bytes):
                dest.write_bytes(src)
            else:
                shutil.copyfile(src, dest)
        if out.exists():
            os.replace(out, old)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old.exists() and not out.exists():
            os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return out
