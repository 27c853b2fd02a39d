"""The browser view of bundles and tours (§6): site assembly, local server, static export.

``dmpano view`` serves :class:`~dmpano.view.site.Site` on 127.0.0.1; ``dmpano export``
writes the same tree as a folder. The viewer itself (TypeScript on Photo Sphere Viewer) is
in ``viewer/`` of the source tree, built into ``viewer/dist/`` by ``make setup``.
"""

from dmpano.view.export import export_site
from dmpano.view.server import make_server
from dmpano.view.site import Site, assemble

__all__ = ["Site", "assemble", "export_site", "make_server"]
