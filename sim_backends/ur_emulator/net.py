"""A small threaded TCP server: one thread accepts, one thread per client. Supports the faults the
emulator needs: close every client socket, stop listening (connections refused) and listen again."""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
from collections.abc import Callable, Iterator

from vservo.servo.errors import HardwareError

log = logging.getLogger("ur_emulator.net")

Handler = Callable[[socket.socket], None]


def close_quietly(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        sock.close()


class TcpServer:
    def __init__(self, name: str, host: str, port: int, handler: Handler) -> None:
        self.name, self.host, self.port, self.handler = name, host, port, handler
        self._listener: socket.socket | None = None
        self._clients: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._closed = False

    def listen(self) -> None:
        """Bind and start accepting; HardwareError when the address is taken."""
        with self._lock:
            if self._listener is not None or self._closed:
                return
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, self.port))
            except OSError as exc:
                s.close()
                raise HardwareError(
                    f"{self.name}: cannot listen on {self.host}:{self.port}: {exc.strerror}"
                ) from None
            s.listen(16)
            self._listener = s
        threading.Thread(target=self._accept_loop, args=(s,), name=f"{self.name}-accept", daemon=True).start()

    def stop_listening(self) -> None:
        """New connections are refused (the port is closed); existing clients stay connected."""
        with self._lock:
            s, self._listener = self._listener, None
        if s is not None:
            close_quietly(s)

    def close_clients(self) -> int:
        with self._lock:
            clients, self._clients = list(self._clients), set()
        for c in clients:
            close_quietly(c)
        return len(clients)

    def close(self) -> None:
        self._closed = True
        self.stop_listening()
        self.close_clients()

    def _accept_loop(self, listener: socket.socket) -> None:
        while True:
            try:
                conn, addr = listener.accept()
            except OSError:
                return  # listener closed
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.add(conn)
            log.debug("%s: client %s:%d connected", self.name, *addr)
            threading.Thread(
                target=self._serve, args=(conn,), name=f"{self.name}-client", daemon=True
            ).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            self.handler(conn)
        except OSError as exc:
            log.debug("%s: client closed: %s", self.name, exc)
        except Exception as exc:  # a malformed request drops that client, never the server
            log.warning("%s: client dropped after a bad request: %s: %s", self.name, type(exc).__name__, exc)
        finally:
            with self._lock:
                self._clients.discard(conn)
            close_quietly(conn)


def read_lines(conn: socket.socket) -> Iterator[str]:
    """Yield newline-terminated lines (without the newline) until the peer closes."""
    buf = b""
    while True:
        chunk = conn.recv(65536)
        if not chunk:
            return
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            yield line.decode("utf-8", "replace")
