"""A small local HTTP server for a :class:`~dmpano.view.site.Site` (``dmpano view``).

GET and HEAD only; every path the site does not define is 404, so nothing but the site
tree can be read (no directory listings, no path traversal: see ``Site.resolve``). A
request target longer than :data:`MAX_TARGET` is 414, and a connection that sends nothing
for ``timeout`` seconds is closed, so neither odd requests nor idle connections can use up
the server. A ``Range: bytes=...`` request gets that part (206, RFC 9110 §14): media
players seek with it, and Safari plays no video without it. Text (the viewer's script and
style, the JSON files) goes gzip-compressed to a browser that accepts it (a fifth of the
bytes), compressed once per file and kept.
"""

from __future__ import annotations

import errno
import gzip
import hashlib
import http.server
import socket
import threading
import urllib.parse
from pathlib import Path

from dmpano.errors import ParameterError
from dmpano.view.site import Site, content_type

#: longest request target answered (characters); no URL of a site comes near it, and
#: a longer one would only reach the file system to fail there
MAX_TARGET = 2048


class PortInUseError(ParameterError):
    """The port asked for is taken (by another server, or another ``dmpano view``)."""


#: seconds a connection may stay silent (while sending its request) before it is closed
READ_TIMEOUT = 30.0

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


def byte_range(header: str | None, size: int) -> tuple[int, int] | str | None:
    """The part of a ``size``-byte file that a ``Range`` header asks for.

    Parameters
    ----------
    header : str or None
        The request's ``Range`` header.
    size : int
        The file's length in bytes.

    Returns
    -------
    (int, int), None or "unsatisfiable"
        ``(first, last)`` byte offsets, inclusive, for one satisfiable range
        (``bytes=a-b``, ``bytes=a-``, ``bytes=-n``); None when the whole file is to be
        sent (no header, another unit, a malformed value, or several ranges, which a
        server may answer in full); ``"unsatisfiable"`` when the range starts past the
        end (416).
    """
    if not header:
        return None
    unit, _, spec = header.strip().partition("=")
    if unit.strip().lower() != "bytes" or "," in spec:
        return None
    first, dash, last = spec.strip().partition("-")
    first, last = first.strip(), last.strip()
    if not dash or not (first.isdigit() or first == "") or not (last.isdigit() or last == ""):
        return None
    if first == "":
        if last == "":
            return None
        n = int(last)  # the last n bytes
        if n == 0:
            return "unsatisfiable"
        return (max(0, size - n), size - 1) if size else "unsatisfiable"
    a = int(first)
    if last != "" and int(last) < a:
        return None  # malformed: the last byte before the first
    if a >= size:
        return "unsatisfiable"
    return a, size - 1 if last == "" else min(int(last), size - 1)


def compressible(content_type: str) -> bool:
    """Whether a file of this Content-Type is worth gzip (text, not images or media)."""
    kind = content_type.split(";")[0].strip()
    return kind.startswith("text/") or kind in (
        "application/json",
        "application/javascript",
        "image/svg+xml",
    )


def accepts_gzip(header: str | None) -> bool:
    """Whether an ``Accept-Encoding`` header accepts gzip (``gzip;q=0`` refuses it)."""
    for item in (header or "").split(","):
        name, _, params = item.strip().partition(";")
        if name.strip().lower() in ("gzip", "*"):
            q = params.strip().removeprefix("q=").strip() if "q=" in params else "1"
            try:
                return float(q) > 0
            except ValueError:
                return False
    return False


class _GzipCache:
    """Compressed bodies, compressed once: by file (path, size, mtime) or by content."""

    def __init__(self, limit: int = 256) -> None:
        self._items: dict[tuple, bytes] = {}
        self._lock = threading.Lock()
        self._limit = limit

    def get(self, found: Path | bytes) -> bytes:
        if isinstance(found, bytes):
            key: tuple = ("bytes", hashlib.blake2b(found, digest_size=16).digest())
        else:
            st = Path(found).stat()
            key = ("file", str(found), st.st_size, st.st_mtime_ns)
        with self._lock:
            hit = self._items.get(key)
        if hit is not None:
            return hit
        raw = found if isinstance(found, bytes) else Path(found).read_bytes()
        packed = gzip.compress(raw, compresslevel=6, mtime=0)
        with self._lock:
            if len(self._items) >= self._limit:
                self._items.clear()  # a site has few text files: this rarely happens
            self._items[key] = packed
        return packed


def _handler(site: Site, quiet: bool, read_timeout: float):
    packed = _GzipCache()

    class Handler(http.server.BaseHTTPRequestHandler):
        server_version = "dmpano-view"
        sys_version = ""
        # a socket timeout on every read: a half-open or idle connection is dropped
        # instead of holding its thread forever
        timeout = read_timeout

        def log_message(self, format, *args):
            if not quiet:
                super().log_message(format, *args)

        def _answer(self, body: bool) -> None:
            raw = self.path
            if len(raw) > MAX_TARGET:
                self.send_error(414, f"request target longer than {MAX_TARGET} characters")
                return
            # an absolute-form request target (http://host/...) is refused like any other
            target = urllib.parse.urlsplit(raw).path if raw.startswith("/") else ""
            found = site.resolve(target) if target else None
            if found is None:
                self.send_error(404, "not part of this site")
                return
            if isinstance(found, bytes):  # site.json, a viewer manifest: named by the URL
                data, name, size = found, target.rsplit("/", 1)[-1], len(found)
            else:
                data, name = None, found.name
                try:
                    size = Path(found).stat().st_size
                except OSError:  # removed since it was resolved
                    self.send_error(404, "not part of this site")
                    return
            kind = content_type(name)
            # text to a browser that takes gzip, whole (a range is of the file as stored)
            if (
                compressible(kind)
                and self.headers.get("Range") is None
                and accepts_gzip(self.headers.get("Accept-Encoding"))
            ):
                try:
                    data = packed.get(found)
                except OSError:  # removed since it was resolved
                    self.send_error(404, "not part of this site")
                    return
                self._send(200, kind, len(data), {"Content-Encoding": "gzip"})
                if body:
                    self._write(data)
                return
            part = byte_range(self.headers.get("Range"), size)
            if part == "unsatisfiable":
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{size}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return
            first, last = (0, size - 1) if part is None else part
            extra = {"Accept-Ranges": "bytes"}
            if part is not None:
                extra["Content-Range"] = f"bytes {first}-{last}/{size}"
            self._send(200 if part is None else 206, kind, last - first + 1, extra)
            if not body:
                return
            if data is not None:
                self._write(data[first : last + 1])
                return
            try:
                with open(found, "rb") as f:
                    f.seek(first)
                    _copy(f, self.wfile, last - first + 1)
            except (ConnectionError, TimeoutError):
                self.close_connection = True  # the browser went away: nothing to answer

        def _send(self, code: int, kind: str, length: int, extra: dict[str, str]) -> None:
            self.send_response(code)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(length))
            for k, v in extra.items():
                self.send_header(k, v)
            if compressible(kind):
                self.send_header("Vary", "Accept-Encoding")
            self.send_header("Cache-Control", "no-cache")
            for k, v in SECURITY_HEADERS.items():
                self.send_header(k, v)
            self.end_headers()

        def _write(self, data: bytes) -> None:
            try:
                self.wfile.write(data)
            except (ConnectionError, TimeoutError):
                self.close_connection = True  # the browser went away: nothing to answer

        def do_GET(self):
            self._answer(True)

        def do_HEAD(self):
            self._answer(False)

    return Handler


def _copy(src, dst, n: int, chunk: int = 1 << 16) -> None:
    """Copy ``n`` bytes from ``src`` to ``dst`` (fewer if the file was cut meanwhile)."""
    while n > 0:
        data = src.read(min(chunk, n))
        if not data:
            return
        dst.write(data)
        n -= len(data)


class _Server(http.server.ThreadingHTTPServer):
    # a page loads its tiles in bursts: a listen backlog of 5 (the default) drops
    # connections and the browser waits a second before it tries again
    request_queue_size = 128
    daemon_threads = True


def make_server(
    site: Site,
    host: str = "127.0.0.1",
    port: int = 0,
    quiet: bool = True,
    timeout: float = READ_TIMEOUT,
) -> http.server.ThreadingHTTPServer:
    """A threading HTTP server for ``site`` bound to ``host:port`` (0: any free port).

    Call ``serve_forever()`` on it (and ``shutdown()`` from another thread to stop);
    ``server.server_address`` gives the port actually bound.

    Parameters
    ----------
    site : Site
        What to serve.
    host : str
        Address (or name) of this machine to listen on.
    port : int
        TCP port in [0, 65535]; 0 picks a free one.
    quiet : bool
        Log no request lines.
    timeout : float
        Seconds a connection may stay silent before it is closed.

    Raises
    ------
    PortInUseError
        The port is in use (a :class:`ParameterError`).
    ParameterError
        ``port`` is out of range or not allowed (``port`` in the
        message), or ``host`` is unknown or not an address of this machine (``host``).
    """
    ok = isinstance(port, int) and not isinstance(port, bool) and 0 <= port <= 65535
    if not ok:
        raise ParameterError(f"port: expected an int in [0, 65535], got {port!r}")
    ok = isinstance(timeout, int | float) and not isinstance(timeout, bool) and timeout > 0
    if not ok:
        raise ParameterError(f"timeout: expected a number of seconds > 0, got {timeout!r}")
    try:
        server = _Server((host, port), _handler(site, quiet, timeout))
    except socket.gaierror as exc:
        raise ParameterError(
            f"host: cannot listen on {host!r}: {exc.strerror or exc}; pass an address of "
            "this machine, such as 127.0.0.1"
        ) from exc
    except OSError as exc:
        reason = exc.strerror or str(exc)
        if exc.errno == errno.EADDRINUSE:
            raise PortInUseError(
                f"port: {port} is in use on {host}; pass another port, or 0 for any free one"
            ) from exc
        if exc.errno == errno.EACCES:
            raise ParameterError(
                f"port: cannot listen on port {port} ({reason}); pass a port above 1023, "
                "or 0 for any free one"
            ) from exc
        raise ParameterError(
            f"host: cannot listen on {host}:{port} ({reason}); pass an address of this "
            "machine, such as 127.0.0.1"
        ) from exc
    return server
