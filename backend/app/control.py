"""Who may command the robot: a login with the app's token, and one controlling operator at a time.

Logging in with the token gives a session token (a bearer token for the API). Anyone logged in may
watch; commanding needs control. Control is taken when nobody holds it, released by its holder, or
taken over explicitly, which is logged. A controller that has not been heard from for
`idle_release_s` loses control, so a closed browser does not lock the robot away; a login not used for
`login_idle_timeout_s` ends, and `logout` ends one at once. Names are unique among the logged-in
operators (compared without case), so the takeover log always says who took the robot from whom.
"""

from __future__ import annotations

import hmac
import logging
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from backend.errors import AuthError, ControlError, NameTakenError

log = logging.getLogger(__name__)
SESSION_COOKIE = "pepper_grasp_session"  # the browser's login: httpOnly, SameSite=Strict (POST /api/login)


@dataclass
class Operator:
    name: str
    session_token: str
    last_seen_s: float


class ControlDesk:
    def __init__(
        self,
        token: str,
        idle_release_s: float = 60.0,
        login_idle_timeout_s: float = 1800.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not token:
            raise ValueError("the control token must not be empty")
        self._clock = clock
        self._token = token
        self.idle_release_s = idle_release_s
        self.login_idle_timeout_s = login_idle_timeout_s
        self._operators: dict[str, Operator] = {}
        self._controller: str | None = None  # a session token
        self._lock = threading.Lock()
        self.log: list[dict] = []  # control changes: take, release, takeover

    @staticmethod
    def generate_token() -> str:
        return secrets.token_urlsafe(18)

    def login(self, token: str, name: str, replacing: str | None = None) -> Operator:
        """A new session for `name`. The name must not be in use by another login heard from within
        `idle_release_s` (a page that is open polls far more often); `replacing` (the caller's current
        session token, from its cookie) lets a browser log in again under its own name at once. A login
        quiet for longer (a browser closed without logging out) gives its name up to the new one."""
        if not hmac.compare_digest(token.encode(), self._token.encode()):
            raise AuthError("wrong token")
        name = " ".join(name.split())
        if not name:
            raise AuthError("a name is needed: who is operating?")
        with self._lock:
            self._expire_logins()
            for other in list(self._operators.values()):
                if other.name.casefold() == name.casefold():
                    mine = replacing is not None and hmac.compare_digest(other.session_token, replacing)
                    if not mine and self._clock() - other.last_seen_s <= self.idle_release_s:
                        raise NameTakenError(
                            f"{other.name} is already logged in: choose another name (or log out there; a login "
                            f"unused for {self.idle_release_s:.0f} s gives its name up)"
                        )
                    self._drop(other, "logged in again")
            operator = Operator(name, secrets.token_urlsafe(24), self._clock())
            self._operators[operator.session_token] = operator
        return operator

    def logout(self, session_token: str | None) -> Operator:
        """End a login now; its control, if it held it, is released."""
        with self._lock:
            operator = self._operators.get(session_token or "")
            if operator is None:
                raise AuthError("not logged in")
            self._drop(operator, "logged out")
        return operator

    def who(self, session_token: str | None) -> Operator:
        with self._lock:
            self._expire_logins()
            operator = self._operators.get(session_token or "")
            if operator is None:
                raise AuthError("log in first (POST /api/login with the app's token)")
            operator.last_seen_s = self._clock()
            return operator

    def peek(self, session_token: str | None) -> Operator | None:
        """The login behind a session token, if it is still live, without counting this as its use."""
        with self._lock:
            self._expire_logins()
            return self._operators.get(session_token or "")

    def _expire_logins(self) -> None:
        now = self._clock()
        for operator in list(self._operators.values()):
            if now - operator.last_seen_s > self.login_idle_timeout_s:
                self._drop(operator, "login expired")

    def _drop(self, operator: Operator, why: str) -> None:
        self._operators.pop(operator.session_token, None)
        if self._controller == operator.session_token:
            self._controller = None
            self._record(f"released ({why})", operator.name)
        log.info("%s: %s", operator.name, why)

    def controller(self) -> Operator | None:
        with self._lock:
            self._expire_logins()
            self._expire()
            return self._operators.get(self._controller or "")

    def _expire(self) -> None:
        holder = self._operators.get(self._controller or "")
        if holder is not None and self._clock() - holder.last_seen_s > self.idle_release_s:
            self._record("released (idle)", holder.name)
            self._controller = None

    def take(self, session_token: str, takeover: bool = False) -> Operator:
        operator = self.who(session_token)
        with self._lock:
            self._expire()
            holder = self._operators.get(self._controller or "")
            if holder is not None and holder.session_token != session_token:
                if not takeover:
                    raise ControlError(
                        f"{holder.name} controls the robot: ask them to release it, or take over explicitly"
                    )
                self._record("taken over", operator.name, previous=holder.name)
                log.warning("%s took control over from %s", operator.name, holder.name)
            elif holder is None:
                self._record("taken", operator.name)
            self._controller = session_token
        return operator

    def release(self, session_token: str) -> None:
        operator = self.who(session_token)
        with self._lock:
            if self._controller == session_token:
                self._controller = None
                self._record("released", operator.name)

    def require_control(self, session_token: str | None) -> Operator:
        operator = self.who(session_token)
        with self._lock:
            self._expire()
            if self._controller != operator.session_token:
                holder = self._operators.get(self._controller or "")
                raise ControlError(
                    "take control first (POST /api/control)"
                    if holder is None
                    else f"{holder.name} controls the robot; you are watching"
                )
        return operator

    def _record(self, action: str, name: str, previous: str | None = None) -> None:
        self.log.append({"time_s": time.time(), "action": action, "operator": name, "previous": previous})
