"""The operator pages, assembled once at start-up from web/shell.html and one file per page in web/pages/.

The shell holds what every page shares: the head, the top bar (brand, nav, whoami, log-out, e-stop), the
login card, the panel that holds the page's own part, and the toasts. A page file holds only that part,
after a comment giving its title, its `data-page` (which picks its code in web/js/main.js) and the nav link that
is marked aria-current="page" on it:

    <!--
      title: pepper-grasp · sessions
      page: sessions
      nav: sessions.html
    -->
            <section class="card">...

The shell's {{title}}, {{page}} and {{content}} are filled in once, so what is served is plain HTML: the
login card and every id are there before any script runs. Requests only look the finished pages up by
name; no request path reaches the files or the assembly. The rest of web/ (the ES modules in js/, app.css) is served as
files, as before, but the shell and page files are not. `/commands.js` is generated from the command table
(`backend.app.commands`): the page's client imports it, so no path or phase list is copied into web/.
"""

from __future__ import annotations

import itertools
import os
import re
from pathlib import Path

from starlette.responses import HTMLResponse, Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

from backend.app.commands import commands_module
from backend.util.markup import html_text

SHELL = "shell.html"
COMMANDS_MODULE = "commands.js"
PAGES_DIR = "pages"
FIELDS = ("title", "page", "nav")
_HEADER = re.compile(r"\A<!--\r?\n(.*?)\r?\n-->\r?\n", re.S)
_PLACEHOLDER = re.compile(r"\{\{(\w+)\}\}")


def assemble_page(shell: str, source: str, name: str = "page") -> str:
    """One served page: `source` (a page file: its header comment, then its content) in `shell`.

    Raises ValueError on a malformed page or shell, so a broken page stops the app at start-up rather
    than being served half-filled."""
    header = _HEADER.match(source)
    if header is None:
        raise ValueError(f"{name}: it does not start with the comment naming its {', '.join(FIELDS)}")
    fields = {}
    for line in header.group(1).splitlines():
        key, colon, value = line.partition(":")
        if colon:
            fields[key.strip()] = value.strip()
    if sorted(fields) != sorted(FIELDS):
        raise ValueError(f"{name}: its header names {sorted(fields)}, not {sorted(FIELDS)}")

    before, nav_open, rest = shell.partition("<nav>")
    nav, nav_close, after = rest.partition("</nav>")
    link = f'<a href="{fields["nav"]}">'
    if not nav_close or nav.count(link) != 1:
        raise ValueError(f"{name}: the shell's <nav> has no single {link}")
    nav = nav.replace(link, f'<a href="{fields["nav"]}" aria-current="page">')

    values = {
        "title": html_text(fields["title"]),
        "page": html_text(fields["page"]),
        "content": source[header.end() :].strip("\n"),
    }

    def fill(match: re.Match[str]) -> str:
        if match.group(1) not in values:
            raise ValueError(f"{SHELL}: no value for {match.group(0)}")
        return values[match.group(1)]

    # One pass over the shell only: text in a page's content is never taken for a placeholder.
    return _PLACEHOLDER.sub(fill, before + nav_open + nav + nav_close + after)


def assemble_pages(web_dir: Path) -> dict[str, str]:
    """Every page in `web_dir`/pages, by the file name it is served under."""
    shell = (web_dir / SHELL).read_text(encoding="utf-8")
    pages = {
        source.name: assemble_page(shell, source.read_text(encoding="utf-8"), source.name)
        for source in sorted((web_dir / PAGES_DIR).glob("*.html"))
    }
    if "index.html" not in pages:
        raise ValueError(f"{web_dir / PAGES_DIR} has no index.html to serve at /")
    return pages


class WebFiles(StaticFiles):
    """web/ served as StaticFiles serves it, with the assembled pages in place of their source files."""

    def __init__(self, directory: Path) -> None:
        super().__init__(directory=directory, html=True)
        self.pages = assemble_pages(Path(directory))
        # Generated, not kept in web/: the command table as the page's client imports it.
        self.modules = {COMMANDS_MODULE: commands_module()}
        self._root = Path(os.path.realpath(directory))
        # Hidden by file identity, not by name: an alias (/%2e%2e/web/shell.html, /Shell.html on a
        # case-insensitive disk) opens the same file and is refused all the same.
        self._sources = {_identity(self._root / SHELL), _identity(self._root / PAGES_DIR)}

    async def get_response(self, path: str, scope: Scope) -> Response:
        name = "index.html" if path == "." else path
        if scope["method"] in ("GET", "HEAD") and name in self.pages:
            return HTMLResponse(self.pages[name])
        if scope["method"] in ("GET", "HEAD") and name in self.modules:
            return Response(self.modules[name], media_type="text/javascript")
        return await super().get_response(path, scope)

    def lookup_path(self, path: str) -> tuple[str, os.stat_result | None]:
        full_path, stat_result = super().lookup_path(path)
        if stat_result is not None:
            found = Path(full_path)  # resolved and inside the served folder: StaticFiles checked it
            inside = itertools.takewhile(lambda folder: folder != self._root, found.parents)
            if any(_identity(each) in self._sources for each in (found, *inside)):
                return "", None
        return full_path, stat_result


def _identity(path: Path) -> tuple[int, int]:
    info = os.stat(path)
    return info.st_dev, info.st_ino
