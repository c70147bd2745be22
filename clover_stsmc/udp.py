"""A loopback UDP port read on a thread of its own: the dry run's simulator clock and its ground truth."""

from __future__ import annotations

import socket
import threading
from typing import Callable


class UdpListener:
    """Binds host:port (0: any free one, see .port) and hands every datagram to on_datagram, on a
    daemon thread, until close()."""

    def __init__(self, port: int, on_datagram: Callable[[bytes], None], name: str, host: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.2)  # how soon close() is noticed
        self.port = self.sock.getsockname()[1]
        self._on_datagram = on_datagram
        self._stop = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            except OSError:
                return
            self._on_datagram(data)

    def close(self):
        self._stop = True
        self._thread.join(timeout=1.0)
        self.sock.close()
