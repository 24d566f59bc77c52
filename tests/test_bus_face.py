"""A bus face's bound on its clients' work: a token bucket of a rate and a burst."""

from __future__ import annotations

from backend.app.bus.face import TokenBucket


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def test_a_bucket_lets_its_burst_through_at_once_then_its_rate_and_saves_no_more_than_the_burst():
    clock = Clock()
    bucket = TokenBucket(rate_per_s=10.0, burst=5.0, clock=clock)
    assert [bucket.take() for _ in range(6)] == [True] * 5 + [False]
    clock.now_s = 0.1  # one token a tenth of a second
    assert bucket.take() and not bucket.take()
    clock.now_s = 100.0  # a long quiet saves the burst, not a thousand tokens
    assert sum(bucket.take() for _ in range(50)) == 5
