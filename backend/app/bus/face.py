"""One face of the state bus: a zenoh session that carries the robot's keys and answers its commands, with a
bound on the work its clients may ask for.

The bus has one face towards the routers of `bus_connect` (consoles and other hosts), and one per login that
asked GET /api/bus, on a listener of its own with that login's own zenoh user and password. Faces are not
linked to each other: nothing a watcher says on its face reaches the router or another watcher, and closing a
face (its login ended) ends its links at once, so its credentials stop working.

Commands are bounded per face: at most `pending_max` queued or running, and a token bucket of `rate_per_s`
(burst `burst`). A query past either does no other work: it is answered 429 (at most every
`BUSY_REPLY_EVERY_S`) or dropped. A flood from one client costs the others a queue of `pending_max` at most.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor
from typing import Any

import zenoh

log = logging.getLogger(__name__)

BUSY_REPLY = json.dumps({"ok": False, "status": 429, "detail": "too many commands from this client: slow down"})
# A refused query is answered 429 at most this often per face, the others dropped unanswered (their askers time
# out): under a flood, replying to each costs the app more than the flood itself.
BUSY_REPLY_EVERY_S = 0.1


class TokenBucket:
    """`rate_per_s` tokens a second, at most `burst` saved; `take()` says whether one was there."""

    def __init__(self, rate_per_s: float, burst: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate_per_s, self.burst, self._clock = float(rate_per_s), float(burst), clock
        self._tokens, self._at = float(burst), clock()

    def take(self) -> bool:
        now = self._clock()
        self._tokens = min(self.burst, self._tokens + (now - self._at) * self.rate_per_s)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


class BusFace:
    """A zenoh session publishing the robot's topics under `prefix` and answering `prefix/cmd/*`.

    `answer(name, payload, client)` makes a command's reply (a dict); `inline(name)` says whether a command is
    answered on zenoh's thread at once (the e-stop) rather than on `executor`. `client` names this face for
    the login throttle.
    """

    def __init__(
        self,
        config: zenoh.Config,
        prefix: str,
        topics: dict[str, tuple[zenoh.Encoding, zenoh.Priority]],
        answer: Callable[[str, bytes, str], dict],
        inline: Callable[[str], bool],
        executor: Executor,
        client: str,
        pending_max: int,
        rate_per_s: float,
        burst: float,
        on_close: Callable[[], None] | None = None,
    ) -> None:
        self.prefix, self.client = prefix, client
        self._answer, self._inline, self._executor = answer, inline, executor
        self._pending_max = pending_max
        self._bucket = TokenBucket(rate_per_s, burst)
        self._lock = threading.Lock()
        self._pending = 0
        self.refused = 0  # commands refused past the bounds: the face's flood counter
        self._told_busy_at = -1e9
        self._closed = False
        self._failing: set[str] = set()
        self._on_close = on_close
        self.session = zenoh.open(config)
        try:
            drop = zenoh.CongestionControl.DROP
            self._publishers = {
                topic: self.session.declare_publisher(
                    f"{prefix}/{topic}", encoding=encoding, congestion_control=drop, priority=priority
                )
                for topic, (encoding, priority) in topics.items()
            }
            self._queryable = self.session.declare_queryable(f"{prefix}/cmd/*", self._on_query)
        except Exception:
            self.session.close()
            raise

    @property
    def closed(self) -> bool:
        return self._closed

    def put(self, topic: str, payload: str | bytes) -> None:
        """Publish; a failure is logged once per topic until it works again, never raised (the feeds go on)."""
        if self._closed:
            return
        try:
            self._publishers[topic].put(payload)
        except Exception:
            if not self._closed and topic not in self._failing:
                self._failing.add(topic)
                log.exception("state bus (%s): publishing %s failed (logged once until it works again)", self, topic)
            return
        self._failing.discard(topic)

    # -- commands ----------------------------------------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        """zenoh's thread: refuse at once what is over this face's bounds, answer the e-stop here, queue the rest."""
        name = str(query.key_expr).rsplit("/", 1)[-1]
        inline = self._inline(name)
        with self._lock:
            admitted = self._bucket.take() and (inline or self._pending < self._pending_max)
            if admitted and not inline:
                self._pending += 1
        if not admitted:
            self.refused += 1
            now = time.monotonic()
            if now - self._told_busy_at >= BUSY_REPLY_EVERY_S:  # said now and then: replying to all costs too much
                self._told_busy_at = now
                self._reply(query, BUSY_REPLY, ok=False)
            else:
                query.drop()
            return
        if inline:
            self._run(query, name, queued=False)
            return
        try:
            self._executor.submit(self._run, query, name, True)
        except RuntimeError:  # closing: no new work
            with self._lock:
                self._pending -= 1
            query.drop()

    def _run(self, query: zenoh.Query, name: str, queued: bool) -> None:
        body: str | None = None
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            body = json.dumps(self._answer(name, payload, self.client), allow_nan=False)
        except Exception:
            if not self._closed:
                log.exception("state bus: answering cmd/%s failed", name)
        finally:
            if queued:
                with self._lock:
                    self._pending -= 1
        if body is None:
            query.drop()
            return
        self._reply(query, body, ok=True)

    def _reply(self, query: zenoh.Query, body: str, ok: bool) -> None:
        """Answer and let go of the query; a face closing meanwhile makes that fail, which is no news."""
        try:
            key = str(query.key_expr)
            if not ok or "*" in key or "$" in key:  # a wildcard query names no command: nothing to reply on
                query.reply_err(body, encoding=zenoh.Encoding.APPLICATION_JSON)
            else:
                query.reply(key, body, encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            if not self._closed:
                log.exception("state bus: replying on %s failed", self)
        finally:
            query.drop()

    # -- lifecycle ---------------------------------------------------------------------------------

    def own_locators(self) -> list[str]:
        """Where this session listens, ports resolved (from its own read-only admin space)."""
        zid = str(self.session.zid())
        for reply in self.session.get(f"@/{zid}/peer", timeout=2.0):
            if reply.ok is not None:
                try:
                    return [str(x) for x in json.loads(reply.ok.payload.to_bytes()).get("locators", [])]
                except (ValueError, AttributeError):
                    break
        return []

    def close(self) -> None:
        """End the session and its links (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for handle in (self._queryable, *self._publishers.values()):
            try:
                handle.undeclare()
            except Exception:
                log.debug("state bus: undeclaring failed", exc_info=True)
        self.session.close()
        if self._on_close is not None:
            self._on_close()

    def describe(self) -> dict[str, Any]:
        return {"client": self.client, "refused": self.refused, "closed": self._closed}

    def __repr__(self) -> str:
        return f"BusFace({self.client!r}, closed={self._closed})"
