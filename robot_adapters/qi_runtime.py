"""libqi, loaded once with its console logging turned down.

libqi logs to stdout (e.g. "No Application was created" at the first session),
which would corrupt a command's JSON output; only errors are let through.
"""

from __future__ import annotations

from types import ModuleType


def load_qi() -> ModuleType:
    """The `qi` module; ImportError when the optional `pepper` extra is not installed."""
    import qi

    qi.logging.setLevel(qi.logging.ERROR)
    return qi
