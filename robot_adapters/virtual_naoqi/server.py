"""`pepper-grasp virtual-pepper`: a NAOqi endpoint any libqi client can talk to, backed by the simulator.

    pepper-grasp virtual-pepper --listen tcp://127.0.0.1:9559     # like NAOqi 2.5
    pepper-grasp virtual-pepper --listen tcps://127.0.0.1:9503    # like NAOqi 2.9 (TLS in front)

The simulated robot runs in real time. Like a real Pepper it has no deadman:
a client that drops leaves a velocity command running.
"""

from __future__ import annotations

import signal
import threading
from urllib.parse import urlparse

from backend.config import Settings
from backend.errors import RobotCommandError
from robot_adapters.qi_runtime import load_qi
from robot_adapters.sim.scenario import WorldSpec
from robot_adapters.sim.session import SimSession
from robot_adapters.virtual_naoqi.services import services_for
from robot_adapters.virtual_naoqi.tls_terminator import TlsTerminator

qi = load_qi()


def parse_listen_url(url: str) -> tuple[str, str, int]:
    parsed = urlparse(url)
    if parsed.scheme not in ("tcp", "tcps") or parsed.hostname is None or parsed.port is None:
        raise RobotCommandError(f"listen URL must look like tcp://127.0.0.1:9559 or tcps://127.0.0.1:9503, got {url!r}")
    return parsed.scheme, parsed.hostname, parsed.port


class VirtualPepper:
    def __init__(self, listen_url: str, world: WorldSpec, settings: Settings | None = None) -> None:
        settings = settings or Settings()
        scheme, host, port = parse_listen_url(listen_url)
        sim_settings = settings.sim.model_copy(update={"realtime_factor": max(settings.sim.realtime_factor, 1.0)})
        self.sim = SimSession(world, sim_settings, watchdog=False)
        self.sim.adapter.connect()
        self._session = qi.Session()
        self._terminator: TlsTerminator | None = None
        inner = f"tcp://{host}:{port}" if scheme == "tcp" else f"tcp://{host}:0"
        self._session.listenStandalone(inner)
        self._services = services_for(self.sim.adapter)
        for name, service in self._services.items():
            self._session.registerService(name, service)
        plain_port = int(next(e for e in self._session.endpoints() if e.startswith("tcp://")).rsplit(":", 1)[1])
        if scheme == "tcps":
            self._terminator = TlsTerminator(host, port, host, plain_port)
            self.url = f"tcps://{host}:{self._terminator.port}"
        else:
            self.url = f"tcp://{host}:{plain_port}"
        self._stopped = threading.Event()

    def serve_forever(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stopped.set())
        self._stopped.wait()

    def close(self) -> None:
        if self._terminator is not None:
            self._terminator.close()
        self._services["ALVideoDevice"].close()
        self._session.close()
        self.sim.close()


def main(listen_url: str, world: WorldSpec, settings: Settings) -> int:
    pepper = VirtualPepper(listen_url, world, settings)
    print(f"virtual Pepper listening on {pepper.url}", flush=True)
    try:
        pepper.serve_forever()
    finally:
        pepper.close()
    return 0
