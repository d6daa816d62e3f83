"""Redis faults for tests: a redis-server that can be stopped and started again on the same
port (with or without persistence), and a TCP proxy that can black-hole the link.

Both are real: Debian's ``redis-server`` and plain sockets. No mocks.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
import threading
import time
from contextlib import contextmanager

from tests.support.redis_server import free_port


class RestartableRedis:
    """A redis-server on a fixed loopback port. ``persistence``: AOF (``appendfsync
    everysec``, so a clean shutdown keeps everything); else nothing survives a restart."""

    def __init__(self, persistence: bool = False):
        self.exe = shutil.which("redis-server") or "/usr/bin/redis-server"
        self.port = free_port()
        self.persistence = persistence
        self.workdir = tempfile.mkdtemp(prefix="redis-fault-")
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen | None = None

    def start(self, timeout: float = 10.0) -> None:
        aof = ["--appendonly", "yes", "--appendfsync", "everysec"] if self.persistence else ["--appendonly", "no"]
        self.proc = subprocess.Popen(
            [self.exe, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", *aof, "--dir", self.workdir],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        import redis

        client = redis.Redis(port=self.port, socket_timeout=1, socket_connect_timeout=1)
        deadline = time.monotonic() + timeout
        while True:
            try:
                if client.ping():
                    break
            except (redis.ConnectionError, redis.TimeoutError):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("redis-server did not start")
                time.sleep(0.05)
        client.close()

    def stop(self) -> None:
        """A clean shutdown (SIGTERM: redis writes the AOF out first)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None

    def close(self) -> None:
        self.stop()
        shutil.rmtree(self.workdir, ignore_errors=True)


@contextmanager
def restartable_redis(persistence: bool = False):
    server = RestartableRedis(persistence)
    server.start()
    try:
        yield server
    finally:
        server.close()


class BlackHoleProxy:
    """A TCP proxy on a free loopback port to ``127.0.0.1:target_port``.

    :meth:`black_hole`: from then on the proxy accepts connections and reads what clients send
    but forwards nothing either way (a network partition, not a refused connection);
    :meth:`restore`: the black-holed connections are dropped (as a router would after a long
    outage) and new ones are forwarded again."""

    def __init__(self, target_port: int):
        self.target_port = target_port
        self._listener = socket.socket()
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(128)
        self.port = self._listener.getsockname()[1]
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self._holed = threading.Event()
        self._closed = threading.Event()
        self._lock = threading.Lock()
        self._conns: list[tuple[socket.socket, socket.socket | None]] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def black_hole(self) -> None:
        self._holed.set()

    def restore(self) -> None:
        with self._lock:
            conns, self._conns = self._conns, []
        for a, b in conns:
            for s in (a, b):
                if s is not None:
                    try:
                        s.close()
                    except OSError:
                        pass
        self._holed.clear()

    def close(self) -> None:
        self._closed.set()
        self.restore()
        self._listener.close()

    def _accept(self) -> None:
        while not self._closed.is_set():
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            if self._holed.is_set():
                with self._lock:
                    self._conns.append((client, None))
                threading.Thread(target=self._swallow, args=(client,), daemon=True).start()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=2)
            except OSError:
                client.close()
                continue
            with self._lock:
                self._conns.append((client, upstream))
            for src, dst in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(src, dst), daemon=True).start()

    def _swallow(self, sock: socket.socket) -> None:
        try:
            while sock.recv(65536):
                pass
        except OSError:
            pass

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while True:
                data = src.recv(65536)
                if not data:
                    break
                while self._holed.is_set() and not self._closed.is_set():  # swallowed, never forwarded
                    data = b""
                    more = src.recv(65536)
                    if not more:
                        return
                if data:
                    dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.close()
                except OSError:
                    pass
