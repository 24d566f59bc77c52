"""Import a native module that prints to the process's stdout at load time.

pybullet writes its build time to the process's stderr when imported, outside
Python's control; this silences both standard descriptors for the import
(a failed import still raises, and its traceback prints afterwards).
"""

from __future__ import annotations

import importlib
import os
import sys
from types import ModuleType


def import_quietly(name: str) -> ModuleType:
    if name in sys.modules:
        return sys.modules[name]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    try:
        with open(os.devnull, "w") as devnull:
            for fd in saved:
                os.dup2(devnull.fileno(), fd)
            return importlib.import_module(name)
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
