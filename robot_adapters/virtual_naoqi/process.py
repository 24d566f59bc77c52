"""Run `pepper-grasp virtual-pepper` as a child process on loopback (benchmarks, tests, demos)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

# The robot in the middle of the default room, facing 2.5 m of free floor.
OPEN_SPACE_START = (-1.2, -0.3, 0.0)
STARTUP_TIMEOUT_S = 60.0


@contextmanager
def running_virtual_pepper(
    scheme: str = "tcp", robot_start: Sequence[float] | None = OPEN_SPACE_START, extra: Sequence[str] = ()
) -> Iterator[tuple[subprocess.Popen, str]]:
    """Yield (process, URL) of a virtual Pepper listening on a free loopback port."""
    command = [sys.executable, "-m", "backend.cli", "virtual-pepper", "--listen", f"{scheme}://127.0.0.1:0", *extra]
    if robot_start is not None:
        command += ["--robot-start", *map(str, robot_start)]
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True
    )
    try:
        yield process, _read_url(process)
    finally:
        stop(process)


def _read_url(process: subprocess.Popen) -> str:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        line = process.stdout.readline()
        if not line:
            if process.poll() is not None:
                raise RuntimeError(f"the virtual Pepper exited with code {process.returncode} before listening")
            continue
        match = re.search(r"listening on (\S+)", line)
        if match:
            return match.group(1)
    raise RuntimeError(f"the virtual Pepper did not start within {STARTUP_TIMEOUT_S} s")


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        try:
            os.kill(process.pid, signal.SIGCONT)  # it may have been frozen on purpose
            process.terminate()
            process.wait(timeout=10)
        except (subprocess.TimeoutExpired, ProcessLookupError):
            process.kill()
            process.wait(timeout=10)
