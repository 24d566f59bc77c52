"""`pepper-grasp bench serve`: the operator app under load, on the simulated Pepper, all on loopback.

- camera to browser: headless Chromium (Debian's, never a downloaded one) logs in on the app's page and
  counts the camera images it shows per second, and how many of them were new frames;
- API latency: 20 watchers, each logged in, reading /api/state as fast as they can (from a process of
  their own): p50 and p99;
- bus throughput: a zenoh client, joined with the credentials of GET /api/bus, counts messages and bytes
  per second on the app's keys;
- e-stop latency: from sending POST /api/estop to the robot adapter's stop() returning;
- e-stop under slow sockets: its reply time on a new connection while 2,000 sockets hold half-sent requests;
- bus flood: one login's bus client floods `cmd/login` (30,000 queries, from two processes, as fast as they
  can) while another's asks `cmd/control_status`: its p50 and p99, quiet and flooded, and the app's growth.
"""

from __future__ import annotations

import contextlib
import json
import platform
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from backend.config import Settings

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
TOKEN = "bench-token"
COUNTER_READY_JS = "return !!document.getElementById('camera').naturalWidth"
# Counts the camera images the page shows, and the distinct frames among them (by their capture time).
COUNT_FRAMES_JS = """
window.__shown = 0; window.__distinct = new Set();
const img = document.getElementById('camera');
img.addEventListener('load', () => {
  window.__shown += 1;
  window.__distinct.add(img.dataset.captureTimeS || img.src);
});
"""


STREAM_READY_JS = "return !!(window.__pepperGraspStream && window.__pepperGraspStream.frames > 0)"
STREAM_STATS_JS = """
const s = window.__pepperGraspStream;
return {frames: s.frames, states: s.states, glass_ms: s.glassMs.slice(), streaming: s.open};
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_app(settings: Settings) -> Iterator[tuple[str, object]]:
    """The app served by uvicorn on a free loopback port in this process: (base URL, FastAPI app)."""
    import uvicorn

    from backend.app.http_server import server_config
    from backend.served_app import create_app

    port = free_port()
    app = create_app(settings, token=TOKEN)
    server = uvicorn.Server(server_config(app, settings, "127.0.0.1", port))  # as `pepper-grasp serve` serves it
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    if not server.started:
        raise RuntimeError("the app did not start within 60 s")
    try:
        yield f"http://127.0.0.1:{port}", app
    finally:
        server.should_exit = True
        thread.join(timeout=15)


def _login(base: str, name: str) -> str:
    import httpx

    reply = httpx.post(f"{base}/api/login", json={"token": TOKEN, "name": name}, timeout=10)
    reply.raise_for_status()
    return reply.json()["session_token"]


def api_latency(base: str, watchers: int = 20, duration_s: float = 5.0) -> dict:
    """The watchers run in a process of their own, as other operators' machines would: their HTTP clients
    then compete with the app for the cores, not for its interpreter."""
    tokens = [_login(base, f"watcher{i}") for i in range(watchers)]
    reply = subprocess.run(
        [sys.executable, "-m", __name__, "--watch", base, str(duration_s)],
        input=json.dumps(tokens),
        capture_output=True,
        text=True,
        timeout=duration_s + 120,
        check=True,
    )
    return json.loads(reply.stdout)


def _watch(base: str, tokens: list[str], duration_s: float) -> dict:
    """Each watcher, logged in, reads /api/state as fast as it can."""
    import httpx

    watchers = len(tokens)
    samples: list[list[float]] = [[] for _ in range(watchers)]
    errors = [0] * watchers
    stop = time.monotonic() + duration_s

    def watch(i: int) -> None:
        with httpx.Client(headers={"Authorization": f"Bearer {tokens[i]}"}, timeout=10) as client:
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                reply = client.get(f"{base}/api/state")
                samples[i].append(time.perf_counter() - t0)
                errors[i] += reply.status_code != 200

    threads = [threading.Thread(target=watch, args=(i,)) for i in range(watchers)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    flat = np.array([s for per in samples for s in per]) * 1e3
    return {
        "watchers": watchers,
        "requests": int(flat.size),
        "errors": int(sum(errors)),
        "requests_per_s": round(flat.size / duration_s, 1),
        "p50_ms": round(float(np.percentile(flat, 50)), 2),
        "p99_ms": round(float(np.percentile(flat, 99)), 2),
    }


def estop_latency(base: str, app, repeats: int = 10) -> dict:
    """Client send to adapter stop() returning, timed on one clock (the app runs in this process)."""
    import httpx

    runtime = app.state.runtime
    token = _login(base, "estop")
    headers = {"Authorization": f"Bearer {token}"}
    httpx.post(f"{base}/api/control", json={"takeover": True}, headers=headers, timeout=10).raise_for_status()
    adapter = runtime.adapter
    original = adapter.stop
    stopped_at: list[float] = []

    def timed_stop() -> None:
        original()
        stopped_at.append(time.perf_counter())

    adapter.stop = timed_stop  # type: ignore[method-assign]
    latencies, replies = [], []
    try:
        for _ in range(repeats):
            httpx.post(f"{base}/api/teleop/jog", json={"vx_mps": 0.05}, headers=headers, timeout=10)
            stopped_at.clear()
            t0 = time.perf_counter()
            httpx.post(f"{base}/api/estop", headers=headers, timeout=10).raise_for_status()
            replies.append(time.perf_counter() - t0)
            if stopped_at:
                latencies.append(stopped_at[0] - t0)
            httpx.post(f"{base}/api/estop/release", headers=headers, timeout=10)
            time.sleep(0.1)
    finally:
        adapter.stop = original  # type: ignore[method-assign]
        httpx.delete(f"{base}/api/control", headers=headers, timeout=10)
    ms = np.array(latencies) * 1e3
    return {
        "repeats": len(latencies),
        "to_adapter_stop_median_ms": round(float(np.median(ms)), 2),
        "to_adapter_stop_max_ms": round(float(ms.max()), 2),
        "reply_median_ms": round(float(np.median(replies) * 1e3), 2),
    }


def estop_under_slow_sockets(base: str, sockets: int = 2000, tries: int = 5) -> dict:
    """`sockets` connections each send an unfinished request and go quiet (well within `[app]
    header_timeout_s`); meanwhile a logged-in operator's POST /api/estop, each on a new connection: its
    reply time. The app runs in this process: both ends of every socket count against its open-files limit."""
    import httpx

    from backend.app.http_server import raise_open_files_limit

    raise_open_files_limit(2 * sockets + 1024)
    headers = {"Authorization": f"Bearer {_login(base, 'estop-flood')}"}
    host, port = base.removeprefix("http://").split(":")
    slow: list[socket.socket] = []
    replies: list[float] = []
    try:
        for _ in range(sockets):
            sock = socket.create_connection((host, int(port)), timeout=10)
            sock.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # the blank line that ends the headers never comes
            slow.append(sock)
        for _ in range(tries):
            t0 = time.perf_counter()
            httpx.post(f"{base}/api/estop", headers=headers, timeout=10).raise_for_status()
            replies.append(time.perf_counter() - t0)
    finally:
        for sock in slow:
            sock.close()
    ms = np.array(replies) * 1e3
    return {
        "slow_sockets": len(slow),
        "estop_under_slow_sockets_ms": {"median": round(float(np.median(ms)), 2), "max": round(float(ms.max()), 2)},
    }


def bus_throughput(base: str, duration_s: float = 5.0) -> dict | None:
    """A zenoh client joined as operators join: with the credentials and configuration of GET /api/bus."""
    import httpx
    import zenoh

    headers = {"Authorization": f"Bearer {_login(base, 'bus')}"}
    reply = httpx.get(f"{base}/api/bus", headers=headers, timeout=10)
    if reply.status_code == 404:  # the bus is off
        return None
    reply.raise_for_status()
    access = reply.json()
    counts = {"messages": 0, "bytes": 0, "jpeg": 0}
    lock = threading.Lock()

    def heard(sample) -> None:
        size = len(sample.payload.to_bytes())
        with lock:
            counts["messages"] += 1
            counts["bytes"] += size
            counts["jpeg"] += str(sample.key_expr).endswith("/jpeg")

    with zenoh.open(zenoh.Config.from_json5(json.dumps(access["zenoh_config"]))) as session:
        session.declare_subscriber(f"{access['key_prefix']}/**", heard)
        time.sleep(0.5)
        with lock:
            counts.update(messages=0, bytes=0, jpeg=0)
        time.sleep(duration_s)
        with lock:
            heard_counts = dict(counts)
    return {
        "messages_per_s": round(heard_counts["messages"] / duration_s, 1),
        "kbytes_per_s": round(heard_counts["bytes"] / duration_s / 1e3, 1),
        "camera_frames_per_s": round(heard_counts["jpeg"] / duration_s, 1),
    }


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:")) / 1024


def bus_flood(base: str, queries: int = 30_000, over_s: float = 2.0, floods: int = 2) -> dict | None:
    """A watcher floods `cmd/login` (`queries` in all, from `floods` processes, aiming at `over_s`; as fast as
    they can if slower) while another login's client asks `cmd/control_status` every 20 ms: its p50 and p99
    before and during the flood, the app's memory growth, and how much of the flood the bus refused."""
    import httpx
    import zenoh

    def access(name: str) -> tuple[str, dict | None]:
        token = _login(base, name)
        reply = httpx.get(f"{base}/api/bus", headers={"Authorization": f"Bearer {token}"}, timeout=10)
        return token, None if reply.status_code == 404 else reply.raise_for_status().json()

    (_, flooder), (measured_token, measured) = access("flooder"), access("measured")
    if flooder is None or measured is None:
        return None
    key = f"{measured['key_prefix']}/cmd/control_status"
    with zenoh.open(zenoh.Config.from_json5(json.dumps(measured["zenoh_config"]))) as client:

        def ask(duration_s: float, running=lambda: True) -> list[float]:
            taken, t0 = [], time.monotonic()
            while time.monotonic() - t0 < duration_s and running():
                started = time.perf_counter()
                list(client.get(key, payload=json.dumps({"session_token": measured_token, "command": {}}), timeout=5))
                taken.append(time.perf_counter() - started)
                time.sleep(0.02)
            return taken

        quiet = ask(3.0)
        before_mb, peak_mb = _rss_mb(), _rss_mb()
        argv = [json.dumps(flooder["zenoh_config"]), f"{flooder['key_prefix']}/cmd/login", str(queries // floods)]
        procs = [
            subprocess.Popen(
                [sys.executable, "-m", "backend.benchmarks.bus_flood", *argv, str(over_s)], stdout=subprocess.PIPE
            )
            for _ in range(floods)
        ]
        loaded: list[float] = []
        while any(p.poll() is None for p in procs):
            loaded += ask(0.5, lambda: any(p.poll() is None for p in procs))
            peak_mb = max(peak_mb, _rss_mb())
        sent = [json.loads(p.stdout.read()) for p in procs]

    def ms(values: list[float], q: float) -> float | None:
        return round(float(np.quantile(values, q)) * 1000, 1) if values else None  # JSON has no NaN

    return {
        "queries": sum(s["sent"] for s in sent),
        "flood_s": max(s["seconds"] for s in sent),
        "control_status_quiet_ms": {"p50": ms(quiet, 0.5), "p99": ms(quiet, 0.99)},
        "control_status_flooded_ms": {"p50": ms(loaded, 0.5), "p99": ms(loaded, 0.99), "asked": len(loaded)},
        "memory_growth_mb": round(peak_mb - before_mb, 1),
    }


def browser_frame_rate(base: str, duration_s: float = 10.0, started: threading.Event | None = None) -> dict | None:
    """Frames the app's page shows per second in headless Chromium, the distinct ones among them, the state
    updates it gets, and how old each frame is when painted. `started` is set when the counting begins."""
    if not (CHROMIUM.exists() and CHROMEDRIVER.exists()):
        return None
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import WebDriverWait

    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for argument in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(argument)
    driver = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=options)
    try:
        driver.get(f"{base}/")
        WebDriverWait(driver, 20).until(ec.presence_of_element_located((By.ID, "login-token")))
        driver.find_element(By.ID, "login-token").send_keys(TOKEN)
        driver.find_element(By.ID, "login-button").click()
        WebDriverWait(driver, 20).until(lambda d: d.execute_script(COUNTER_READY_JS))
        WebDriverWait(driver, 20).until(lambda d: d.execute_script(STREAM_READY_JS))
        driver.execute_script(COUNT_FRAMES_JS)
        before = driver.execute_script(STREAM_STATS_JS)
        if started is not None:
            started.set()
        time.sleep(duration_s)
        shown, distinct = driver.execute_script("return [window.__shown, window.__distinct.size]")
        after = driver.execute_script(STREAM_STATS_JS)
    finally:
        driver.quit()
    delays = after["glass_ms"]
    counted = int(min(len(delays), after["frames"] - before["frames"]))  # the frames painted while counting
    glass = np.array(delays[len(delays) - counted :])
    return {
        "shown_per_s": round(shown / duration_s, 2),
        "new_frames_per_s": round(distinct / duration_s, 2),
        "state_updates_per_s": round((after["states"] - before["states"]) / duration_s, 2),
        # The frame's capture (the robot's clock, tied to the server's by the state feed) to its painting.
        "glass_to_page_ms": None
        if glass.size == 0
        else {"median": round(float(np.median(glass)), 1), "p95": round(float(np.percentile(glass, 95)), 1)},
        "pushed": bool(after["streaming"]),
    }


def site_figures(cuts: int = 3) -> dict:
    """A router, two simulated robots and a console in separate network namespaces: how many robots the
    console sees, and how long from pulling a robot's cable (its veth down) to the console showing it
    unreachable, over `cuts` cuts per robot (mended between, the robot's stop released)."""
    import tempfile

    from backend.fleet import netns_site

    why_not = netns_site.available()
    if why_not:
        return {"robots": None, "unreachable_after_s": None, "skipped": why_not}
    with tempfile.TemporaryDirectory(prefix="pepper-grasp-site-") as folder:
        with netns_site.NetnsSite(Path(folder), robots=("a", "b")) as site:
            headers = site.console_login()
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                seen = site.robots_seen(headers)
                if len(seen) == 2 and all(r["reachable"] for r in seen.values()):
                    break
                time.sleep(0.2)
            robots = sum(r["reachable"] for r in site.robots_seen(headers).values())
            delays: list[float] = []
            for _ in range(cuts):
                for robot in site.robots:
                    t0 = time.monotonic()
                    site.cut(robot)
                    while site.robots_seen(headers)[robot]["reachable"] and time.monotonic() - t0 < 10:
                        time.sleep(0.02)
                    delays.append(time.monotonic() - t0)
                    site.mend(robot)
                    while not site.robots_seen(headers)[robot]["reachable"] and time.monotonic() - t0 < 40:
                        time.sleep(0.1)
    return {
        "robots": robots,
        "unreachable_after_s": round(float(np.median(delays)), 2) if delays else None,
        "unreachable_after_max_s": round(max(delays), 2) if delays else None,
        "cuts": len(delays),
    }


def run_serve_bench(settings: Settings | None = None) -> dict:
    settings = settings or Settings()
    with running_app(settings) as (base, app):
        time.sleep(2.0)  # the feeds are running
        # The watchers read the API while the browser watches the live page: all of it on this machine at once.
        counting, browser = threading.Event(), {}
        watching = threading.Thread(target=lambda: browser.update(figures=browser_frame_rate(base, 10.0, counting)))
        watching.start()
        counting.wait(timeout=90.0)
        runtime = app.state.runtime
        published, t0 = runtime.frames_published, time.monotonic()
        api = api_latency(base)
        produced_per_s = (runtime.frames_published - published) / (time.monotonic() - t0)
        watching.join()
        if browser.get("figures"):  # what the camera feed made meanwhile: the frames the page could have shown
            browser["figures"]["produced_frames_per_s"] = round(produced_per_s, 2)
        report = {
            "camera_rate_hz": settings.app.camera_rate_hz,
            "state_rate_hz": settings.app.state_rate_hz,
            "browser": browser.get("figures"),
            "api": api,
            "bus": bus_throughput(base),
            "estop": estop_latency(base, app),
        }
        report.update(estop_under_slow_sockets(base))
        report["bus_flood"] = bus_flood(base)
    report.update(site_figures())
    report["machine"] = f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}"
    return report


if __name__ == "__main__" and sys.argv[1:2] == ["--watch"]:  # the watchers' process (api_latency)
    print(json.dumps(_watch(sys.argv[2], json.loads(sys.stdin.read()), float(sys.argv[3]))))
