"""The only place where the studio reaches into viser's internals (viser 1.1; checked at start).

Why: viser runs its own HTTP + websocket server (``viser.infra.WebsockServer``, built on
``websockets.asyncio.server.serve``) and offers no hook for the opening handshake or for
incoming GUI values. The studio needs both:

1. **Access control** (app/studio/access.py) must decide *before* a websocket is accepted,
   otherwise the full session state is already on its way. websockets' documented
   ``process_request`` hook is where that belongs; viser passes its own (which serves the web
   client) to ``serve()`` inside its server thread. :func:`gated_serve` wraps ``serve`` while
   the ViserServer starts, so our gate runs first and viser's page server after it.
2. **GUI values** must be checked *before* viser stores them and echoes them to the other
   browsers: one ``Seed = 1e300`` made viser's state encoder fail (ints > 2**64) and closed
   every connection until a restart. :func:`install_gui_gate` wraps viser's handler of
   ``GuiUpdateMessage``; a refused value is neither stored nor echoed.

Both raise at start if viser changed shape (the studio must not run unprotected), and
tests/test_studio_access.py checks them against the installed viser.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from typing import Any

_SERVE_PATCH_LOCK = threading.Lock()

Gate = Callable[[Any, Any], Any]  # (ServerConnection, Request) -> Response | None | Awaitable


@contextlib.contextmanager
def gated_serve(gate: Gate) -> Iterator[list[bool]]:
    """While open, ``websockets.asyncio.server.serve`` runs ``gate`` before any
    ``process_request`` given to it. Yields a list that gets one entry per server started
    (empty afterwards: the gate was not installed)."""
    import websockets.asyncio.server as wss

    installed: list[bool] = []
    original = wss.serve

    def serve(handler, *args, process_request=None, **kwargs):
        inner = process_request

        def chained(connection, request):
            response = gate(connection, request)
            if response is not None:
                return response
            return inner(connection, request) if inner is not None else None

        installed.append(True)
        return original(handler, *args, process_request=chained, **kwargs)

    with _SERVE_PATCH_LOCK:  # viser calls serve() in its thread before ViserServer() returns
        wss.serve = serve
        try:
            yield installed
        finally:
            wss.serve = original


def install_gui_gate(server: Any, accept: Callable[[int, Any], Awaitable[bool] | bool]) -> None:
    """Run ``accept(client_id, GuiUpdateMessage)`` before viser handles a GUI update; the
    message reaches viser (stored, echoed, callbacks) only when it returns True."""
    from viser import _messages

    ws = server._websock_server
    handlers = ws._incoming_handlers.get(_messages.GuiUpdateMessage, [])
    original = server.gui._handle_gui_updates
    i = next((k for k, cb in enumerate(handlers) if cb == original), None)
    if i is None:
        raise RuntimeError(
            "viser's GUI update handler was not found: the installed viser is not supported "
            "(GUI values could not be validated)"
        )

    async def gated(client_id, message) -> None:
        ok = accept(client_id, message)
        if asyncio.iscoroutine(ok):
            ok = await ok
        if ok:
            await original(client_id, message)

    handlers[i] = gated


def send_to_client(server: Any, client_id: int, message: Any) -> bool:
    """Queue a message for one client only (restoring a refused value in its widget)."""
    client = server.get_clients().get(client_id)
    if client is None:
        return False
    client._websock_connection.queue_message(message)
    return True


def gui_update_message(uuid: str, updates: dict[str, Any]) -> Any:
    from viser import _messages

    return _messages.GuiUpdateMessage(uuid, updates)


async def probe_websocket(port: int, headers: dict[str, str], timeout: float) -> str | None:
    """Open a websocket to our own server and read the whole initial state, up to viser's
    end-of-replay marker. Returns None when that works, else what failed (one line).

    This is what a browser does on connect, so it fails exactly when browsers cannot use the
    studio (e.g. a state that cannot be encoded closes every connection with 1011)."""
    import msgspec
    import viser
    import websockets.asyncio.client
    import zstandard

    t0 = time.monotonic()
    try:
        async with asyncio.timeout(timeout):
            async with websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{port}",
                subprotocols=[f"viser-v{viser.__version__}"],
                additional_headers=headers,
                max_size=None,
                open_timeout=timeout,
                close_timeout=1,
            ) as ws:
                dctx = zstandard.ZstdDecompressor()
                while True:
                    raw = await ws.recv()
                    if not isinstance(raw, bytes) or len(raw) < 16:
                        continue
                    n_inner = int.from_bytes(raw[:8], "little")
                    n_comp = int.from_bytes(raw[8:16], "little")
                    inner = dctx.decompress(raw[16 : 16 + n_comp], max_output_size=n_inner)
                    for m in msgspec.msgpack.decode(inner).get("messages", ()):
                        if m.get("type") == "ReplayDoneMessage":
                            return None
    except TimeoutError:
        return f"websocket: no complete state within {time.monotonic() - t0:.1f} s"
    except Exception as e:  # noqa: BLE001 - any failure is the answer
        return f"websocket: {type(e).__name__}: {str(e)[:120]}"


def gui_input_handle(server: Any, uuid: str) -> Any:
    """The server-wide GUI input handle with this uuid (None if there is none)."""
    return server.gui._gui_input_handle_from_uuid.get(uuid)


def run_javascript(server: Any, client_id: int, source: str) -> bool:
    """Run a script in one browser (viser's ``RunJavascriptMessage``, which viser itself uses
    to load plotly.js); app/studio/tabs.py uses it to learn which tab a browser shows."""
    from viser import _messages

    return send_to_client(server, client_id, _messages.RunJavascriptMessage(source=source))


def limit_uploads(
    server: Any,
    *,
    cap_mb: float,
    inflight_mb: float,
    stall_s: Callable[[], float],
    refuse: Callable[[Any, str, str], None],
) -> Callable[[], None] | None:
    """Refuse oversized uploads while they arrive (viser buffers a whole upload in memory
    before the button callback sees it), through viser's file-transfer message handlers.

    An upload over ``cap_mb``, one that would take the unfinished uploads together over
    ``inflight_mb``, and one that sends nothing for ``stall_s()`` seconds (read each time: it
    may change) is dropped and
    ``refuse(client, file name, why)`` called (client None when it left). Returns the function
    that drops stalled uploads (call it periodically), or None when viser has no such handlers
    (then only the size check after an upload applies)."""
    try:
        from viser import _messages

        ws = server._websock_server
        states = server.gui._current_file_upload_states
    except Exception:
        return None
    cap = int(cap_mb * 1e6)
    inflight_cap = int(inflight_mb * 1e6)
    last_seen: dict[str, float] = {}  # transfer uuid -> when it last sent a part

    def drop(client_id, transfer_uuid: str, name: str, why: str) -> None:
        last_seen.pop(transfer_uuid, None)
        if states.pop(transfer_uuid, None) is None:
            return
        refuse(server.get_clients().get(client_id), name, why)

    def too_big(size: float) -> str:
        return (
            f"is {size / 1e6:.1f} MB, over the {cap_mb:g} MB limit: "
            "decimate the mesh or start the server with a larger --max-upload-mb"
        )

    def on_start(client_id, msg) -> None:
        if int(msg.size_bytes) > cap:
            drop(client_id, msg.transfer_uuid, msg.filename, too_big(msg.size_bytes))
            return
        others = sum(
            int(st.get("total_bytes", 0) or 0)
            for k, st in list(states.items())
            if k != msg.transfer_uuid
        )
        if others + int(msg.size_bytes) > inflight_cap:
            busy = (
                f"was refused: {others / 1e6:.1f} MB of other uploads are still arriving "
                f"(at most {inflight_mb:g} MB at a time); try again when they finish"
            )
            drop(client_id, msg.transfer_uuid, msg.filename, busy)
            return
        last_seen[msg.transfer_uuid] = time.monotonic()

    def on_part(client_id, msg) -> None:
        st = states.get(msg.transfer_uuid)
        if st is None:
            last_seen.pop(msg.transfer_uuid, None)
            return
        last_seen[msg.transfer_uuid] = time.monotonic()
        if st.get("transferred_bytes", 0) > cap:
            drop(client_id, msg.transfer_uuid, st.get("filename", ""),
                 too_big(st["transferred_bytes"]))  # fmt: skip

    def drop_stalled() -> None:
        now = time.monotonic()
        for k, t in list(last_seen.items()):
            st = states.get(k)
            if st is None:
                last_seen.pop(k, None)
            elif now - t > float(stall_s()):
                drop(st.get("client_id"), k, str(st.get("filename", "")),
                     f"sent nothing for {now - t:.0f} s and was dropped")  # fmt: skip

    ws.register_handler(_messages.FileTransferStartUpload, on_start)
    ws.register_handler(_messages.FileTransferPart, on_part)
    return drop_stalled
