"""Slowing down guesses of the control token: a client with too many wrong tokens lately is not heard.

Each client (an HTTP client's address, a bus client's key) keeps the times of its last `failures_allowed`
wrong tokens. While all of them lie within the window, every login from that client is refused unheard
(its token is not even compared), until the oldest of them leaves the window. Other clients are not
affected, so the operator can still log in from elsewhere while a script hammers from one address.
At most `max_clients` are tracked, in the order of their last failure: the one quiet longest is forgotten
first, and those with no failure within the window are forgotten as they are met.
"""

from __future__ import annotations

import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable

from backend.errors import LoginThrottledError


class LoginThrottle:
    def __init__(
        self,
        failures_allowed: int = 10,
        window_s: float = 60.0,
        max_clients: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if failures_allowed < 1 or window_s <= 0 or max_clients < 1:
            raise ValueError("the login throttle needs at least one failure, a window and one client")
        self.failures_allowed = failures_allowed
        self.window_s = window_s
        self.max_clients = max_clients
        self._clock = clock
        self._failures: OrderedDict[str, deque[float]] = OrderedDict()  # by last failure, oldest first
        self._lock = threading.Lock()

    def check(self, client: str) -> None:
        """A LoginThrottledError while `client` has had `failures_allowed` wrong tokens within the window."""
        with self._lock:
            now = self._clock()
            self._forget_quiet(now)
            times = self._failures.get(client)
            if times is None or len(times) < self.failures_allowed:
                return
            wait_s = times[0] + self.window_s - now
            if wait_s > 0:
                raise LoginThrottledError(
                    f"too many wrong tokens from here: try again in {math.ceil(wait_s)} s", retry_after_s=wait_s
                )

    def failed(self, client: str) -> None:
        """Count a wrong token from `client`."""
        with self._lock:
            now = self._clock()
            times = self._failures.pop(client, None) or deque(maxlen=self.failures_allowed)
            times.append(now)
            self._failures[client] = times
            self._forget_quiet(now)
            while len(self._failures) > self.max_clients:
                self._failures.popitem(last=False)

    def succeeded(self, client: str) -> None:
        """The right token from `client`: its earlier mistakes are forgotten."""
        with self._lock:
            self._failures.pop(client, None)

    def tracked(self) -> int:
        with self._lock:
            return len(self._failures)

    def _forget_quiet(self, now: float) -> None:
        # Ordered by last failure: the front is the quietest, and the first one still in the window ends the sweep.
        while self._failures:
            client, times = next(iter(self._failures.items()))
            if now - times[-1] <= self.window_s:
                return
            del self._failures[client]
