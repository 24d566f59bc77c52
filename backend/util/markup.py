"""Text from elsewhere shown as text, never as markup: the one place that makes it inert.

Plan statuses, phase and session messages, causes, faults, operator names, robot ids, detector labels: they
come from the bus, another robot, a recorded session, an operator or a detector, and some of them reach a
renderer of markup. viser's markdown renders raw HTML (scripts included) on the app's origin, and turns
`![x](path)` into a server file read; an HTML report is a page on that origin too. So:

- markdown is made only by `markdown(template, **values)`: the template is the project's own (a literal,
  which tests/test_markup_sinks.py checks), every value is escaped by `markdown_text` unless it is already
  `Markdown` or a number. Values never go inside code spans, where escapes show as written;
- the sinks that render markup are called from here only (`add_markdown`, `set_markdown`), and they take
  `Markdown` alone: a plain str, whoever made it, is refused;
- viser's notifications and scene labels render their strings as text (React text nodes; glyphs on a
  canvas), so `notify` and `add_label` pass `plain_text`: escaping there would show `&lt;` to the operator;
- `html_text` escapes for HTML element content and quoted attribute values (the benchmarks' reports).
"""

from __future__ import annotations

import string
from collections.abc import Iterable
from enum import Enum
from typing import Any

MAX_TEXT_CHARS = 2000  # one value: longer ones are cut (a remote robot's message can be megabytes)
HTML_ESCAPES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
# CommonMark lets every ASCII punctuation character be escaped with a backslash; the HTML ones become
# entities instead (an escaped `&` would show the entity's name).
MARKDOWN_ESCAPED = frozenset(string.punctuation) - set(HTML_ESCAPES)
# Characters that reorder or break what is shown around them: bidirectional overrides and isolates.
_BIDI_CONTROLS = frozenset(chr(c) for c in (*range(0x202A, 0x202F), *range(0x2066, 0x206A)))


class Markdown(str):
    """Markdown the project wrote: its template with every value escaped. Only this module makes one."""


def plain_text(value: Any, limit: int = MAX_TEXT_CHARS) -> str:
    """`value` as one line of text: control characters (newlines included) become spaces, cut at `limit`."""
    text = value.value if isinstance(value, Enum) else value
    text = "" if text is None else str(text)
    if len(text) > limit:
        text = text[: limit - 1] + "…"
    return "".join(" " if ch in _BIDI_CONTROLS or ord(ch) < 0x20 or 0x7F <= ord(ch) < 0xA0 else ch for ch in text)


def markdown_text(value: Any, limit: int = MAX_TEXT_CHARS) -> str:
    """`value` as markdown that shows exactly its text: HTML characters as entities, markdown punctuation
    backslash-escaped, on one line (a newline could start a heading, a list or a raw HTML block)."""
    text = " ".join(plain_text(value, limit).split())
    return "".join(HTML_ESCAPES.get(ch) or (f"\\{ch}" if ch in MARKDOWN_ESCAPED else ch) for ch in text)


def html_text(value: Any) -> str:
    """`value` as HTML text, for element content or a quoted attribute value (whole: a report's figures are
    long, and an HTML page shows newlines as the page's author chose)."""
    text = value.value if isinstance(value, Enum) else value
    return "".join(HTML_ESCAPES.get(ch, ch) for ch in ("" if text is None else str(text)))


def _escaped(value: Any) -> Any:
    if isinstance(value, Markdown):
        return value
    if isinstance(value, int | float) and not isinstance(value, bool | Enum):
        return value  # digits, a point, a sign, e: inert, and the template may format them ({x:.1f})
    return markdown_text(value)


def markdown(template: str, **values: Any) -> Markdown:
    """The project's markdown `template` (str.format fields) filled with `values`, each escaped."""
    return Markdown(template.format(**{name: _escaped(value) for name, value in values.items()}))


def join_markdown(parts: Iterable[Markdown], separator: str = "\n") -> Markdown:
    """Markdown pieces joined (a plain str among them is escaped, not trusted)."""
    return Markdown(separator.join(part if isinstance(part, Markdown) else markdown_text(part) for part in parts))


def _checked(content: Markdown) -> Markdown:
    if not isinstance(content, Markdown):
        raise TypeError("markdown must be made by backend.util.markup.markdown(): a plain str is not trusted")
    return content


# -- the sinks: viser's markdown, notifications and labels are reached from here only --------------------------


def add_markdown(gui: Any, content: Markdown, **options: Any) -> Any:
    """A markdown element in a viser GUI (the server's or one client's)."""
    return gui.add_markdown(_checked(content), **options)


def set_markdown(handle: Any, content: Markdown) -> None:
    """Replace what a markdown element shows."""
    handle.content = _checked(content)


def notify(client: Any, title: Any, body: Any, color: str, auto_close_s: float | None) -> Any:
    """A notification in one browser's 3D view; viser renders its title and body as text."""
    return client.add_notification(
        plain_text(title, 200), plain_text(body), color=color, auto_close_seconds=auto_close_s
    )


def add_label(scene: Any, name: str, text: Any, **options: Any) -> Any:
    """A text label in a viser scene; viser draws it as glyphs."""
    return scene.add_label(name, plain_text(text, 200), **options)
