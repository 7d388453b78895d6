"""The studio's HTTP front door: access control before viser sees a request, and ``/healthz``.

:class:`HttpGate` runs on viser's event loop for every HTTP request and websocket handshake
(installed by :func:`app.studio.viser_hooks.gated_serve`). It asks the
:class:`~app.studio.access.AccessPolicy`, answers ``/healthz`` itself (200 when the worker
reports and a websocket of its own receives the whole state, else 503) and lets everything
else through to viser.
"""

from __future__ import annotations

import hmac
import http
import json
import logging
import secrets
from collections.abc import Callable
from typing import Any

from .access import AccessPolicy
from .viser_hooks import probe_websocket

log = logging.getLogger("tsvec.studio")


def _response(status: int, phrase: str, content_type: str, body: bytes, extra=()) -> Any:
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    h = Headers(
        [
            ("Content-Type", content_type),
            ("Content-Length", str(len(body))),
            ("Cache-Control", "no-store"),
            ("Connection", "close"),
        ]
    )
    for k, v in extra:
        h[k] = v
    return Response(status, phrase, h, body)


class HttpGate:
    """Decides every request before viser (event loop thread).

    Args:
        access: the policy (``access`` may be replaced once the port is known).
        port: the server's port, read when ``/healthz`` probes it.
        problems: why the studio cannot serve, apart from the websocket (empty: healthy).
        job: the slot of the running job (None: idle), for ``/healthz``'s JSON.
        worker: the worker (liveness and heartbeat age in ``/healthz``).
        health_timeout_s: how long ``/healthz`` waits for its own websocket's full state.
    """

    def __init__(
        self,
        access: AccessPolicy,
        *,
        port: Callable[[], int],
        problems: Callable[[], list[str]],
        worker: Any,
        health_timeout_s: float,
    ) -> None:
        self.access = access
        self._port = port
        self._problems = problems
        self._worker = worker
        self._timeout = float(health_timeout_s)
        self._probe_secret = secrets.token_urlsafe(24)  # /healthz's own websocket

    def __call__(self, connection: Any, request: Any) -> Any:
        """None lets viser serve the request; else an HTTP response refusing / redirecting it,
        or a coroutine (``/healthz``)."""
        headers = request.headers
        websocket = str(headers.get("Upgrade", "")).lower() == "websocket"
        route = request.path.partition("?")[0]
        probe = [v.encode("utf-8", "surrogateescape") for v in headers.get_all("X-Tsvec-Probe")]
        if websocket and probe and hmac.compare_digest(probe[0], self._probe_secret.encode()):
            return None  # /healthz's own probe (the secret never leaves this process)
        if not websocket and route in ("/healthz", "/healthz/"):
            hosts = list(headers.get_all("Host"))
            if len(hosts) != 1 or not self.access.host_ok(hosts[0]):
                return connection.respond(http.HTTPStatus.FORBIDDEN, "Host not allowed\n")
            return self._healthz()
        d = self.access.check(request.path, headers, websocket=websocket)
        if d.allowed:
            return None
        log.log(
            logging.DEBUG if d.location else logging.WARNING,
            "refused %s %s: %s",
            "websocket" if websocket else "GET",
            route[:80],
            d.message,
            extra={"event": "access_refused" if not d.location else "token_accepted",
                   "status": int(d.status), "websocket": websocket},
        )  # fmt: skip
        extra = []
        if d.set_cookie:
            extra.append(("Set-Cookie", d.set_cookie))
        if d.location:
            extra.append(("Location", d.location))
        body = (d.message + "\n").encode()
        return _response(int(d.status), d.status.phrase, "text/plain; charset=utf-8", body, extra)

    async def _healthz(self) -> Any:
        """``GET /healthz``: JSON, 200 when healthy, else 503."""
        problems = self._problems()
        ws_error = await probe_websocket(
            self._port(), {"X-Tsvec-Probe": self._probe_secret}, self._timeout
        )
        if ws_error:
            problems.append(ws_error)
        cur = self._worker.current()
        doc = {
            "ok": not problems,
            "problems": problems,
            "worker_alive": bool(self._worker.alive),
            "worker_heartbeat_age_s": round(self._worker.heartbeat_age(), 1),
            "job": None if cur is None else cur[1],
            "websocket": "ok" if not ws_error else "failed",
        }
        if problems:
            log.warning("health check failed: %s", "; ".join(problems),
                        extra={"event": "health_failed"})  # fmt: skip
        body = (json.dumps(doc) + "\n").encode()
        ok = not problems
        return _response(200 if ok else 503, "OK" if ok else "Service Unavailable",
                         "application/json", body)  # fmt: skip
