"""``dmpano view`` (serve a bundle or tour on 127.0.0.1) and ``dmpano export`` (static site)."""

from __future__ import annotations

import argparse
import contextlib
import sys
import webbrowser

from dmpano.cli import command_help
from dmpano.errors import ParameterError

#: the port tried first when --port is not given
DEFAULT_PORT = 8765
#: ports tried from DEFAULT_PORT on (another `dmpano view` may hold the first)
PORT_TRIES = 20

_SOURCE_HELP = "a bundle folder (with manifest.json), a tour folder or its tour.json"
_EVENTS_HELP = (
    "a folder written by `dmpano watch BUNDLE VIDEO -o EVENTS_DIR`: the viewer adds a Watch "
    "layer (the video's objects on its own timeline, the changes outlined, a list of the "
    "events); a single bundle only, the one watched"
)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``dmpano view`` and ``dmpano export`` on ``subparsers``."""
    v = subparsers.add_parser(
        "view",
        help=command_help("view"),
        description="Serve the viewer site of a bundle or a tour on a local HTTP server and "
        "print its URL (Ctrl-C stops it). Only the site tree is served.",
    )
    v.add_argument("source", metavar="BUNDLE_OR_TOUR", help=_SOURCE_HELP)
    v.add_argument(
        "--port",
        type=int,
        default=None,
        help=f"TCP port (0: any free one; default {DEFAULT_PORT}, or the next free one of "
        f"the {PORT_TRIES - 1} after it)",
    )
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    v.add_argument("--open", action="store_true", help="open the URL in the default browser")
    v.add_argument("--events", metavar="EVENTS_DIR", default=None, help=_EVENTS_HELP)
    e = subparsers.add_parser(
        "export",
        help=command_help("export"),
        description="Write the viewer site (the tree `dmpano view` serves) into a folder, "
        "atomically; host it with any static web server.",
    )
    e.add_argument("source", metavar="BUNDLE_OR_TOUR", help=_SOURCE_HELP)
    e.add_argument("-o", "--output", required=True, metavar="SITE", help="folder to create")
    e.add_argument("--force", action="store_true", help="replace an existing SITE")
    e.add_argument("--events", metavar="EVENTS_DIR", default=None, help=_EVENTS_HELP)
    v.set_defaults(view_command="view")
    e.set_defaults(view_command="export")


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano view`` or ``dmpano export``; returns the exit code."""
    from dmpano.view.export import export_site
    from dmpano.view.site import assemble

    site = assemble(args.source, events=args.events)
    try:
        if args.view_command == "export":
            out = export_site(site, args.output, force=args.force, protect=[args.source])
            print(f"wrote {out}")
            return 0
        server = _listen(site, args.host, args.port)
        host, port = server.server_address[:2]
        url = f"http://{host}:{port}/"
        what = args.source if args.events is None else f"{args.source} with {args.events}"
        print(f"serving {what} at {url} (Ctrl-C stops)", flush=True)
        if args.open:
            webbrowser.open(url)
        try:
            server.serve_forever()
        finally:
            server.server_close()
            print("stopped", file=sys.stderr)
        return 0
    finally:
        site.close()


def _listen(site, host: str, port: int | None):
    """The server on ``--host``/``--port``: without ``--port``, the first free one of
    ``DEFAULT_PORT`` and the ``PORT_TRIES - 1`` after it. Errors name the option."""
    from dmpano.view.server import PortInUseError, make_server

    try:
        if port is not None:
            return make_server(site, host, port, quiet=False)
        for candidate in range(DEFAULT_PORT, DEFAULT_PORT + PORT_TRIES):
            with contextlib.suppress(PortInUseError):
                return make_server(site, host, candidate, quiet=False)
    except ParameterError as exc:  # "port: ..." or "host: ...": spelled as the options
        raise ParameterError(f"--{exc}") from None
    raise ParameterError(
        f"--port: the ports {DEFAULT_PORT} to {DEFAULT_PORT + PORT_TRIES - 1} are all in use "
        f"on {host}; pass another --port, or --port 0 for any free one"
    )
