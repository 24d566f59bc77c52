"""A websocket's workers (its pipes, its login watch) run until the first one ends; the others are cancelled."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable, Sequence

log = logging.getLogger(__name__)

CloseReason = tuple[int, str]  # the websocket close code and reason


async def first_to_end(
    workers: Sequence[Callable[[], Awaitable[CloseReason]]],
    quiet: tuple[type[BaseException], ...],
    what: str,
) -> CloseReason:
    """The close code and reason of the worker that ended first; (1000, "") when it failed instead (a failure
    not of the `quiet` kinds, which a closing socket raises, is logged as the end of `what`)."""
    tasks = [asyncio.ensure_future(worker()) for worker in workers]
    close: CloseReason = (1000, "")
    done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    for task in pending:
        task.cancel()
    for task in pending:
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
    for task in done:
        error = task.exception()
        if error is None:
            close = task.result()
        elif not isinstance(error, quiet):
            log.warning("%s ended: %r", what, error)
    return close
