"""Who may use the studio: Host and Origin checks and the access token (pure policy, no viser).

The studio's websocket gives full control of the session (scene, ROI, plans, every stored run),
so every websocket handshake and every page request passes :meth:`AccessPolicy.check` first
(app/studio/viser_hooks.py puts it in front of viser's HTTP/websocket server):

* **Host** (DNS rebinding): on a loopback bind the ``Host`` header must name a loopback host
  (``localhost``, ``127.x.x.x``, ``[::1]``) or the host of an ``--allow-origin``; a page on
  ``evil.example`` that re-points its name to 127.0.0.1 is refused.
* **Origin** (cross-site websockets; browsers always send it on a websocket handshake): it must
  equal the page's own origin (the ``Host`` it connects to) or be listed with
  ``--allow-origin`` (a reverse proxy's public address). ``Origin: null`` (sandboxed frames,
  ``file://`` and ``data:`` pages) is refused. A handshake **without** ``Origin`` does not come
  from a web page (browsers cannot omit it); it is accepted, subject to the token.
* **Token**: required whenever the server listens on a non-loopback address (generated when not
  given), optional otherwise. A browser presents it once in the URL (``/?token=…``): the reply
  stores it in an HttpOnly, SameSite=Strict cookie and redirects to the same page without it,
  so it leaves the address bar; the websocket handshake then carries the cookie. Scripts may
  send ``Authorization: Bearer …`` or ``?token=…`` on the websocket URL instead.
"""

from __future__ import annotations

import dataclasses
import hmac
import http
import http.cookies
import ipaddress
import secrets
import urllib.parse
from collections.abc import Iterable

LOOPBACK_NAMES = ("localhost", "localhost.localdomain", "ip6-localhost")
COOKIE_MAX_AGE_S = 30 * 24 * 3600


def is_loopback_host(host: str) -> bool:
    """True for ``127.0.0.1``, ``::1``, ``localhost`` … (a bind or a Host header's name)."""
    h = (host or "").strip().strip("[]").lower()
    if h in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def _b(text: str) -> bytes:
    """Bytes of a header value whatever it holds (compare_digest needs bytes or ASCII)."""
    return str(text).encode("utf-8", "surrogateescape")


def new_token() -> str:
    """A fresh random access token (144 bits, URL-safe)."""
    return secrets.token_urlsafe(18)


def normalize_origin(origin: str) -> str:
    """``scheme://host[:port]`` in lower case; raises ValueError for anything else."""
    o = (origin or "").strip().rstrip("/")
    parts = urllib.parse.urlsplit(o)
    if parts.scheme not in ("http", "https") or not parts.netloc or parts.path or parts.query:
        raise ValueError(
            f"--allow-origin {origin!r} must look like https://studio.example.org[:port] "
            "(scheme and host, no path)"
        )
    if "@" in parts.netloc or "*" in parts.netloc:
        raise ValueError(f"--allow-origin {origin!r}: no user info or wildcards")
    return f"{parts.scheme}://{parts.netloc.lower()}"


def _host_name(host_header: str) -> str:
    """The name part of a Host header (``[::1]:8080`` -> ``::1``, ``a.b:80`` -> ``a.b``)."""
    try:
        return (urllib.parse.urlsplit("//" + (host_header or "")).hostname or "").lower()
    except ValueError:
        return ""


@dataclasses.dataclass(frozen=True)
class Decision:
    """Outcome of :meth:`AccessPolicy.check`: allow (``status`` None) or refuse / redirect."""

    status: http.HTTPStatus | None = None
    message: str = ""
    set_cookie: str | None = None
    location: str | None = None

    @property
    def allowed(self) -> bool:
        return self.status is None


ALLOW = Decision()


@dataclasses.dataclass(frozen=True)
class AccessPolicy:
    """The access rules of one studio.

    Attributes:
        bind_host: the address the server listens on (decides the Host check).
        port: the bound port (names the cookie, so studios on one machine keep their own).
        token: the access token, or None (no token needed; only allowed on loopback binds).
        allow_origins: extra allowed browser origins (normalised ``scheme://host[:port]``).
    """

    bind_host: str
    port: int
    token: str | None = None
    allow_origins: tuple[str, ...] = ()

    @classmethod
    def create(
        cls, bind_host: str, port: int, token: str | None, allow_origins: Iterable[str] = ()
    ) -> AccessPolicy:
        """Checked policy: a non-loopback bind always gets a token (a fresh one if None)."""
        token = (token or "").strip() or None
        if token is not None and (len(token) < 8 or not token.isprintable() or " " in token):
            raise ValueError("the access token must be at least 8 printable characters, no spaces")
        if token is None and not is_loopback_host(bind_host):
            token = new_token()
        origins = tuple(dict.fromkeys(normalize_origin(o) for o in allow_origins if o.strip()))
        return cls(bind_host=bind_host, port=int(port), token=token, allow_origins=origins)

    @property
    def cookie_name(self) -> str:
        return f"tsvec_token_{self.port}"

    def with_port(self, port: int) -> AccessPolicy:
        return dataclasses.replace(self, port=int(port))

    # ---- the checks ------------------------------------------------------------------------
    def host_ok(self, host_header: str) -> bool:
        if not is_loopback_host(self.bind_host):
            return True  # reachable under any name; the token protects it
        name = _host_name(host_header)
        if is_loopback_host(name):
            return True
        return any(_host_name(urllib.parse.urlsplit(o).netloc) == name for o in self.allow_origins)

    def origin_ok(self, origins: list[str], host_header: str) -> tuple[bool, str]:
        """``(ok, why)`` for the Origin header(s) of a websocket handshake."""
        if not origins:
            return True, "no Origin (not a web page)"
        if len(origins) > 1:
            return False, "several Origin headers"
        origin = origins[0].strip()
        if origin.lower() == "null":
            return False, "Origin 'null' (sandboxed or file:// page)"
        try:
            o = normalize_origin(origin)
        except ValueError:
            return False, f"malformed Origin {origin[:80]!r}"
        if o in self.allow_origins:
            return True, "allowed origin"
        if urllib.parse.urlsplit(o).netloc == (host_header or "").strip().lower():
            return True, "same origin"
        return False, f"foreign Origin {o[:80]!r}"

    def token_ok(self, presented: str | None) -> bool:
        if self.token is None:
            return True
        if not presented:
            return False
        return hmac.compare_digest(_b(presented), _b(self.token))

    def presented_token(self, headers, query: dict[str, list[str]]) -> tuple[str | None, str]:
        """The token a request carries and where: cookie, ``Authorization: Bearer``, query."""
        auths = list(headers.get_all("Authorization"))
        auth = str(auths[0]) if len(auths) == 1 else ""
        if auth.lower().startswith("bearer "):
            return auth[7:].strip(), "header"
        cookie = http.cookies.SimpleCookie()
        for raw in headers.get_all("Cookie"):
            try:
                cookie.load(raw)
            except http.cookies.CookieError:
                continue
        if self.cookie_name in cookie:
            return cookie[self.cookie_name].value, "cookie"
        if query.get("token"):
            return query["token"][0], "query"
        return None, ""

    def check(self, path: str, headers, *, websocket: bool) -> Decision:
        """Decide one request (``path`` with its query, ``headers`` a websockets Headers)."""
        hosts = list(headers.get_all("Host"))
        host = hosts[0] if len(hosts) == 1 else ""
        if len(hosts) > 1 or not self.host_ok(host):
            return Decision(
                http.HTTPStatus.FORBIDDEN,
                f"Host {host[:80]!r} is not allowed: open the studio at 127.0.0.1 or localhost, "
                "or start it with --allow-origin for a proxy's address.",
            )
        split = urllib.parse.urlsplit(path)
        query = urllib.parse.parse_qs(split.query)
        if websocket:
            ok, why = self.origin_ok(list(headers.get_all("Origin")), host)
            if not ok:
                return Decision(
                    http.HTTPStatus.FORBIDDEN,
                    f"websocket refused: {why}; start the studio with --allow-origin "
                    "ORIGIN for a reverse proxy",
                )
            token, _ = self.presented_token(headers, query)
            if not self.token_ok(token):
                return Decision(http.HTTPStatus.UNAUTHORIZED, "websocket refused: access token")
            return ALLOW
        if self.token is None:
            return ALLOW
        if query.get("token"):
            if not self.token_ok(query["token"][0]):
                return Decision(http.HTTPStatus.UNAUTHORIZED, _TOKEN_PAGE_WRONG)
            # Keep it in a cookie and drop it from the address bar (and from the history entry
            # the user would otherwise bookmark or share).
            rest = urllib.parse.urlencode(
                [(k, v) for k, vs in query.items() if k != "token" for v in vs]
            )
            secure = "https" in [str(v).lower() for v in headers.get_all("X-Forwarded-Proto")]
            return Decision(
                http.HTTPStatus.SEE_OTHER,
                "access token accepted",
                set_cookie=(
                    f"{self.cookie_name}={self.token}; Path=/; Max-Age={COOKIE_MAX_AGE_S}; "
                    f"HttpOnly; SameSite=Strict{'; Secure' if secure else ''}"
                ),
                location=(split.path or "/") + (f"?{rest}" if rest else ""),
            )
        token, _ = self.presented_token(headers, query)
        if self.token_ok(token):
            return ALLOW
        return Decision(http.HTTPStatus.UNAUTHORIZED, _TOKEN_PAGE_MISSING)


_TOKEN_PAGE_MISSING = (
    "This tsvec studio needs its access token. Open the address the server printed "
    "(http://HOST:PORT/?token=...), or ask whoever runs it (tsvec serve --token / TSVEC_TOKEN)."
)
_TOKEN_PAGE_WRONG = "Wrong access token: use the address the server printed at start."
