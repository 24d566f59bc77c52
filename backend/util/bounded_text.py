"""Error replies kept short: a body of a thousand bad keys gets a short answer, not an echo."""

from __future__ import annotations

MAX_ERROR_DETAIL_CHARS = 4_000
MAX_ERROR_ITEMS = 20


def bounded_detail(problems: list[str]) -> str:
    """Problems joined for an error reply, the first MAX_ERROR_ITEMS only, each and all cut short: the reply to
    a huge malformed body stays small."""
    shown = [p[:200] for p in problems[:MAX_ERROR_ITEMS]]
    if len(problems) > MAX_ERROR_ITEMS:
        shown.append(f"and {len(problems) - MAX_ERROR_ITEMS} more")
    return "; ".join(shown)[:MAX_ERROR_DETAIL_CHARS]
