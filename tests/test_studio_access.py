"""Access control and health of a real studio (loopback, port 0): Origin and Host checks, the
access token (URL once, then a cookie), and a ``/healthz`` that fails when the websocket
server or the worker is wedged. Also checks that the viser hooks (app/studio/viser_hooks.py)
still fit the installed viser."""

from __future__ import annotations

import http.client
import json
import threading
import time

import pytest
from _tiny_studio import make_tiny_studio
from _viser_ws import ViserWsClient
from websockets.datastructures import Headers
from websockets.exceptions import InvalidStatus

from app.studio.access import AccessPolicy, is_loopback_host, normalize_origin

TOKEN = "test-token-0123456789"
PROXY = "https://studio.example.org"


# ---- the policy on its own -------------------------------------------------------------------
def _h(**kw) -> Headers:
    h = Headers()
    for k, v in kw.items():
        for item in v if isinstance(v, list) else [v]:
            h[k.replace("_", "-")] = item
    return h


def test_policy_origin_rules():
    p = AccessPolicy.create("127.0.0.1", 8080, None, [PROXY])
    ws = dict(websocket=True)
    host = "127.0.0.1:8080"
    assert p.check("/", _h(Host=host, Origin="http://127.0.0.1:8080"), **ws).allowed
    assert p.check("/", _h(Host="localhost:8080", Origin="http://localhost:8080"), **ws).allowed
    assert p.check("/", _h(Host=host), **ws).allowed  # no Origin: not a web page
    assert p.check("/", _h(Host=host, Origin=PROXY), **ws).allowed
    for bad in ("http://evil.example", "null", "http://127.0.0.1:9999", "file://", "x"):
        d = p.check("/", _h(Host=host, Origin=bad), **ws)
        assert d.status == 403 and "Origin" in d.message, (bad, d)
    d = p.check("/", _h(Host=host, Origin=["http://127.0.0.1:8080", "http://evil.example"]), **ws)
    assert d.status == 403
    # DNS rebinding: a page on evil.example re-pointed to 127.0.0.1 is same-origin by name.
    d = p.check("/", _h(Host="evil.example:8080", Origin="http://evil.example:8080"), **ws)
    assert d.status == 403 and "Host" in d.message
    assert not p.check("/", _h(Host="evil.example:8080"), websocket=False).allowed
    # The proxy's host may reach a loopback studio (nginx `proxy_set_header Host $host`).
    assert p.check("/", _h(Host="studio.example.org", Origin=PROXY), **ws).allowed


def test_policy_token_rules():
    assert AccessPolicy.create("127.0.0.1", 1, None).token is None
    for host in ("0.0.0.0", "192.168.1.5", "::", "studio.lan"):
        assert AccessPolicy.create(host, 1, None).token, host  # always a token off loopback
    assert is_loopback_host("::1") and is_loopback_host("[::1]") and is_loopback_host("127.3.2.1")
    with pytest.raises(ValueError):
        AccessPolicy.create("127.0.0.1", 1, "short")
    for bad in ("studio.example.org", "https://a.b/path", "https://*.b", "ftp://a.b"):
        with pytest.raises(ValueError):
            normalize_origin(bad)
    p = AccessPolicy.create("0.0.0.0", 8080, TOKEN)
    h = "10.0.0.2:8080"
    same = "http://10.0.0.2:8080"
    assert p.check("/", _h(Host=h, Origin=same), websocket=True).status == 401
    assert p.check("/?token=nope", _h(Host=h, Origin=same), websocket=True).status == 401
    assert p.check(f"/?token={TOKEN}", _h(Host=h), websocket=True).allowed
    assert p.check("/", _h(Host=h, Authorization=f"Bearer {TOKEN}"), websocket=True).allowed
    cookie = f"other=1; {p.cookie_name}={TOKEN}"
    assert p.check("/", _h(Host=h, Origin=same, Cookie=cookie), websocket=True).allowed
    # Pages: the token once in the URL -> cookie + redirect without it.
    assert p.check("/", _h(Host=h), websocket=False).status == 401
    assert p.check("/?token=nope", _h(Host=h), websocket=False).status == 401
    d = p.check(f"/?a=1&token={TOKEN}", _h(Host=h), websocket=False)
    assert d.status == 303 and d.location == "/?a=1"
    assert f"{p.cookie_name}={TOKEN}" in d.set_cookie
    assert "HttpOnly" in d.set_cookie and "SameSite=Strict" in d.set_cookie
    assert "Secure" not in d.set_cookie
    d = p.check(f"/?token={TOKEN}", _h(Host=h, X_Forwarded_Proto="https"), websocket=False)
    assert "Secure" in d.set_cookie
    assert p.check("/", _h(Host=h, Cookie=cookie), websocket=False).allowed


# ---- a live studio -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = make_tiny_studio(tmp_path_factory, token=TOKEN, allow_origins=(PROXY,))
    yield s
    s.close()


def _request(port, path, headers=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    c.request("GET", path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r.status, dict(r.getheaders()), body


def _refused(port, **kw) -> int:
    with pytest.raises(InvalidStatus) as ei:
        ViserWsClient(port, **kw)
    return ei.value.response.status_code


def test_websocket_refusals(studio):
    port = studio.port
    same = f"http://127.0.0.1:{port}"
    assert _refused(port, origin="http://evil.example") == 403
    assert _refused(port, origin="null") == 403
    assert _refused(port, origin=f"http://127.0.0.1:{port + 1}") == 403
    assert _refused(port, origin=same) == 401  # right origin, no token
    assert _refused(port, origin=same, path="/?token=wrong-token-xyz") == 401
    assert _refused(port, origin=same, headers={"Cookie": f"{studio.access.cookie_name}=x"}) == 401
    assert _refused(port, headers={"Host": "evil.example"}) == 403  # DNS rebinding
    assert _refused(port, origin=same, headers={"X-Tsvec-Probe": "guess"}) == 401
    assert studio.server.get_clients() == {}, "a refused websocket became a client"


def test_token_once_in_the_url_then_cookie(studio):
    port = studio.port
    status, _, body = _request(port, "/")
    assert status == 401 and b"access token" in body and b"<html" not in body.lower()
    assert _request(port, "/?token=wrong")[0] == 401
    status, headers, _ = _request(port, f"/?token={TOKEN}")
    assert status == 303 and headers["Location"] == "/"
    cookie = headers["Set-Cookie"].split(";")[0]
    assert cookie == f"{studio.access.cookie_name}={TOKEN}"
    status, _, body = _request(port, "/", {"Cookie": cookie})
    assert status == 200 and b"<html" in body.lower()
    # The browser's websocket (same origin, the cookie) gets the session.
    c = ViserWsClient(port, origin=f"http://127.0.0.1:{port}", headers={"Cookie": cookie})
    try:
        assert c.value("Seed") is not None
    finally:
        c.close()
    # Behind the proxy (its origin allowed), a script with the bearer token.
    c = ViserWsClient(port, origin=PROXY, headers={"Authorization": f"Bearer {TOKEN}"})
    try:
        c.uuid("Plan")
    finally:
        c.close()
    assert studio.access_url.endswith(f"/?token={TOKEN}")


def test_healthz_ok(studio):
    status, headers, body = _request(studio.port, "/healthz")
    doc = json.loads(body)
    assert status == 200 and doc["ok"] and doc["websocket"] == "ok", doc
    assert headers["Content-Type"] == "application/json"
    assert _request(studio.port, "/healthz", {"Host": "evil.example"})[0] == 403


def test_healthz_fails_when_the_worker_is_wedged(studio):
    release = threading.Event()
    old = studio.options.worker_stall_s
    studio.options.worker_stall_s = 1.0
    try:
        studio.worker.submit("test", "a stuck job", lambda ctx: release.wait(30))
        time.sleep(2.5)
        status, _, body = _request(studio.port, "/healthz")
        doc = json.loads(body)
        assert status == 503 and any("wedged" in p for p in doc["problems"]), doc
    finally:
        release.set()
        studio.options.worker_stall_s = old
    assert studio.wait_idle(30)
    assert _request(studio.port, "/healthz")[0] == 200


@pytest.mark.browser
def test_real_browser_token_cookie_and_cross_origin_page(studio, tmp_path):
    """Chromium: the printed address (token in the URL) opens the studio and its websocket
    works from the cookie; a page served from another localhost port (issue 14: it read 553 KB
    of session state) cannot open the studio's websocket, although the browser would send the
    cookie (same site), because its Origin is foreign."""
    import http.server

    import viser
    from _chromium import launch
    from playwright.sync_api import sync_playwright

    evil_html = f"""<html><body><script>
      window.result = {{opened: false, bytes: 0, closed: false}};
      const ws = new WebSocket("ws://127.0.0.1:{studio.port}", ["viser-v{viser.__version__}"]);
      ws.binaryType = "arraybuffer";
      ws.onopen = () => {{ window.result.opened = true; }};
      ws.onmessage = (e) => {{ window.result.bytes += e.data.byteLength || 0; }};
      ws.onerror = () => {{ window.result.closed = true; }};
      ws.onclose = () => {{ window.result.closed = true; }};
    </script></body></html>"""
    (tmp_path / "index.html").write_text(evil_html)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(tmp_path), **k)

        def log_message(self, *a):
            pass

    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    try:
        with sync_playwright() as p:
            ctx = launch(p, str(tmp_path / "profile"))
            page = ctx.new_page()
            page.goto(studio.access_url)
            assert "token" not in page.url  # redirected without it
            page.get_by_role("button", name="Load scene").wait_for(timeout=60_000)
            cookies = {c["name"]: c for c in ctx.cookies()}
            assert cookies[studio.access.cookie_name]["httpOnly"]
            other = ctx.new_page()
            other.goto(f"http://127.0.0.1:{evil.server_address[1]}/index.html")
            other.wait_for_function("() => window.result && window.result.closed", timeout=20_000)
            result = other.evaluate("() => window.result")
            assert result == {"opened": False, "bytes": 0, "closed": True}, result
            ctx.close()
    finally:
        evil.shutdown()


def test_healthz_fails_when_the_websocket_state_cannot_be_sent(studio):
    """What issue 14 saw: one unencodable value in viser's state closes every websocket while
    ``GET /`` stays 200. /healthz must see it (this poisons the studio: keep it last)."""
    from app.studio.viser_hooks import gui_update_message

    studio.server._websock_server.queue_message(
        gui_update_message(studio.ui.status._impl.uuid, {"content": 10**30})
    )
    time.sleep(0.5)
    assert _request(studio.port, "/", {"Cookie": f"{studio.access.cookie_name}={TOKEN}"})[0] == 200
    status, _, body = _request(studio.port, "/healthz")
    doc = json.loads(body)
    assert status == 503 and doc["websocket"] == "failed", doc


def test_policy_survives_undecodable_headers():
    """websockets keeps non-ASCII header bytes as surrogates; a token check must refuse them,
    not raise (a raise would be a 500 from the handshake)."""
    from websockets.http11 import Request
    from websockets.streams import StreamReader

    raw = (
        b"GET /?token=\xff HTTP/1.1\r\nHost: x:8080\r\nAuthorization: Bearer \xe9\xff\r\n"
        b"Cookie: tsvec_token_8080=\xe9\r\nOrigin: http://x:8080\r\nUpgrade: websocket\r\n\r\n"
    )
    reader = StreamReader()
    reader.feed_data(raw)
    gen = Request.parse(reader.read_line)
    with pytest.raises(StopIteration) as stop:
        next(gen)
    request = stop.value.value
    p = AccessPolicy.create("0.0.0.0", 8080, TOKEN)
    assert p.check(request.path, request.headers, websocket=True).status == 401
    assert p.check("/", request.headers, websocket=False).status == 401
