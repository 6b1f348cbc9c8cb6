"""The viewer's server side: the port check, the running :class:`Viewer` with its playback thread, serving
until Ctrl-C.

The scene that a :class:`Viewer` shows is built in :mod:`skinfree.viz.viewer`.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Iterator

from skinfree.errors import SkinfreeError

if TYPE_CHECKING:
    import viser

    from skinfree.viz.viewer import Column

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080


def load_viser():
    """The viser module, or a one-line :class:`SkinfreeError` naming the extra that adds it."""
    try:
        import viser
    except ImportError:
        raise SkinfreeError("the viewer needs viser: pip install 'skinfree[viewer]'") from None
    return viser


def check_port_free(host: str, port: int) -> None:
    """Raise a one-line :class:`SkinfreeError` unless a server can listen on ``host``:``port``.

    viser itself moves on to the next free port silently; a user who asked for a port gets it or an error.
    """
    if not 0 <= int(port) <= 65535:
        raise SkinfreeError(f"--port must be 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        raise SkinfreeError(f"cannot resolve --host {host!r} ({e.strerror})") from None
    if port == 0:
        return
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: TIME_WAIT is no conflict
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind(addr)
            except OSError as e:
                if e.errno == errno.EADDRINUSE:
                    raise SkinfreeError(f"port {port} on {host} is in use (another viewer?): pick another "
                                        "with --port") from None
                raise SkinfreeError(f"cannot listen on {host}:{port} ({e.strerror})") from None


def start_server(host: str, port: int, label: str) -> "viser.ViserServer":
    """A viser server listening on ``host``:``port`` (0: a free port), or a one-line :class:`SkinfreeError`."""
    viser = load_viser()
    check_port_free(host, port)
    try:
        with quiet_viser():
            server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    except OSError as e:
        raise SkinfreeError(f"cannot start the viewer on {host}:{port} ({e.strerror or e})") from None
    if port != 0 and server.get_port() != port:  # taken between our check and viser's bind
        with quiet_viser():
            server.stop()
        raise SkinfreeError(f"port {port} on {host} is in use (another viewer?): pick another with --port")
    return server


@dataclass
class Viewer:
    """A running viewer: the viser server, the scene's mesh node names and the timeline.

    Build it with :func:`build_viewer` (returns at once; the server runs in background threads); call
    :meth:`close` when done. ``mesh_names`` are viser scene-node names such as ``/ground_truth/garment``,
    ``/prediction/garment``, ``/prediction/error/level_03``, ``/compare_1/body``.
    """

    server: "viser.ViserServer"
    columns: list["Column"]
    mesh_names: list[str]
    num_frames: int
    fps: float
    vmax_mm: float | None
    host: str
    port: int
    _gui: dict = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _playing: threading.Event = field(default_factory=threading.Event)
    _player: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = {"0.0.0.0": "localhost", "::": "localhost", "::1": "[::1]"}.get(self.host, self.host)
        return f"http://{host}:{self.port}/"

    @property
    def frame(self) -> int:
        return int(self._gui["frame"].value)

    def set_frame(self, t: int) -> None:
        """Show frame ``t`` (0-based) everywhere and move the slider there."""
        if not 0 <= t < self.num_frames:
            raise SkinfreeError(f"frame {t} is outside 0..{self.num_frames - 1}")
        self._gui["frame"].value = int(t)  # its callback updates the meshes

    def play(self) -> None:
        """Advance the timeline at ``fps`` (looping) until :meth:`pause`."""
        self._playing.set()
        b = self._gui["play"]
        b.label, b.icon = "Pause", load_viser().Icon.PLAYER_PAUSE

    def pause(self) -> None:
        self._playing.clear()
        b = self._gui["play"]
        b.label, b.icon = "Play", load_viser().Icon.PLAYER_PLAY

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def _run_player(self) -> None:
        while not self._stop.is_set():
            fps = max(float(self._gui["fps"].value), 0.1)
            if self._playing.is_set() and self.num_frames > 1:
                self._gui["frame"].value = (self.frame + 1) % self.num_frames
            self._stop.wait(1.0 / fps)

    def close(self) -> None:
        """Stop playback and the server (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._player is not None:
            self._player.join(timeout=2.0)
        with quiet_viser():
            self.server.stop()


@contextlib.contextmanager
def quiet_viser() -> Iterator[None]:
    """Silence viser's own banner and goodbye (the viewer prints one line of its own)."""
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        yield


def serve(viewer: Viewer, *, quiet: bool = False) -> int:
    """Block until Ctrl-C, then stop the server; returns 0."""
    if not quiet:
        print(f"viewer: {viewer.url}  ({len(viewer.columns)} columns, {viewer.num_frames} frames; Ctrl-C stops it)",
              flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        if not quiet:
            print("viewer stopped", flush=True)
    finally:
        viewer.close()
    return 0
