"""Half-sent requests and connection floods, against the real server (uvicorn on loopback, configured as
`pepper-grasp serve` configures it, the simulated Pepper): a request whose headers never end is closed
after `[app] header_timeout_s`, one whose body never ends after `[app] request_body_timeout_s`; thousands of
slow sockets leave the e-stop, the login and the health check answering; past `[app] max_connections` the
oldest connection still waiting, for its headers or for its body, goes first.
"""

from __future__ import annotations

import os
import socket
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import pytest

pytest.importorskip("fastapi")

from backend.app.http_server import raise_open_files_limit  # noqa: E402
from backend.benchmarks.serve_bench import TOKEN  # noqa: E402
from backend.config import Settings  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from tests.support.served import serve_app, wait_for  # noqa: E402

SLOW_REQUEST = b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n"  # the blank line that ends the headers never comes
STALLED_BODY = b"POST /api/login HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
STALLED_BODY += b"Content-Length: 64\r\n\r\n"  # headers whole, no login needed: the body never comes
FLOOD = 2000
TIGHT_HEADER_TIMEOUT_S = 2.0
TIGHT_BODY_TIMEOUT_S = 3.0  # not the header timeout: which of the two closed a socket shows
TIGHT_BOUND = 200


@contextmanager
def served(**app_settings) -> Iterator[tuple[str, object]]:
    """(base URL, app): the simulated Pepper, no bus, no 3D view, these `[app]` settings."""
    settings = Settings()
    update = {"bus_enabled": False, "viewer_enabled": False, **app_settings}
    settings = settings.model_copy(update={"app": settings.app.model_copy(update=update)})
    app = create_app(settings, token=TOKEN)
    with serve_app(app, settings=settings) as base:
        yield base, app


@pytest.fixture(scope="module", autouse=True)
def enough_open_files() -> None:
    if raise_open_files_limit() < 2 * FLOOD + 1000:  # both ends of every socket live in this process
        pytest.skip("the open-files limit is too low for a flood of slow sockets")


@pytest.fixture(scope="module")
def roomy():
    """The defaults: a 10 s header timeout, 4096 connections."""
    with served() as base_and_app:
        yield base_and_app


@pytest.fixture(scope="module")
def tight():
    tight_settings = {"header_timeout_s": TIGHT_HEADER_TIMEOUT_S, "request_body_timeout_s": TIGHT_BODY_TIMEOUT_S}
    with served(**tight_settings, max_connections=TIGHT_BOUND) as base_and_app:
        yield base_and_app


def address(base: str) -> tuple[str, int]:
    host, port = base.removeprefix("http://").split(":")
    return host, int(port)


def open_sockets(base: str, count: int, payload: bytes = SLOW_REQUEST) -> list[socket.socket]:
    sockets = []
    for _ in range(count):
        sock = socket.create_connection(address(base), timeout=10.0)
        sock.sendall(payload)
        sock.setblocking(False)
        sockets.append(sock)
    return sockets


@contextmanager
def held(sockets: list[socket.socket]) -> Iterator[list[socket.socket]]:
    try:
        yield sockets
    finally:
        for sock in sockets:
            sock.close()


def closed_by_server(sock: socket.socket) -> bool:
    try:
        return sock.recv(1, socket.MSG_PEEK) == b""
    except BlockingIOError:
        return False
    except ConnectionResetError:
        return True


def server_sockets(port: int) -> int:
    """Connected sockets this process holds on the server's side of `port` (the client ends have it as
    their remote port): the server's open connections, counted by the kernel."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    count = 0
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as lines:
            next(lines)
            for line in lines:
                fields = line.split()
                local_port, state, inode = int(fields[1].rsplit(":", 1)[1], 16), fields[3], fields[9]
                count += local_port == port and state != "0A" and inode in inodes  # 0A: the listener
    return count


def log_in(base: str, name: str) -> dict[str, str]:
    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10.0)
    assert reply.status_code == 200, reply.text
    return {"Authorization": f"Bearer {reply.json()['session_token']}"}


def read_response(sock: socket.socket) -> bytes:
    """One response with a Content-Length body, from a blocking socket."""
    data = b""
    while b"\r\n\r\n" not in data:
        data += sock.recv(65536)
    head, _, body = data.partition(b"\r\n\r\n")
    fields = dict(line.split(b":", 1) for line in head.split(b"\r\n")[1:])
    length = int(fields[b"content-length"])
    while len(body) < length:
        body += sock.recv(65536)
    return head


def seconds_until_closed(sock: socket.socket, limit_s: float) -> float:
    sock.settimeout(limit_s)
    t0 = time.monotonic()
    assert sock.recv(1) == b"", "the server answered a request it never got whole"
    return time.monotonic() - t0


def test_a_half_sent_request_is_closed_after_the_header_timeout(tight):
    base, _ = tight
    with socket.create_connection(address(base), timeout=10.0) as sock:
        sock.sendall(SLOW_REQUEST)
        waited_s = seconds_until_closed(sock, TIGHT_HEADER_TIMEOUT_S + 5.0)
    print(f"half-sent request closed after {waited_s:.2f} s")
    assert TIGHT_HEADER_TIMEOUT_S * 0.9 <= waited_s <= TIGHT_HEADER_TIMEOUT_S + 1.5


def test_on_a_kept_alive_connection_the_header_timeout_runs_from_the_next_request(tight):
    base, _ = tight
    with socket.create_connection(address(base), timeout=10.0) as sock:
        sock.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert read_response(sock).startswith(b"HTTP/1.1 200")
        time.sleep(1.0)  # idle, within uvicorn's keep-alive (5 s)
        sock.sendall(SLOW_REQUEST)
        waited_s = seconds_until_closed(sock, TIGHT_HEADER_TIMEOUT_S + 5.0)
    assert TIGHT_HEADER_TIMEOUT_S * 0.9 <= waited_s <= TIGHT_HEADER_TIMEOUT_S + 1.5


def estop_times_s(base: str, headers: dict[str, str], tries: int = 5) -> list[float]:
    """Each e-stop on a new connection, as a browser that lost its own would send it."""
    took_s = []
    for _ in range(tries):
        t0 = time.perf_counter()
        reply = httpx.post(f"{base}/api/estop", headers=headers, timeout=10.0)
        took_s.append(time.perf_counter() - t0)
        assert reply.status_code == 200, reply.text
    return took_s


def test_under_2000_slow_sockets_the_estop_login_and_health_answer_at_once(roomy):
    base, _ = roomy
    baseline_ms = statistics.median(estop_times_s(base, log_in(base, "before"))) * 1e3  # this machine, as loaded now
    with held(open_sockets(base, FLOOD)) as slow:
        headers = log_in(base, "during")  # a fresh login, in the middle of the flood
        took_s = estop_times_s(base, headers)
        assert httpx.get(f"{base}/api/health", timeout=10.0).status_code == 200
        still_open = sum(not closed_by_server(sock) for sock in slow)
    median_ms, max_ms = statistics.median(took_s) * 1e3, max(took_s) * 1e3
    print(f"e-stop under {still_open} slow sockets: median {median_ms:.1f} ms, max {max_ms:.1f} ms", end=" ")
    print(f"(no slow sockets: median {baseline_ms:.1f} ms)")
    assert still_open == FLOOD  # they were all there while the e-stop was pressed
    assert median_ms < max(200.0, 3 * baseline_ms) and max_ms < 1000.0  # 200 ms, unless the machine is that busy


def test_past_the_bound_the_oldest_waiting_connections_go_and_a_fresh_request_is_answered(tight):
    base, app = tight
    bound = app.state.http_connections
    port = address(base)[1]
    t0 = time.monotonic()
    with held(open_sockets(base, 2 * TIGHT_BOUND)) as slow:
        assert httpx.get(f"{base}/api/health", timeout=5.0).status_code == 200
        assert wait_for(lambda: closed_by_server(slow[0]), 1.0), "the oldest slow socket is still open"
        assert time.monotonic() - t0 < TIGHT_HEADER_TIMEOUT_S  # pushed out by newcomers, not timed out
        assert not closed_by_server(slow[-1])
        assert wait_for(lambda: server_sockets(port) <= TIGHT_BOUND, 2.0)
        closed = sum(closed_by_server(sock) for sock in slow)
    print(f"{closed} of {len(slow)} slow sockets pushed out; the most open at once: {bound.peak}")
    assert TIGHT_BOUND <= closed < 2 * TIGHT_BOUND
    assert bound.peak <= TIGHT_BOUND
    assert wait_for(lambda: len(bound) == 0, 5.0)


def test_stalled_bodies_are_pushed_out_like_slow_headers_and_closed_after_the_body_timeout(tight):
    base, app = tight
    bound = app.state.http_connections
    assert wait_for(lambda: len(bound) == 0, 5.0)
    t0 = time.monotonic()
    with held(open_sockets(base, 3 * TIGHT_BOUND, STALLED_BODY)) as stalled:
        last_sent = time.monotonic()
        assert httpx.get(f"{base}/api/health", timeout=5.0).status_code == 200  # not refused: a stalled one went
        answered = time.monotonic()  # the server has read every stalled socket's headers by now (they came first)
        assert wait_for(lambda: closed_by_server(stalled[0]), 1.0), "the oldest stalled socket is still open"
        pushed_out = sum(closed_by_server(sock) for sock in stalled)
        assert time.monotonic() - t0 < TIGHT_BODY_TIMEOUT_S  # pushed out by newcomers, not timed out
        assert bound.peak <= TIGHT_BOUND and len(bound) <= TIGHT_BOUND
        assert not closed_by_server(stalled[-1])
        seconds_until_closed(stalled[-1], TIGHT_BODY_TIMEOUT_S + 5.0)
        closed = time.monotonic()
        assert wait_for(lambda: all(closed_by_server(sock) for sock in stalled), 1.5), "a stalled body outlived it"
    print(
        f"{pushed_out} of {len(stalled)} stalled bodies pushed out, the newest closed {closed - last_sent:.2f} s",
        end=" ",
    )
    print(f"after it was sent ({closed - answered:.2f} s after the fresh request was answered)")
    assert 2 * TIGHT_BOUND <= pushed_out < 3 * TIGHT_BOUND
    assert last_sent + TIGHT_BODY_TIMEOUT_S * 0.9 <= closed <= answered + TIGHT_BODY_TIMEOUT_S + 1.5
    assert wait_for(lambda: len(bound) == 0, 5.0)
    assert httpx.get(f"{base}/api/health", timeout=5.0).status_code == 200
