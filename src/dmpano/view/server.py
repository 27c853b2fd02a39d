"""A small local HTTP server for a :class:`~dmpano.view.site.Site` (``dmpano view``).

GET and HEAD only; every path the site does not define is 404, so nothing but the site
tree can be read (no directory listings, no path traversal: see ``Site.resolve``).
"""

from __future__ import annotations

import http.server
import shutil
import urllib.parse
from pathlib import Path

from dmpano.view.site import Site, content_type

#: sent with every answer: the page may run only its own script and load its own files
#: (media hot spots may also stream from http(s) URLs)
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": (
        "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data: blob:; media-src 'self' http: https: blob:; "
        "connect-src 'self' data: blob:; worker-src 'self' blob:; object-src 'none'; "
        "frame-ancestors 'none'; base-uri 'none'"
    ),
}


def _handler(site: Site, quiet: bool):
    class Handler(http.server.BaseHTTPRequestHandler):
        server_version = "dmpano-view"
        sys_version = ""

        def log_message(self, format, *args):
            if not quiet:
                super().log_message(format, *args)

        def _answer(self, body: bool) -> None:
            raw = self.path
            # an absolute-form request target (http://host/...) is refused like any other
            target = urllib.parse.urlsplit(raw).path if raw.startswith("/") else ""
            found = site.resolve(target) if target else None
            if found is None:
                self.send_error(404, "not part of this site")
                return
            if isinstance(found, bytes):
                data, name = found, "site.json"
            else:
                data, name = None, found.name
            self.send_response(200)
            self.send_header("Content-Type", content_type(name))
            size = len(data) if data is not None else Path(found).stat().st_size
            self.send_header("Content-Length", str(size))
            self.send_header("Cache-Control", "no-cache")
            for k, v in SECURITY_HEADERS.items():
                self.send_header(k, v)
            self.end_headers()
            if not body:
                return
            if data is not None:
                self.wfile.write(data)
            else:
                with open(found, "rb") as f:
                    shutil.copyfileobj(f, self.wfile)

        def do_GET(self):
            self._answer(True)

        def do_HEAD(self):
            self._answer(False)

    return Handler


def make_server(
    site: Site, host: str = "127.0.0.1", port: int = 0, quiet: bool = True
) -> http.server.ThreadingHTTPServer:
    """A threading HTTP server for ``site`` bound to ``host:port`` (0: any free port).

    Call ``serve_forever()`` on it (and ``shutdown()`` from another thread to stop);
    ``server.server_address`` gives the port actually bound.
    """
    server = http.server.ThreadingHTTPServer((host, port), _handler(site, quiet))
    server.daemon_threads = True
    return server
