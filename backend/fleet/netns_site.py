"""A site on one Linux host, in real separate network stacks: a router, robots on the simulator, a console.

    with NetnsSite(folder, robots=("a", "b")) as site:   # root only (ip netns); see `available()`
        site.console_url                                 # the console, in this process's own namespace
        site.cut("a")                                    # robot a's cable pulled (its veth down)

Namespaces `pgr-<tag>` (the router) and `pgr-<tag>-<robot>` each get a veth pair to the router's; the console
side of its pair stays in the caller's namespace. The router listens on TLS (a certificate made here that
names each of its addresses), every member authenticates with its own password, and the robots are
`pepper-grasp serve` processes inside their namespaces. Used by tests/test_fleet_netns.py and
`bench serve --robots`.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

ROUTER_PORT = 7447
SUBNET = "10.231"  # 10.231.<n>.1 is the router's end of link n, 10.231.<n>.2 the member's


def _ip(*args: str, netns: str | None = None, check: bool = True) -> subprocess.CompletedProcess:
    command = ["ip", *(("netns", "exec", netns, "ip") if netns else ()), *args]
    return subprocess.run(command, check=check, capture_output=True, text=True, timeout=20)


def available() -> str | None:
    """None when namespaces can be made here; else why not."""
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root"
    # Everything a site does, once: a namespace, a veth pair with one end moved into it, an address, up.
    name, tag = f"pgr-probe-{os.getpid()}", f"pgrp{os.getpid() % 100000}"
    steps = (
        ("netns", "add", name),
        ("link", "add", f"{tag}a", "type", "veth", "peer", "name", f"{tag}b"),
        ("link", "set", f"{tag}b", "netns", name),
        ("addr", "add", "10.231.250.1/24", "dev", f"{tag}a"),
        ("link", "set", f"{tag}a", "up"),
    )
    try:
        for step in steps:
            done = _ip(*step, check=False)
            if done.returncode != 0:
                return f"`ip {' '.join(step)}` failed: {done.stderr.strip()}"
        return None
    finally:
        _ip("link", "del", f"{tag}a", check=False)
        _ip("netns", "del", name, check=False)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class NetnsSite:
    def __init__(self, folder: Path, robots: tuple[str, ...] = ("a", "b"), tag: str | None = None) -> None:
        self.folder = Path(folder)
        self.robots = robots
        self.tag = tag or f"{os.getpid() % 100000}"
        self.router_ns = f"pgr-{self.tag}"
        self.robot_ns = {r: f"pgr-{self.tag}-{r}" for r in robots}
        self.links: dict[str, int] = {r: i + 1 for i, r in enumerate(robots)}
        self.links["console"] = len(robots) + 1
        self.passwords = {user: secrets.token_urlsafe(18) for user in (*(f"robot-{r}" for r in robots), "console")}
        self.tokens = {r: secrets.token_urlsafe(12) for r in (*robots, "console")}
        self.robot_ports = {r: 8000 + i for i, r in enumerate(robots)}  # each inside its own namespace
        self.processes: dict[str, subprocess.Popen] = {}
        self.console_url = ""
        self._console_server = None
        self._console_thread: threading.Thread | None = None
        self._stack = contextlib.ExitStack()

    # -- the network -----------------------------------------------------------------------------

    def _veth(self, name: str) -> tuple[str, str]:
        n = self.links[name]
        return f"pgr{self.tag}r{n}", f"pgr{self.tag}m{n}"  # router end, member end (15 characters at most)

    def _build_network(self) -> None:
        _ip("netns", "add", self.router_ns)
        _ip("link", "set", "lo", "up", netns=self.router_ns)
        for name, n in self.links.items():
            router_end, member_end = self._veth(name)
            _ip("link", "add", router_end, "type", "veth", "peer", "name", member_end)
            _ip("link", "set", router_end, "netns", self.router_ns)
            _ip("addr", "add", f"{SUBNET}.{n}.1/24", "dev", router_end, netns=self.router_ns)
            _ip("link", "set", router_end, "up", netns=self.router_ns)
            member_ns = self.robot_ns.get(name)
            if member_ns is not None:
                _ip("netns", "add", member_ns)
                _ip("link", "set", "lo", "up", netns=member_ns)
                _ip("link", "set", member_end, "netns", member_ns)
            _ip("addr", "add", f"{SUBNET}.{n}.2/24", "dev", member_end, netns=member_ns)
            _ip("link", "set", member_end, "up", netns=member_ns)

    def router_endpoint(self, name: str) -> str:
        return f"tls/{SUBNET}.{self.links[name]}.1:{ROUTER_PORT}"

    def cut(self, robot: str) -> None:
        """Pull robot's cable: the router's end of its link goes down (the robot's process runs on)."""
        _ip("link", "set", self._veth(robot)[0], "down", netns=self.router_ns)

    def mend(self, robot: str) -> None:
        _ip("link", "set", self._veth(robot)[0], "up", netns=self.router_ns)

    # -- the members -----------------------------------------------------------------------------

    def _write_files(self) -> None:
        from robot_adapters.virtual_naoqi.tls_terminator import self_signed_certificate

        addresses = tuple(f"{SUBNET}.{n}.1" for n in self.links.values())
        self.cert, self.key = self_signed_certificate(self.folder, "pepper-grasp-router", addresses, days=1)
        users = self.folder / "users"
        users.write_text("".join(f"{u}:{p}\n" for u, p in self.passwords.items()))
        users.chmod(0o600)
        (self.folder / "router.toml").write_text(
            f'[router]\nlisten = ["tls/0.0.0.0:{ROUTER_PORT}"]\nusers_path = "{users}"\n'
            f'tls_certificate_path = "{self.cert}"\ntls_private_key_path = "{self.key}"\n'
        )
        for robot in self.robots:
            (self.folder / f"robot-{robot}.toml").write_text(
                f'[app]\nviewer_enabled = false\nbus_tls_root_ca_path = "{self.cert}"\n'
            )

    def _spawn(self, name: str, netns: str, args: list[str], env: dict[str, str]) -> None:
        log = open(self.folder / f"{name}.log", "w")  # noqa: SIM115 - kept open while the process runs
        self._stack.callback(log.close)
        self.processes[name] = subprocess.Popen(
            ["ip", "netns", "exec", netns, sys.executable, "-m", "backend.cli", *args],
            env={**os.environ, **env},
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=Path(__file__).resolve().parents[2],
        )

    def robot_get(self, robot: str, path: str, timeout_s: float = 10.0) -> dict:
        """GET on the robot's own API, from inside its namespace (on its loopback), with its own login."""
        script = (
            "import httpx,json,secrets\n"
            f"b='http://127.0.0.1:{self.robot_ports[robot]}'\n"
            f"t=httpx.post(b+'/api/login',json={{'token':{self.tokens[robot]!r},'name':'probe-'+secrets.token_hex(4)}},timeout=5).json()\n"
            f"r=httpx.get(b+{path!r},headers={{'Authorization':'Bearer '+t['session_token']}},timeout=5)\n"
            "print(r.text)\n"
        )
        done = subprocess.run(
            ["ip", "netns", "exec", self.robot_ns[robot], sys.executable, "-c", script],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        if done.returncode != 0:
            raise RuntimeError(f"robot {robot}: {done.stderr.strip()[-500:]}")
        import json

        return json.loads(done.stdout)

    def store(self, robot: str) -> Path:
        return self.folder / f"store-{robot}"

    def __enter__(self) -> NetnsSite:
        try:
            self._build_network()
            self._write_files()
            self._spawn("router", self.router_ns, ["--config", str(self.folder / "router.toml"), "router"], {})
            for robot in self.robots:
                args = [
                    "--config", str(self.folder / f"robot-{robot}.toml"), "serve", "--robot-id", robot,
                    "--bus-connect", self.router_endpoint(robot), "--port", str(self.robot_ports[robot]),
                    "--store", str(self.store(robot)),
                ]  # fmt: skip
                env = {"PEPPER_GRASP_TOKEN": self.tokens[robot],
                       "PEPPER_GRASP_ROUTER_PASSWORD": self.passwords[f"robot-{robot}"]}  # fmt: skip
                self._spawn(f"robot-{robot}", self.robot_ns[robot], args, env)
            self._start_console()
        except BaseException:
            self.close()
            raise
        return self

    def _start_console(self) -> None:
        import uvicorn

        from backend.config import Settings
        from backend.fleet.console_app import create_console_app

        settings = Settings()
        app_settings = settings.app.model_copy(
            update={
                "bus_connect": (self.router_endpoint("console"),),
                "bus_router_password": self.passwords["console"],
                "bus_tls_root_ca_path": str(self.cert),
            }
        )
        app = create_console_app(settings.model_copy(update={"app": app_settings}), token=self.tokens["console"])
        port = _free_port()
        server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
        self._console_server = server
        self._console_thread = threading.Thread(target=server.run, name="site-console", daemon=True)
        self._console_thread.start()
        deadline = time.monotonic() + 30
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.05)
        if not server.started:
            raise RuntimeError("the console did not start")
        self.console_url = f"http://127.0.0.1:{port}"

    def console_login(self) -> dict[str, str]:
        reply = httpx.post(
            f"{self.console_url}/api/login", json={"token": self.tokens["console"], "name": "site"}, timeout=10
        )
        reply.raise_for_status()
        return {"Authorization": f"Bearer {reply.json()['session_token']}"}

    def robots_seen(self, headers: dict[str, str]) -> dict[str, dict]:
        reply = httpx.get(f"{self.console_url}/api/robots", headers=headers, timeout=10)
        return {r["robot_id"]: r for r in reply.json()["robots"]}

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted(self.folder.glob("*.log")))

    def close(self) -> None:
        if self._console_server is not None:
            self._console_server.should_exit = True
            if self._console_thread is not None:
                self._console_thread.join(timeout=20)
        for process in self.processes.values():
            if process.poll() is None:
                process.terminate()
        for process in self.processes.values():
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
        self._stack.close()
        for ns in (*self.robot_ns.values(), self.router_ns):
            _ip("netns", "del", ns, check=False)  # its veths go with it
        for name in self.links:  # the console's end, in this namespace, goes with its peer
            _ip("link", "del", self._veth(name)[1], check=False)

    def __exit__(self, *exc_info: object) -> None:
        self.close()
