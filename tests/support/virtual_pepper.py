"""The virtual Pepper as a subprocess, for tests, and robots started ahead of the tests that want them.

A fresh virtual Pepper, connected and awake, takes about 3 s: the process 1.4 s, connecting 1.2 s (disabling
Autonomous Life rests the robot, a real motion), waking it 0.7 s. Most of that is waiting on the robot. A module
whose tests each want a fresh robot of one kind lets `StartedAhead` start the next one while the current test
runs: every test still gets a robot that no other test has touched.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable, Hashable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import AbstractContextManager, ExitStack, contextmanager
from typing import Any

from robot_adapters.virtual_naoqi.process import running_virtual_pepper


@contextmanager
def virtual_pepper(scheme: str = "tcp", password: str | None = None):
    with running_virtual_pepper(scheme, password=password) as (process, url):
        yield process, url


Make = Callable[[], AbstractContextManager[Any]]


class StartedAhead:
    """Hands out what `make` makes, and keeps `depth` more of the same kind starting in the background.

    Asking for another kind ends the spares. A spare that failed to start is made again in the test, where its
    error shows. `close()` (at the end of the module) waits for the spares and ends them."""

    def __init__(self, depth: int = 2) -> None:
        self._depth = depth
        self._executor = ThreadPoolExecutor(max_workers=depth, thread_name_prefix="started-ahead")
        self._lock = threading.Lock()
        self._spares: deque[tuple[Hashable, Future]] = deque()

    @contextmanager
    def take(self, kind: Hashable, make: Make) -> Iterator[Any]:
        made = self._claim(kind)
        if made is None:
            made = _enter(make)
        with self._lock:
            while len(self._spares) < self._depth:
                self._spares.append((kind, self._executor.submit(_enter, make)))
        stack, value = made
        with stack:
            yield value

    def _claim(self, kind: Hashable) -> tuple[ExitStack, Any] | None:
        with self._lock:
            if self._spares and self._spares[0][0] != kind:
                stale, self._spares = list(self._spares), deque()
            else:
                stale = []
            spare = self._spares.popleft() if self._spares else None
        for _, future in stale:
            _end(future)
        if spare is None:
            return None
        try:
            return spare[1].result()
        except Exception:
            return None

    def close(self) -> None:
        with self._lock:
            spares, self._spares = list(self._spares), deque()
        for _, future in spares:
            _end(future)
        self._executor.shutdown(wait=True)


def _enter(make: Make) -> tuple[ExitStack, Any]:
    stack = ExitStack()
    try:
        return stack, stack.enter_context(make())
    except BaseException:
        stack.close()
        raise


def _end(spare: Future) -> None:
    try:
        stack, _ = spare.result()
    except Exception:  # it never started: nothing to end
        return
    stack.close()
