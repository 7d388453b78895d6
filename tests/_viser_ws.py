"""A minimal viser websocket client for tests (no browser): what the web client sends.

Server -> client frames are viser's hybrid format (8-byte sizes, zstd msgpack, raw buffers);
client -> server frames are plain msgpack of a message dict with its ``type``. The client keeps
the GUI components it was sent (uuid -> message with ``props.label``) and the notifications,
so a test can press buttons, set numbers and click rays on the scene like a browser does.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import msgspec
import viser
import zstandard
from websockets.sync.client import connect


def decode_frame(raw: bytes) -> list[dict[str, Any]]:
    n_inner = int.from_bytes(raw[:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + n_comp], max_output_size=n_inner)
    return list(msgspec.msgpack.decode(inner).get("messages", ()))


class ViserWsClient:
    """One websocket client of a viser server (a reader thread stores what arrives)."""

    def __init__(
        self,
        port: int,
        host: str = "127.0.0.1",
        timeout: float = 10.0,
        *,
        origin: str | None = None,
        headers: dict[str, str] | None = None,
        path: str = "",
    ) -> None:
        self.ws = connect(
            f"ws://{host}:{port}{path}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            open_timeout=timeout,
            close_timeout=2,
            origin=origin,
            additional_headers=headers,
        )
        self.gui: dict[str, dict[str, Any]] = {}
        self.notifications: list[dict[str, Any]] = []
        self.scene_nodes: set[str] = set()
        self.updates: list[tuple[str, dict[str, Any]]] = []  # every GuiUpdateMessage received
        self.replay_done = threading.Event()  # the server's initial state has fully arrived
        self.n_frames = 0
        self.n_messages = 0
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        # viser counts a client as connected (scene clicks, notifications) after its first camera.
        self.send_camera((0.5, 0.5, 3.0), (0.5, 0.5, 0.5))

    def send_camera(self, position, look_at, fov: float = 1.0) -> None:
        """Report a camera (the browser sends one on connect and whenever it moves)."""
        import numpy as np

        from app.studio.painting import CameraView

        cam = CameraView.look_at(np.asarray(position), np.asarray(look_at), up=[0, 1, 0],
                                 fov=fov, aspect=1.5)  # fmt: skip
        self._send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": [float(v) for v in cam.wxyz],
                "position": [float(v) for v in position],
                "fov": float(fov),
                "near": 0.01,
                "far": 100.0,
                "image_height": 600,
                "image_width": 900,
                "look_at": [float(v) for v in look_at],
                "up_direction": [0.0, 1.0, 0.0],
            }
        )

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception as e:  # closed by the server or by close()
                if not self._closed.is_set():
                    self.error = e
                return
            if not isinstance(raw, bytes):
                continue
            msgs = decode_frame(raw)
            with self._lock:
                self.n_frames += 1
                self.n_messages += len(msgs)
                for m in msgs:
                    t = str(m.get("type", ""))
                    if t == "GuiUpdateMessage":
                        self.updates.append((m.get("uuid"), dict(m.get("updates", {}))))
                    elif t == "ReplayDoneMessage":
                        self.replay_done.set()
                    if t.startswith("Gui") and "uuid" in m and isinstance(m.get("props"), dict):
                        self.gui[m["uuid"]] = m
                    elif t == "GuiUpdateMessage" and m.get("uuid") in self.gui:
                        g = self.gui[m["uuid"]]
                        for k, v in dict(m.get("updates", {})).items():
                            if k in g.get("props", {}):
                                g["props"][k] = v
                            else:
                                g[k] = v
                    elif t == "GuiRemoveMessage":
                        self.gui.pop(m.get("uuid"), None)
                    elif "Notification" in t:
                        self.notifications.append(m)
                    elif t == "RemoveSceneNodeMessage":
                        self.scene_nodes.discard(m.get("name"))
                    elif isinstance(m.get("name"), str) and m["name"].startswith("/"):
                        self.scene_nodes.add(m["name"])

    def uuid(self, label: str, timeout: float = 20.0) -> str:
        """The uuid of the first GUI component with this label (waits for it to arrive)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            with self._lock:
                for u, m in self.gui.items():
                    if m["props"].get("label") == label:
                        return u
            time.sleep(0.05)
        raise AssertionError(f"no GUI component labelled {label!r} arrived in {timeout} s")

    def value(self, label: str) -> Any:
        u = self.uuid(label)
        with self._lock:
            return self.gui[u].get("value")

    def props(self, label: str) -> dict[str, Any]:
        u = self.uuid(label)
        with self._lock:
            return dict(self.gui[u]["props"])

    def _send(self, msg: dict[str, Any]) -> None:
        with self._send_lock:
            self.ws.send(msgspec.msgpack.encode(msg))

    def set(self, label: str, value: Any) -> None:
        """Change a GUI input (number, dropdown, checkbox) as the browser does."""
        msg = {"type": "GuiUpdateMessage", "uuid": self.uuid(label), "updates": {"value": value}}
        self._send(msg)

    def click(self, label: str) -> None:
        """Press a button."""
        self.set(label, True)

    def click_scene(self, origin, direction, modifier: str | None = None) -> None:
        """A click on the 3D canvas: the camera ray through the clicked pixel."""
        self._send(
            {
                "type": "ScenePointerMessage",
                "event_type": "click",
                "ray_origin": [float(v) for v in origin],
                "ray_direction": [float(v) for v in direction],
                "screen_pos": [[0.5, 0.5]],
                "modifier": modifier,
            }
        )

    def close(self) -> None:
        self._closed.set()
        try:
            self.ws.close()
        except Exception:
            pass
        self._reader.join(5)
