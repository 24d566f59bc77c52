"""Where the product keeps files it makes or fetches (never inside the repository), and how a name that
came from outside (a URL, a request) is turned into a path without leaving its folder.

What is kept here (sessions, their frames, reports) is the operator's: folders are made 0700 and files
0600, so other users of the machine read none of it.
"""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "PEPPER_GRASP_CACHE"
PRIVATE_DIR_MODE = 0o700
PRIVATE_FILE_MODE = 0o600


def cache_dir(*parts: str) -> Path:
    """$PEPPER_GRASP_CACHE or ~/.cache/pepper-grasp, with sub-folders created on demand (0700)."""
    root = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "pepper-grasp")
    return private_dir(root.joinpath(*parts))


def private_dir(path: Path) -> Path:
    """`path` made with its missing parents, each new folder only its owner's; an existing one is narrowed
    to 0700 if it is ours."""
    path = Path(path)
    missing = [p for p in (path, *path.parents) if not p.exists()]
    path.mkdir(parents=True, exist_ok=True)
    for folder in missing:
        os.chmod(folder, PRIVATE_DIR_MODE)
    if path.stat().st_uid == os.getuid() and path.stat().st_mode & 0o077:
        os.chmod(path, PRIVATE_DIR_MODE)
    return path


def write_private(path: Path, data: bytes) -> None:
    """Write `data` to a file only its owner can read, whatever the process's umask."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, PRIVATE_FILE_MODE)
    try:
        os.fchmod(descriptor, PRIVATE_FILE_MODE)
        with os.fdopen(descriptor, "wb", closefd=False) as out:
            out.write(data)
    finally:
        os.close(descriptor)


def file_inside(folder: Path, *parts: str) -> Path | None:
    """The regular file `folder/part/...`, or None when it does not exist, is no plain file, or lies
    outside `folder` once links are followed (a part that is "..", absolute, or a symlink pointing out).
    Callers still check each part's form: this is the last line, not the only one."""
    root = Path(folder).resolve()
    candidate = root.joinpath(*parts)
    try:
        resolved = candidate.resolve(strict=True)
    except (OSError, RuntimeError):
        return None
    if not resolved.is_relative_to(root) or resolved != candidate or not resolved.is_file():
        return None
    return resolved
