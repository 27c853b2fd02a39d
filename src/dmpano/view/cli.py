"""``dmpano view`` (serve a bundle or tour on 127.0.0.1) and ``dmpano export`` (static site)."""

from __future__ import annotations

import argparse
import sys
import webbrowser

from dmpano.errors import ParameterError

_SOURCE_HELP = "a bundle folder (with manifest.json), a tour folder or its tour.json"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``dmpano view`` and ``dmpano export`` on ``subparsers``."""
    v = subparsers.add_parser(
        "view",
        help="show a bundle or a tour in the browser (local server)",
        description="Serve the viewer site of a bundle or a tour on a local HTTP server and "
        "print its URL (Ctrl-C stops it). Only the site tree is served.",
    )
    v.add_argument("source", metavar="BUNDLE_OR_TOUR", help=_SOURCE_HELP)
    v.add_argument("--port", type=int, default=8765, help="TCP port (0: any free one)")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    v.add_argument("--open", action="store_true", help="open the URL in the default browser")
    e = subparsers.add_parser(
        "export",
        help="write the viewer site of a bundle or a tour as a static folder",
        description="Write the viewer site (the tree `dmpano view` serves) into a folder, "
        "atomically; host it with any static web server.",
    )
    e.add_argument("source", metavar="BUNDLE_OR_TOUR", help=_SOURCE_HELP)
    e.add_argument("-o", "--output", required=True, metavar="SITE", help="folder to create")
    e.add_argument("--force", action="store_true", help="replace an existing SITE")
    v.set_defaults(view_command="view")
    e.set_defaults(view_command="export")


def run(args: argparse.Namespace) -> int:
    """Run ``dmpano view`` or ``dmpano export``; returns the exit code."""
    from dmpano.view.export import export_site
    from dmpano.view.server import make_server
    from dmpano.view.site import assemble

    site = assemble(args.source)
    try:
        if args.view_command == "export":
            out = export_site(site, args.output, force=args.force, protect=[args.source])
            print(f"wrote {out}")
            return 0
        if not 0 <= args.port <= 65535:
            raise ParameterError(f"--port: expected an int in [0, 65535], got {args.port}")
        server = make_server(site, args.host, args.port, quiet=False)
        host, port = server.server_address[:2]
        url = f"http://{host}:{port}/"
        print(f"serving {args.source} at {url} (Ctrl-C stops)", flush=True)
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
