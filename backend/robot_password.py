"""A NAOqi 2.9 robot's password, from somewhere other processes cannot read it: never the command line,
which every user of the machine sees in /proc/PID/cmdline.

In order: the file named by `--password-file` (its first line; refused if group or others may read it),
$PEPPER_GRASP_ROBOT_PASSWORD, else a prompt when a person is at the terminal. Only tcps:// robots (NAOqi
2.9) take a password; for the others the answer is None.
"""

from __future__ import annotations

import getpass
import os
import stat
import sys
from collections.abc import Callable, Mapping
from pathlib import Path

from backend.errors import PasswordSourceError

PASSWORD_ENV = "PEPPER_GRASP_ROBOT_PASSWORD"
MAX_PASSWORD_CHARS = 256


def robot_password(
    robot: str,
    password_file: str | Path | None = None,
    environ: Mapping[str, str] = os.environ,
    prompt: Callable[[str], str] = getpass.getpass,
    interactive: Callable[[], bool] = lambda: sys.stdin.isatty(),
) -> str | None:
    if not robot.startswith("tcps://"):
        return None
    if password_file is not None:
        return _from_file(Path(password_file))
    if environ.get(PASSWORD_ENV):
        return environ[PASSWORD_ENV]
    if interactive():
        return prompt(f"password of the robot at {robot}: ") or None
    return None  # the adapter says the robot needs one


def _from_file(path: Path) -> str:
    try:
        mode = path.stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise PasswordSourceError(f"{path} may be read by other users: chmod 600 {path}")
        first = path.read_text(encoding="utf-8").splitlines()[:1]
    except OSError as error:
        raise PasswordSourceError(f"cannot read the password file {path}: {error}") from error
    password = first[0].strip() if first else ""
    if not password or len(password) > MAX_PASSWORD_CHARS:
        raise PasswordSourceError(f"{path} holds no password on its first line (at most {MAX_PASSWORD_CHARS} chars)")
    return password
