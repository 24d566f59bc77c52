"""Text from elsewhere is shown as text, never as markup (backend/util/markup.py).

Static checks: the calls that render markup (viser's markdown, HTML, notifications and labels; the pages'
innerHTML and kin) appear only where they are allowed, and every markdown template is the project's own
literal. Then the escaping itself: whatever a value holds, it renders as its own text."""

from __future__ import annotations

import ast
import re
import string
from pathlib import Path

import pytest

from backend.util.markup import (
    add_markdown,
    html_text,
    join_markdown,
    markdown,
    markdown_text,
    notify,
    plain_text,
    set_markdown,
)

ROOT = Path(__file__).resolve().parents[1]
SANCTIONED = "backend/util/markup.py"
# viser's sinks: what they are given is rendered as markdown or HTML (or, for notifications and labels, as
# text that still goes through one place, so that a change of viser's rendering is met in one place).
PYTHON_SINKS = re.compile(r"\.(add_markdown|add_html|add_notification|add_label|add_gui_markdown)\b|\.content\s*=(?!=)")
# The pages' sinks: each parses its string as HTML. The pages use textContent and DOM nodes only.
JS_SINKS = re.compile(
    r"\b(innerHTML|outerHTML|insertAdjacentHTML|document\.write(ln)?|srcdoc)\b|new Function\b|\beval\("
)
# Where a sink is allowed besides the sanctioned module: "path": ("why", how many). None today.
ALLOWED: dict[str, tuple[str, int]] = {}
PAYLOADS = (
    '<iframe srcdoc="<script>parent.__pwned=1</script>"></iframe>',
    "<img src=x onerror=alert(1)>",
    "**bold** _em_ `code` [link](javascript:alert(1)) ![x](/etc/passwd)",
    "line\n# heading\n\n<div>\n- item",
    "&lt;script&gt; \\<b> \\\\",
)


def sources(folder: str, pattern: str) -> list[Path]:
    return sorted(p for p in (ROOT / folder).rglob(pattern) if "node_modules" not in p.parts)


def offenders(files: list[Path], sink: re.Pattern[str]) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for path in files:
        relative = path.relative_to(ROOT).as_posix()
        if relative == SANCTIONED:
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("//")[0] if path.suffix == ".js" else line.split("#")[0]
            if sink.search(code):
                found.setdefault(relative, []).append(f"{number}: {line.strip()}")
    return found


def unexpected(found: dict[str, list[str]]) -> dict[str, list[str]]:
    return {path: lines for path, lines in found.items() if ALLOWED.get(path, ("", 0))[1] != len(lines)}


def test_only_the_markup_module_calls_viser_sinks_that_render_markup():
    found = offenders(sources("backend", "*.py"), PYTHON_SINKS)
    assert unexpected(found) == {}, "route these through backend/util/markup.py (markdown(), notify(), add_label())"


def test_the_pages_never_parse_data_as_html():
    modules = sources("web", "*.js")  # every page module: web/js/main.js and what it imports
    assert ROOT / "web" / "js" / "main.js" in modules and len(modules) > 1
    found = offenders(modules, JS_SINKS)
    assert unexpected(found) == {}, "the pages put data in with textContent or el(); never as HTML"


def test_the_pages_have_no_inline_script_or_handler():
    for path in sources("web", "*.html"):
        html = path.read_text(encoding="utf-8")
        assert not re.search(r"<script(?![^>]*\bsrc=)", html), f"{path.name}: an inline script"
        assert not re.search(r"\son[a-z]+\s*=", html), f"{path.name}: an inline event handler"


def test_every_markdown_template_is_a_literal_of_the_project():
    """`markdown(template, **values)` escapes the values, not the template: a template made from data (an
    f-string, a variable) would be rendered raw."""
    bad = []
    for path in sources("backend", "*.py"):
        if path.relative_to(ROOT).as_posix() == SANCTIONED:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Call):
                continue
            name = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", "")
            if name == "Markdown":
                bad.append(f"{path.name}:{node.lineno}: Markdown() made outside the markup module")
            if name != "markdown" or not node.args:
                continue
            template = node.args[0]
            literal = isinstance(template, ast.Constant) and isinstance(template.value, str)
            constant = isinstance(template, ast.Name) and template.id.isupper()  # a module's constant
            if not (literal or constant):
                bad.append(f"{path.name}:{node.lineno}: markdown() with a template that is not a literal")
    assert bad == []


# -- what the escaping makes of values -----------------------------------------------------------------------


def read_back(text: str) -> str:
    """What markdown shows for `text` if it holds no markup: fails on any punctuation left unescaped."""
    shown, i = [], 0
    entities = {"&amp;": "&", "&lt;": "<", "&gt;": ">", "&quot;": '"', "&#39;": "'"}
    while i < len(text):
        ch = text[i]
        if ch == "\\":
            assert text[i + 1] in string.punctuation, f"a stray backslash at {i} in {text!r}"
            shown.append(text[i + 1])
            i += 2
            continue
        if ch == "&":
            entity = next((e for e in entities if text.startswith(e, i)), None)
            assert entity is not None, f"a bare & at {i} in {text!r}"
            shown.append(entities[entity])
            i += len(entity)
            continue
        assert ch not in string.punctuation, f"{ch!r} left as markup at {i} in {text!r}"
        shown.append(ch)
        i += 1
    return "".join(shown)


@pytest.mark.parametrize("payload", PAYLOADS)
def test_a_value_in_markdown_shows_as_its_own_text(payload):
    text = markdown_text(payload)
    assert "\n" not in text  # one line: no heading, list or HTML block can start
    assert read_back(text) == " ".join(payload.split())
    assert markdown("**{value}**", value=payload) == f"**{text}**"


def test_markdown_escapes_values_but_keeps_numbers_and_markdown_pieces():
    line = markdown("{name} {x:.1f}", name="a_b", x=4.123)
    assert line == "a\\_b 4.1"
    assert markdown("**{inner}** {more}", inner=line, more="<b>") == "**a\\_b 4.1** &lt;b&gt;"
    assert join_markdown([markdown("- {a}", a="x"), "*y*"]) == "- x\n\\*y\\*"  # a plain str is escaped


def test_the_sinks_refuse_a_plain_string_and_pass_text_to_notifications_as_text():
    class Handle:
        content = ""

    class Gui:
        def add_markdown(self, content, **options):
            return content

    with pytest.raises(TypeError):
        set_markdown(Handle(), "<img src=x onerror=alert(1)>")  # type: ignore[arg-type]
    with pytest.raises(TypeError):
        add_markdown(Gui(), "**raw**")  # type: ignore[arg-type]
    handle = Handle()
    set_markdown(handle, markdown("{x}", x="<b>"))
    assert handle.content == "&lt;b&gt;"

    sent = {}

    class Client:
        def add_notification(self, title, body, **options):
            sent.update(title=title, body=body)

    notify(Client(), "<b>fault</b>", "a\nb\u202e", "red", 5.0)
    assert sent == {"title": "<b>fault</b>", "body": "a b "}  # viser renders them as text: no entities
    assert plain_text("x" * 5000).endswith("…") and len(plain_text("x" * 5000)) == 2000


def test_html_text_escapes_element_content_and_attribute_values():
    assert html_text("<a href='x'>\"&\"</a>") == "&lt;a href=&#39;x&#39;&gt;&quot;&amp;&quot;&lt;/a&gt;"
