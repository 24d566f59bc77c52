"""The runtime's feed: one message type per topic, subscribers by topic, a failing subscriber isolated."""

from __future__ import annotations

import logging

import pytest

from backend.app.live.feed import MESSAGE_TYPE, Fault, Feed, Topic
from backend.planner.records import PlanInfo


def test_a_subscriber_hears_only_its_topic_and_gets_the_message_itself():
    feed = Feed()
    faults: list[Fault] = []
    feed.subscribe(Topic.FAULT, faults.append)
    feed.publish(Topic.PLAN, PlanInfo())
    feed.publish(Topic.FAULT, Fault("robot gone"))
    assert faults == [Fault("robot gone")]


def test_several_topics_come_with_their_topic_and_one_unsubscribe_ends_them_all():
    feed = Feed()
    heard: list[tuple[Topic, object]] = []
    unsubscribe = feed.subscribe((Topic.PLAN, Topic.FAULT), lambda topic, message: heard.append((topic, message)))
    feed.publish(Topic.PLAN, PlanInfo())
    feed.publish(Topic.FAULT, Fault(None))
    assert [topic for topic, _ in heard] == [Topic.PLAN, Topic.FAULT]
    unsubscribe()
    feed.publish(Topic.FAULT, Fault("again"))
    assert len(heard) == 2 and feed.subscriber_count() == 0


def test_a_message_of_another_type_is_refused_before_anyone_hears_it():
    feed = Feed()
    heard: list[object] = []
    feed.subscribe(Topic.FAULT, heard.append)
    with pytest.raises(TypeError, match="fault carries Fault, not str"):
        feed.publish(Topic.FAULT, "robot gone")
    assert heard == [] and set(MESSAGE_TYPE) == set(Topic)


def test_a_failing_subscriber_is_logged_and_the_others_still_hear(caplog):
    feed = Feed()
    heard: list[object] = []

    def broken(_message: object) -> None:
        raise RuntimeError("listener bug")

    feed.subscribe_each({Topic.PLAN: broken})
    feed.subscribe(Topic.PLAN, heard.append)
    with caplog.at_level(logging.ERROR):
        feed.publish(Topic.PLAN, PlanInfo())
    assert len(heard) == 1 and "a subscriber failed on plan" in caplog.text
