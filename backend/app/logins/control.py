"""Who may command the robot: a login with the app's token, and one controlling operator at a time.

Logging in with the token gives a session token (a bearer token for the API). Anyone logged in may
watch; commanding needs control. Control is taken when nobody holds it, released by its holder, or
taken over explicitly, which is logged. A controller that has not been heard from for
`idle_release_s` loses control, so a closed browser does not lock the robot away; a login not used for
`login_idle_timeout_s` ends, and `logout` ends one at once. Names are unique among the logged-in
operators, compared without case and look-alikes counted as one (`backend.app.logins.operator_names`), so the takeover
log always says who took the robot from whom.

Guessing the token is slowed per client (`backend.app.logins.throttle`), and at most `max_logins` are live: a
new one beyond that ends the login unused longest, never the controller's. Logins are kept in the order of
their last use, so looking one up, and ending those unused too long (from the front), costs the same with
thousands of logins as with one.
"""

from __future__ import annotations

import hmac
import logging
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from backend.app.logins.operator_names import mixed_scripts, name_skeleton, normalise_name
from backend.app.logins.throttle import LoginThrottle
from backend.errors import AuthError, ControlError, MixedScriptNameError, NameTakenError

if TYPE_CHECKING:
    from backend.config import AppSettings

log = logging.getLogger(__name__)
SESSION_COOKIE = "pepper_grasp_session"  # the browser's login: httpOnly, SameSite=Strict (POST /api/login)
LOCAL_CLIENT = "local"  # the throttle's key for a login that names no client of its own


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
        max_logins: int = 256,
        login_failures_allowed: int = 10,
        login_failure_window_s: float = 60.0,
        login_throttle_max_clients: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not token:
            raise ValueError("the control token must not be empty")
        if max_logins < 2:
            raise ValueError("max_logins must leave room for a login beside the controller's")
        self._clock = clock
        self._token = token
        self.idle_release_s = idle_release_s
        self.login_idle_timeout_s = login_idle_timeout_s
        self.max_logins = max_logins
        self.throttle = LoginThrottle(login_failures_allowed, login_failure_window_s, login_throttle_max_clients, clock)
        self._operators: OrderedDict[str, Operator] = OrderedDict()  # by session token, least recently used first
        self._names: dict[str, str] = {}  # name skeleton -> session token
        self._controller: str | None = None  # a session token
        self._lock = threading.Lock()
        self.log: list[dict] = []  # control changes: take, release, takeover

    @classmethod
    def for_app(cls, token: str, app: AppSettings) -> ControlDesk:
        """A desk with the `[app]` settings' limits."""
        return cls(
            token,
            login_idle_timeout_s=app.login_idle_timeout_s,
            max_logins=app.max_logins,
            login_failures_allowed=app.login_failures_allowed,
            login_failure_window_s=app.login_failure_window_s,
            login_throttle_max_clients=app.login_throttle_max_clients,
        )

    @staticmethod
    def generate_token() -> str:
        return secrets.token_urlsafe(18)

    def login(self, token: str, name: str, replacing: str | None = None, client: str = LOCAL_CLIENT) -> Operator:
        """A new session for `name`. The name must not be in use (or looked like) by another login heard from
        within `idle_release_s` (a page that is open polls far more often); `replacing` (the caller's current
        session token, from its cookie) lets a browser log in again under its own name at once. A login
        quiet for longer (a browser closed without logging out) gives its name up to the new one. A name that
        mixes scripts is refused (MixedScriptNameError) unless it is taken already (NameTakenError). `client`
        (an HTTP client's address, a bus client) is whom wrong tokens are counted against: a LoginThrottledError
        while it has had too many lately."""
        self.throttle.check(client)
        if not hmac.compare_digest(token.encode(), self._token.encode()):
            self.throttle.failed(client)
            raise AuthError("wrong token")
        self.throttle.succeeded(client)
        name = normalise_name(name)
        if not name:
            raise AuthError("a name is needed: who is operating?")
        key = name_skeleton(name)
        with self._lock:
            self._expire_logins()
            other = self._operators.get(self._names.get(key, ""))
            mine = other is not None and replacing is not None and hmac.compare_digest(other.session_token, replacing)
            if other is not None and not mine and self._clock() - other.last_seen_s <= self.idle_release_s:
                who = other.name if other.name.casefold() == name.casefold() else f"{name} looks like {other.name}, who"
                raise NameTakenError(
                    f"{who} is already logged in: choose another name (or log out there; a login unused for "
                    f"{self.idle_release_s:.0f} s gives its name up)"
                )
            scripts = mixed_scripts(name)  # after the look-alike check: beside a live Carol, `Cаrol` hears it is taken
            if scripts:
                raise MixedScriptNameError(f"{name} mixes scripts ({', '.join(scripts)}): write a name in one script")
            if other is not None:
                self._drop(other, "logged in again")
            if len(self._operators) >= self.max_logins:
                self._drop(self._longest_unused(), f"login ended ({self.max_logins} logins at most)")
            operator = Operator(name, secrets.token_urlsafe(24), self._clock())
            self._operators[operator.session_token] = operator
            self._names[key] = operator.session_token
        return operator

    def _longest_unused(self) -> Operator:
        """The login unused longest, other than the controller's (there are at least two logins)."""
        logins = iter(self._operators.values())
        oldest = next(logins)
        return next(logins) if oldest.session_token == self._controller else oldest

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
            self._operators.move_to_end(operator.session_token)
            return operator

    def peek(self, session_token: str | None) -> Operator | None:
        """The login behind a session token, if it is still live, without counting this as its use."""
        with self._lock:
            self._expire_logins()
            return self._operators.get(session_token or "")

    def _expire_logins(self) -> None:
        # Ordered by last use: the front is the longest unused, and the first login still fresh ends the sweep.
        now = self._clock()
        while self._operators:
            operator = next(iter(self._operators.values()))
            if now - operator.last_seen_s <= self.login_idle_timeout_s:
                return
            self._drop(operator, "login expired")

    def _drop(self, operator: Operator, why: str) -> None:
        self._operators.pop(operator.session_token, None)
        key = name_skeleton(operator.name)
        if self._names.get(key) == operator.session_token:
            del self._names[key]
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
