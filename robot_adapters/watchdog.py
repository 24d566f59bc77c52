"""A deadman for motion commands, on the adapter side.

Continuing motion (a base velocity, joints still heading for their goals) is
allowed only while the controlling side keeps renewing: any command or
heartbeat renews, and a blocking call renews for as long as it runs (its
caller is waiting on it, so it is alive). When renewals stop for longer than
the timeout, the watchdog halts the robot once and records why.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

CHECK_PERIOD_S = 0.02


class CommandWatchdog:
    def __init__(self, timeout_s: float, on_expire: Callable[[], None], name: str = "watchdog") -> None:
        if not 0 < timeout_s:
            raise ValueError(f"watchdog timeout must be positive, got {timeout_s}")
        self.timeout_s = timeout_s
        self._on_expire = on_expire
        self._lock = threading.Lock()
        self._last_renewal = time.monotonic()
        self._armed = False
        self._busy = 0
        self._closed = threading.Event()
        self.last_expiry: str | None = None
        self.expiries = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def renew(self) -> None:
        with self._lock:
            self._last_renewal = time.monotonic()

    def arm(self) -> None:
        """Continuing motion has started: from now on it needs renewals."""
        with self._lock:
            self._armed = True
            self._last_renewal = time.monotonic()

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    @contextmanager
    def busy(self) -> Iterator[None]:
        """A blocking call is running: its caller is alive."""
        with self._lock:
            self._busy += 1
        try:
            yield
        finally:
            with self._lock:
                self._busy -= 1
                self._last_renewal = time.monotonic()

    def close(self) -> None:
        self._closed.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while not self._closed.wait(CHECK_PERIOD_S):
            with self._lock:
                silent_s = time.monotonic() - self._last_renewal
                expired = self._armed and not self._busy and silent_s > self.timeout_s
                if expired:
                    self._armed = False
            if expired:
                self.expiries += 1
                self.last_expiry = f"watchdog stopped motion: no command or heartbeat for {silent_s:.2f} s"
                try:
                    self._on_expire()
                except Exception as error:  # the link may be gone too; the fault is recorded either way
                    self.last_expiry += f" (stopping failed: {error})"
