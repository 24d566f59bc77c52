"""Silence native code that prints to the process's stdout or stderr.

pybullet writes its build time to stderr when imported, and its EGL plugin
writes the GL vendor to stdout when loaded, outside Python's control. Either
would corrupt a command's JSON output; these helpers mute both descriptors for
the duration (exceptions still raise and print afterwards).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import sys
from collections.abc import Iterator
from types import ModuleType


@contextlib.contextmanager
def silenced_stdio() -> Iterator[None]:
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as devnull:
            for fd in saved:
                os.dup2(devnull.fileno(), fd)
            yield
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)


def import_quietly(name: str) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    with silenced_stdio():
        return importlib.import_module(name)
