"""``dmpano view``'s server under odd requests and load (issue 13, item 6): a name too long
for the file system is 404, an overlong target 414, idle connections are closed, a port in
use or an unknown host is one line. Everything runs on 127.0.0.1 only."""

from __future__ import annotations

import http.client
import socket
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpano.errors import ParameterError
from dmpano.view import cli as view_cli
from dmpano.view.server import MAX_TARGET, PortInUseError, make_server
from dmpano.view.site import Panorama, Site

HOST = "127.0.0.1"
#: the load test: requests in all, requests at a time, idle connections held meanwhile
REQUESTS, PARALLEL, IDLE = 400, 20, 200
#: a media hot spot's file: 200 kB of distinct-looking bytes
CLIP = bytes((i * 7 + i // 251) % 256 for i in range(200_000))


@pytest.fixture
def site(tmp_path) -> Site:
    """A site of one viewer page and one panorama folder holding ``a.jpg``."""
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>t</title>")
    bundle = tmp_path / "bundle"
    (bundle / "sub").mkdir(parents=True)
    (bundle / "a.jpg").write_bytes(b"jpeg")
    (bundle / "clip.mp4").write_bytes(CLIP)
    (bundle / "loop").symlink_to("loop")  # a symbolic link loop
    return Site(dist=dist, site_doc={"start": "x"}, panoramas={"x": Panorama("x", bundle)})


@pytest.fixture
def server(site):
    srv = make_server(site, HOST, 0, timeout=1.0)
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv, thread
    srv.shutdown()
    srv.server_close()
    thread.join(timeout=30)


def get(port: int, target: str) -> tuple[int, bytes]:
    conn = http.client.HTTPConnection(HOST, port, timeout=60)
    try:
        conn.putrequest("GET", target, skip_host=False, skip_accept_encoding=True)
        conn.endheaders()
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


#: (target, status): what the odd requests of the issue must be answered
CASES = [
    ("/index.html", 200),
    ("/p/x/a.jpg", 200),
    ("/" + "n" * 256 + ".js", 404),  # a name too long for the file system
    ("/p/x/" + "n" * 300, 404),
    ("/p/x/sub/" + "/".join(["s" * 200] * 9), 404),  # a long path of long segments
    ("/p/x/" + "/".join(["d"] * 1000), 404),  # many segments, under the limit
    ("/p/x/" + "/".join(["d" * 100] * 60), 414),  # over MAX_TARGET
    ("/p/x/loop", 404),
    ("/p/x/loop/a.jpg", 404),
]


@pytest.mark.parametrize(("target", "status"), CASES)
def test_odd_requests_are_answered(server, target, status):
    srv, _ = server
    assert (len(target) > MAX_TARGET) == (status == 414)
    assert get(srv.server_address[1], target)[0] == status


def test_load_with_idle_connections(server):
    srv, thread = server
    port = srv.server_address[1]
    threads_before = threading.active_count()
    idle = []
    try:
        for i in range(IDLE):  # half-open: connected, a request begun and never ended
            s = socket.create_connection((HOST, port), timeout=60)
            if i % 2:
                s.sendall(b"GET /index.html HTTP/1.1\r\n")
            idle.append(s)
        targets = [CASES[i % len(CASES)] for i in range(REQUESTS)]
        with ThreadPoolExecutor(PARALLEL) as pool:
            got = list(pool.map(lambda case: get(port, case[0])[0], targets))
        assert got == [status for _, status in targets]  # every request answered
        assert thread.is_alive()
        assert get(port, "/index.html") == (200, b"<!doctype html><title>t</title>")
        # the server closes every idle connection (its read timeout) instead of waiting
        for s in idle:
            assert s.recv(1024) == b""
    finally:
        for s in idle:
            s.close()
    assert get(port, "/p/x/a.jpg") == (200, b"jpeg")
    # what the connections held is given back: their threads end (memory stays bounded,
    # not one thread per half-open connection for ever)
    for _ in range(100):
        if threading.active_count() <= threads_before + 2:
            break
        time.sleep(0.05)
    assert threading.active_count() <= threads_before + 2, threading.active_count()


def free_port_pair() -> tuple[socket.socket, socket.socket]:
    """Two listening sockets on consecutive ports of 127.0.0.1."""
    for _ in range(50):
        first = socket.socket()
        first.bind((HOST, 0))
        second = socket.socket()
        try:
            second.bind((HOST, first.getsockname()[1] + 1))
        except OSError:
            first.close()
            second.close()
            continue
        first.listen()
        second.listen()
        return first, second
    raise AssertionError("no two consecutive free ports on 127.0.0.1")


def test_a_port_in_use_is_one_line(site):
    taken, other = free_port_pair()
    try:
        port = taken.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"port: {port} is in use"):
            make_server(site, HOST, port)
        with pytest.raises(ParameterError, match=f"^--port: {port} is in use on {HOST}; "):
            view_cli._listen(site, HOST, port)
    finally:
        taken.close()
        other.close()


def test_without_port_the_next_free_one_is_taken(site, monkeypatch):
    first, second = free_port_pair()
    port = first.getsockname()[1]
    monkeypatch.setattr(view_cli, "DEFAULT_PORT", port)
    monkeypatch.setattr(view_cli, "PORT_TRIES", 2)
    try:
        with pytest.raises(ParameterError, match=f"^--port: the ports {port} to {port + 1} are"):
            view_cli._listen(site, HOST, None)
        second.close()
        srv = view_cli._listen(site, HOST, None)
        assert srv.server_address[1] == port + 1
        srv.server_close()
    finally:
        first.close()
        second.close()


def test_an_unknown_host_is_one_line(site):
    with pytest.raises(ParameterError, match=r"^--host: cannot listen on 'no-such-host\.invalid'"):
        view_cli._listen(site, "no-such-host.invalid", 0)


@pytest.mark.parametrize("port", [-1, 65536, "80", True])
def test_a_port_out_of_range_is_refused(site, port):
    with pytest.raises(ParameterError, match="port: expected an int in"):
        make_server(site, HOST, port)


def test_site_resolve_never_raises(site):
    for target, status in CASES:
        found = site.resolve(target)
        assert (found is not None) == (status == 200), target
    assert isinstance(site.resolve("/site.json"), bytes)
    assert site.resolve("/p/x/a.jpg") == (Path(site.panoramas["x"].bundle) / "a.jpg").resolve()


def request(port: int, method: str, target: str, headers: dict) -> http.client.HTTPResponse:
    conn = http.client.HTTPConnection(HOST, port, timeout=60)
    conn.request(method, target, headers=headers)
    r = conn.getresponse()
    r.body = r.read()
    conn.close()
    return r


@pytest.mark.parametrize(
    ("spec", "first", "last"),
    [
        ("bytes=0-99", 0, 99),
        ("bytes=150000-", 150000, len(CLIP) - 1),
        ("bytes=-500", len(CLIP) - 500, len(CLIP) - 1),
        ("bytes=199990-300000", 199990, len(CLIP) - 1),  # cut at the end
        ("bytes=7-7", 7, 7),
    ],
)
def test_a_range_request_gets_that_part_with_206(server, spec, first, last):
    port = server[0].server_address[1]
    r = request(port, "GET", "/p/x/clip.mp4", {"Range": spec})
    assert r.status == 206
    assert r.getheader("Content-Range") == f"bytes {first}-{last}/{len(CLIP)}"
    assert r.getheader("Accept-Ranges") == "bytes"
    assert int(r.getheader("Content-Length")) == last - first + 1
    assert r.body == CLIP[first : last + 1]
    h = request(port, "HEAD", "/p/x/clip.mp4", {"Range": spec})  # HEAD: the same headers
    assert h.status == 206 and h.body == b""
    assert h.getheader("Content-Range") == r.getheader("Content-Range")


def test_a_range_past_the_end_is_416_and_an_odd_one_gets_the_whole_file(server):
    port = server[0].server_address[1]
    r = request(port, "GET", "/p/x/clip.mp4", {"Range": f"bytes={len(CLIP)}-"})
    assert r.status == 416 and r.getheader("Content-Range") == f"bytes */{len(CLIP)}"
    for odd in ("bytes=5-2", "items=0-3", "bytes=0-1,5-9", "bytes=x-", "bytes=-"):
        r = request(port, "GET", "/p/x/clip.mp4", {"Range": odd})
        assert (r.status, r.body) == (200, CLIP), odd
    r = request(port, "GET", "/p/x/clip.mp4", {})
    assert r.status == 200 and r.getheader("Accept-Ranges") == "bytes" and r.body == CLIP


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 50),
    st.one_of(st.none(), st.integers(0, 60)),
    st.one_of(st.none(), st.integers(0, 60)),
)
def test_byte_range_agrees_with_slicing(size, a, b):
    """Every single-range form against Python's slicing of a ``size``-byte file."""
    from dmpano.view.server import byte_range

    data = bytes(range(size))
    spec = f"bytes={'' if a is None else a}-{'' if b is None else b}"
    got = byte_range(spec, size)
    if (a is None and b is None) or (a is not None and b is not None and b < a):
        assert got is None
    elif a is None:  # the last b bytes
        if b == 0 or size == 0:
            assert got == "unsatisfiable"
        else:
            assert data[got[0] : got[1] + 1] == data[-b:]
    elif a >= size:
        assert got == "unsatisfiable"
    else:
        end = size if b is None else min(b + 1, size)
        assert data[got[0] : got[1] + 1] == data[a:end]


def test_text_goes_gzip_to_a_browser_that_takes_it(server, site):
    import gzip

    page = ("<!doctype html><title>t</title>" + "<p>panorama</p>" * 400).encode()
    (site.dist / "index.html").write_bytes(page)
    port = server[0].server_address[1]
    for target, raw in (("/index.html", page), ("/site.json", site.site_json)):
        r = request(port, "GET", target, {"Accept-Encoding": "gzip, deflate, br"})
        assert r.status == 200 and r.getheader("Content-Encoding") == "gzip", target
        assert r.getheader("Vary") == "Accept-Encoding"
        assert int(r.getheader("Content-Length")) == len(r.body)
        assert gzip.decompress(r.body) == raw
    assert len(request(port, "GET", "/index.html", {"Accept-Encoding": "gzip"}).body) * 10 < len(
        page
    )
    # none asked, refused (q=0), or a range: the file as stored
    for headers in ({}, {"Accept-Encoding": "gzip;q=0"}, {"Accept-Encoding": "br"}):
        r = request(port, "GET", "/index.html", headers)
        assert r.getheader("Content-Encoding") is None and r.body == page, headers
    r = request(port, "GET", "/index.html", {"Accept-Encoding": "gzip", "Range": "bytes=0-9"})
    assert r.status == 206 and r.body == page[:10] and r.getheader("Content-Encoding") is None
    # images and media are sent as they are
    r = request(port, "GET", "/p/x/clip.mp4", {"Accept-Encoding": "gzip"})
    assert r.getheader("Content-Encoding") is None and r.body == CLIP
    # a changed file is compressed again
    (site.dist / "index.html").write_bytes(page + b"<p>more</p>")
    r = request(port, "GET", "/index.html", {"Accept-Encoding": "gzip"})
    assert gzip.decompress(r.body) == page + b"<p>more</p>"


@pytest.mark.parametrize(
    ("header", "ok"),
    [("gzip", True), ("deflate, gzip;q=0.5", True), ("*", True), ("gzip;q=0", False),
     ("identity", False), (None, False), ("GZIP", True), ("gzip;q=x", False)],
)  # fmt: skip
def test_accepts_gzip(header, ok):
    from dmpano.view.server import accepts_gzip

    assert accepts_gzip(header) is ok
