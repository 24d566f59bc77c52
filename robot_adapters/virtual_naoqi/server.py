"""`pepper-grasp virtual-pepper`: a NAOqi endpoint any libqi client can talk to, backed by the simulator.

    pepper-grasp virtual-pepper --listen tcp://127.0.0.1:9559     # like NAOqi 2.5
    pepper-grasp virtual-pepper --listen tcps://127.0.0.1:9503 --password-file FILE   # like NAOqi 2.9

Like NAOqi 2.9, the tcps endpoint (TLS in front) refuses a wrong user or password.

The simulated robot runs in real time. Like a real Pepper it has no deadman:
a client that drops leaves a velocity command running.
"""

from __future__ import annotations

import signal
import sys
import threading
from urllib.parse import urlparse

from backend.config import Settings
from backend.errors import RobotCommandError
from robot_adapters.qi_runtime import load_qi
from robot_adapters.sim.scenario import WorldSpec
from robot_adapters.sim.session import SimSession
from robot_adapters.virtual_naoqi import owner_channel
from robot_adapters.virtual_naoqi.conditions import Conditions
from robot_adapters.virtual_naoqi.services import services_for
from robot_adapters.virtual_naoqi.tls_terminator import Credentials, TlsTerminator
from robot_adapters.virtual_naoqi.video_service import ImageDelay

qi = load_qi()

STALE_SUBSCRIBER_NAME = "pepper_grasp"  # the NAOqi adapter's (robot_adapters/naoqi/camera.py)
STALE_SUBSCRIPTIONS = 7  # one past the six working ones per name


def parse_listen_url(url: str) -> tuple[str, str, int]:
    parsed = urlparse(url)
    if parsed.scheme not in ("tcp", "tcps") or parsed.hostname is None or parsed.port is None:
        raise RobotCommandError(f"listen URL must look like tcp://127.0.0.1:9559 or tcps://127.0.0.1:9503, got {url!r}")
    return parsed.scheme, parsed.hostname, parsed.port


class VirtualPepper:
    def __init__(
        self,
        listen_url: str,
        world: WorldSpec,
        settings: Settings | None = None,
        password: str | None = None,
        faults: frozenset[str] = frozenset(),
    ) -> None:
        settings = settings or Settings()
        scheme, host, port = parse_listen_url(listen_url)
        if scheme == "tcps" and not password:
            raise RobotCommandError(
                f"{listen_url}: a tcps:// (NAOqi 2.9) virtual Pepper checks a password like the robot: "
                "give it --password-file FILE or $PEPPER_GRASP_ROBOT_PASSWORD"
            )
        sim_settings = settings.sim.model_copy(update={"realtime_factor": max(settings.sim.realtime_factor, 1.0)})
        self.sim = SimSession(world, sim_settings, watchdog=False)
        self.sim.adapter.connect()
        self._session = qi.Session()
        self._terminator: TlsTerminator | None = None
        inner = f"tcp://{host}:{port}" if scheme == "tcp" else f"tcp://{host}:0"
        self._session.listenStandalone(inner)
        version = "2.9" if scheme == "tcps" else "2.5"
        self.conditions = Conditions.with_faults(faults)
        camera_delay = ImageDelay(settings.sim.camera_latency_s, settings.sim.image_link_mbit_s)
        self._services = services_for(
            self.sim.adapter, version, camera_delay, self.conditions, settings.sim.autonomous_life_return_s
        )
        if "stale_subscribers" in self.conditions.faults:
            self._leave_stale_subscriptions()
        for name, service in self._services.items():
            self._session.registerService(name, service)
        plain_port = int(next(e for e in self._session.endpoints() if e.startswith("tcp://")).rsplit(":", 1)[1])
        if scheme == "tcps":
            credentials = Credentials(settings.naoqi.user, password)
            self._terminator = TlsTerminator(host, port, host, plain_port, credentials)
            self.url = f"tcps://{host}:{self._terminator.port}"
        else:
            self.url = f"tcp://{host}:{plain_port}"
        self._stopped = threading.Event()

    @property
    def video(self):
        """Its ALVideoDevice, for the owner's channel."""
        return self._services["ALVideoDevice"]

    def _leave_stale_subscriptions(self) -> None:
        """What a client of ours that crashed leaves behind: its camera subscriptions, named like ours, which
        NAOqi keeps (past six per name its images are null, so a new client of ours would get none)."""
        video = self._services["ALVideoDevice"]
        for _ in range(STALE_SUBSCRIPTIONS):
            video.subscribeCamera(STALE_SUBSCRIBER_NAME, 0, 1, 11, 15)  # top camera, kQVGA, kRGB, 15 fps

    def turn_life_on(self) -> bool:
        """A chest-button double press, or the tablet: Autonomous Life back on (False: this NAOqi has none)."""
        life = self._services.get("ALAutonomousLife")
        if life is None:
            return False
        life.turn_on()
        return True

    def serve_forever(self, owner_on_stdin: bool = False) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: self._stopped.set())
        if owner_on_stdin:
            threading.Thread(target=self._answer_owner, name="owner-channel", daemon=True).start()
        self._stopped.wait()

    def _answer_owner(self) -> None:
        """The owner's channel (`owner_channel`): one JSON line answered per line; end of input stops the robot."""
        for line in sys.stdin:
            reply = owner_channel.answer(self, line)
            if reply is not None:
                print(reply, flush=True)
        self._stopped.set()

    def close(self) -> None:
        if self._terminator is not None:
            self._terminator.close()
        self._services["ALVideoDevice"].close()
        self._session.close()
        self.sim.close()


def main(
    listen_url: str,
    world: WorldSpec,
    settings: Settings,
    password: str | None = None,
    owner_on_stdin: bool = False,
    faults: frozenset[str] = frozenset(),
) -> int:
    pepper = VirtualPepper(listen_url, world, settings, password, faults)
    print(f"virtual Pepper listening on {pepper.url}", flush=True)
    try:
        pepper.serve_forever(owner_on_stdin)
    finally:
        pepper.close()
    return 0
