"""One sampler process: uvicorn (FastAPI) and a Zenoh session in front of one engine.

``SamplerServer(settings).start()`` serves in background threads (tests, benchmarks);
``run(settings)`` serves in the foreground until SIGINT/SIGTERM (``dimsam serve``). The HTTP
port answers ``/healthz`` at once; models load and warm up in the background and
``/readyz`` (and the Zenoh liveliness token) follow once they are warm.
"""

from __future__ import annotations

import logging
import signal
import socket
import threading
import time
from typing import Any

import uvicorn

from services.config import ServiceSettings
from services.engine.engine import SamplerEngine
from services.engine.service import SamplerService
from services.http.app import create_app

log = logging.getLogger("dimsam.server")


def bind_socket(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto=IPPROTO_TCP matters: asyncio sets TCP_NODELAY on accepted sockets only when the
    # listening socket says TCP; without it every reply stalls ~40 ms (Nagle + delayed ACK).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
    sock.set_inheritable(True)
    return sock


def free_port(host: str = "127.0.0.1") -> int:
    """An ephemeral port that was free a moment ago (for Zenoh, which binds by itself)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class SamplerServer:
    def __init__(self, settings: ServiceSettings, engine: SamplerEngine | None = None) -> None:
        self.settings = settings
        self.service = SamplerService(settings, engine)
        self.app = create_app(self.service)
        self.zenoh: Any = None
        self._uvicorn: uvicorn.Server | None = None
        self._http_thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

    @property
    def http_port(self) -> int:
        assert self._sock is not None, "HTTP is not started"
        return int(self._sock.getsockname()[1])

    @property
    def http_url(self) -> str:
        host = self.settings.host
        host = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{host}:{self.http_port}"

    def _uvicorn_server(self) -> uvicorn.Server:
        config = uvicorn.Config(
            self.app,
            log_level=self.settings.log_level.lower(),
            access_log=False,
            timeout_keep_alive=30,
            lifespan="off",
        )
        return uvicorn.Server(config)

    def _start_zenoh(self) -> None:
        if self.settings.zenoh_enabled:
            from services.zenoh.node import ZenohNode

            self.zenoh = ZenohNode(self.service).start()

    def start(self, wait_ready: bool = True, timeout: float = 300.0) -> SamplerServer:
        """Serve in background threads; optionally block until the models are warm."""
        if self.settings.http_enabled:
            self._sock = bind_socket(self.settings.host, self.settings.http_port)
            self._uvicorn = self._uvicorn_server()
            server, sock = self._uvicorn, self._sock
            self._http_thread = threading.Thread(
                target=lambda: server.run(sockets=[sock]), name="dimsam-http", daemon=True
            )
            self._http_thread.start()
        self._start_zenoh()
        self.service.load_in_background()
        if wait_ready:
            if not self.service.wait_ready(timeout):
                raise RuntimeError(f"sampler not ready: {self.service.load_error or 'timeout'}")
            deadline = time.monotonic() + 10
            while self._uvicorn is not None and not self._uvicorn.started:
                if time.monotonic() > deadline:
                    raise RuntimeError("uvicorn did not start")
                time.sleep(0.01)
        return self

    def stop(self) -> None:
        if self._uvicorn is not None:
            self._uvicorn.should_exit = True
        if self._http_thread is not None:
            self._http_thread.join(10)
        if self.zenoh is not None:
            self.zenoh.close()
            self.zenoh = None
        self.service.close()
        if self._sock is not None:
            self._sock.close()

    def __enter__(self) -> SamplerServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Foreground until SIGINT/SIGTERM; then a graceful shutdown and exit status 0."""
        stop = threading.Event()

        def on_signal(signum: int, frame: object) -> None:
            # uvicorn handles the signal while it runs, then re-raises it after its graceful
            # shutdown; landing here lets the Zenoh session and batcher close cleanly too.
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        self._start_zenoh()
        self.service.load_in_background()
        try:
            if self.settings.http_enabled:
                self._sock = bind_socket(self.settings.host, self.settings.http_port)
                self._uvicorn = self._uvicorn_server()
                log.info("HTTP on %s", self.http_url)
                self._uvicorn.run(sockets=[self._sock])
            else:
                stop.wait()
        finally:
            if self.zenoh is not None:
                self.zenoh.close()
                self.zenoh = None
            self.service.close()
            log.info("sampler stopped")


def run(settings: ServiceSettings) -> None:
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    SamplerServer(settings).run_forever()
