"""The virtual Pepper as a subprocess, for tests."""

from __future__ import annotations

from contextlib import contextmanager

from robot_adapters.virtual_naoqi.process import running_virtual_pepper


@contextmanager
def virtual_pepper(scheme: str = "tcp", password: str | None = None):
    with running_virtual_pepper(scheme, password=password) as (process, url):
        yield process, url
