"""The runtime's one typed feed: what the robot and the planner produce, by topic, to whoever listens.

Each topic carries one type of message (`MESSAGE_TYPE`), checked when it is published: a message of another
type is a programming error, raised at once in the publisher. A subscriber hears only the topics it asked
for, already typed, so nobody sorts messages by name:

    unsubscribe = feed.subscribe(Topic.STATE, lambda state: ...)            # the message
    unsubscribe = feed.subscribe((Topic.PHASE, Topic.SESSION), on_record)   # (topic, message)
    unsubscribe = feed.subscribe_each({Topic.PLAN: show_plan, Topic.MAP: show_map})

Messages are delivered on the publisher's thread (the feed loops', the session worker's, an API call's), in
the order subscribers joined. A subscriber that raises is logged and the others still hear the message: a
listener's failure never stops the feeds.
"""

from __future__ import annotations

import enum
import logging
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, overload

from backend.app.schemas import CameraFrameInfo, DepthEstimateInfo, RobotStateMessage
from backend.mapping.world_map import MapSnapshot
from backend.perception.depth_cloud import DepthCloud
from backend.planner.records import PhaseRecord, PlanInfo, SessionEvent, SessionRecord

log = logging.getLogger(__name__)

Unsubscribe = Callable[[], None]


class Topic(enum.StrEnum):
    STATE = "state"  # the robot's state, at `state_rate_hz`
    FRAME = "frame"  # a camera frame, at `camera_rate_hz`
    CLOUD = "cloud"  # the newest frame's dense depth as points, at `depth_cloud_rate_hz`
    DEPTH = "depth"  # the target's position from a look that measured it
    PLAN = "plan"  # what the planner is doing and means to do, whenever it moves on
    SESSION = "session"  # the session's record, as the store writes it
    PHASE = "phase"  # a phase's record, as the store writes it
    EVENT = "event"  # a session event
    MAP = "map"  # the world map, after every phase
    FAULT = "fault"  # the robot stopped answering (or answers again), or a session worker failed


@dataclass
class FramePacket:
    """A camera frame as the app hands it on: its info (with the planner's boxes) and its JPEG."""

    info: CameraFrameInfo
    jpeg: bytes


@dataclass(frozen=True)
class Fault:
    """What went wrong, as the operator reads it; None: the robot answers again."""

    message: str | None


MESSAGE_TYPE: dict[Topic, type] = {
    Topic.STATE: RobotStateMessage,
    Topic.FRAME: FramePacket,
    Topic.CLOUD: DepthCloud,
    Topic.DEPTH: DepthEstimateInfo,
    Topic.PLAN: PlanInfo,
    Topic.SESSION: SessionRecord,
    Topic.PHASE: PhaseRecord,
    Topic.EVENT: SessionEvent,
    Topic.MAP: MapSnapshot,
    Topic.FAULT: Fault,
}
assert set(MESSAGE_TYPE) == set(Topic), "every topic has its message type"


@dataclass(frozen=True, eq=False)  # one per subscribe call, removed by identity
class _Subscription:
    topic: Topic
    deliver: Callable[[Any], None]


class Feed:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        # Per topic, replaced (never mutated) on every change: publishing reads it without the lock.
        self._subscriptions: dict[Topic, tuple[_Subscription, ...]] = {topic: () for topic in Topic}

    def publish(self, topic: Topic, message: Any) -> None:
        """Hand `message` to every subscriber of `topic`, on this thread; TypeError if it is not the topic's type."""
        topic = Topic(topic)
        wanted = MESSAGE_TYPE[topic]
        if not isinstance(message, wanted):
            raise TypeError(f"{topic} carries {wanted.__name__}, not {type(message).__name__}")
        for subscription in self._subscriptions[topic]:
            try:
                subscription.deliver(message)
            except Exception:  # a subscriber's failure must not stop the feeds
                log.exception("a subscriber failed on %s", topic)

    @overload
    def subscribe(self, topics: Topic, callback: Callable[[Any], None]) -> Unsubscribe: ...

    @overload
    def subscribe(self, topics: Iterable[Topic], callback: Callable[[Topic, Any], None]) -> Unsubscribe: ...

    def subscribe(self, topics: Topic | Iterable[Topic], callback: Callable[..., None]) -> Unsubscribe:
        """`callback(message)` for each message of one topic; `callback(topic, message)` for several topics."""
        if isinstance(topics, Topic):
            return self._add([_Subscription(topics, callback)])
        chosen = [Topic(t) for t in topics]
        return self._add([_Subscription(t, _tagged(t, callback)) for t in chosen])

    def subscribe_each(self, handlers: Mapping[Topic, Callable[[Any], None]]) -> Unsubscribe:
        """One handler per topic, `handler(message)`, all undone by the one unsubscribe returned."""
        return self._add([_Subscription(Topic(t), handler) for t, handler in handlers.items()])

    def subscriber_count(self, topic: Topic | None = None) -> int:
        """How many subscriptions `topic` has (all topics together: None)."""
        subscriptions = self._subscriptions
        return len(subscriptions[Topic(topic)]) if topic is not None else sum(map(len, subscriptions.values()))

    def _add(self, subscriptions: list[_Subscription]) -> Unsubscribe:
        with self._lock:
            for s in subscriptions:
                self._subscriptions[s.topic] = (*self._subscriptions[s.topic], s)

        def unsubscribe() -> None:
            with self._lock:
                for s in subscriptions:
                    self._subscriptions[s.topic] = tuple(x for x in self._subscriptions[s.topic] if x is not s)

        return unsubscribe


def _tagged(topic: Topic, callback: Callable[[Topic, Any], None]) -> Callable[[Any], None]:
    return lambda message: callback(topic, message)


__all__ = ["MESSAGE_TYPE", "Fault", "Feed", "FramePacket", "Topic", "Unsubscribe"]
