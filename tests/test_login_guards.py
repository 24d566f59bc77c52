"""The login's guards: guessing the token is slow, a token set by hand is hard to guess, a name cannot pass for
another's, and logins are bounded and cheap to look up however many there are.

Unit tests on the control desk run on a fake clock; the rest go through the real server (uvicorn on loopback),
each client speaking from a loopback address of its own, since the throttle counts per address.
"""

from __future__ import annotations

import logging
import os
import secrets
import subprocess
import sys
import time

import httpx
import pytest

pytest.importorskip("fastapi")

from backend.app.logins.control import ControlDesk  # noqa: E402
from backend.app.logins.operator_names import mixed_scripts, name_skeleton  # noqa: E402
from backend.app.logins.throttle import LoginThrottle  # noqa: E402
from backend.app.logins.token_strength import MIN_TOKEN_BITS, token_bits  # noqa: E402
from backend.app.server import TOKEN_ENV, resolve_token  # noqa: E402
from backend.config import Settings  # noqa: E402
from backend.errors import (  # noqa: E402
    AuthError,
    LoginThrottledError,
    MixedScriptNameError,
    NameTakenError,
    WeakTokenError,
)
from backend.served_app import create_app  # noqa: E402
from tests.support.served import serve_app  # noqa: E402

TOKEN = ControlDesk.generate_token()
ATTACKER, OPERATOR, NAMER = "127.0.0.1", "127.0.0.2", "127.0.0.3"  # the client addresses of the server tests
LIVE_AND_LOOK_ALIKE = [
    ("Carol", "Cаrol"),  # a Cyrillic а
    ("Carol", "Ｃａｒｏｌ"),  # fullwidth: NFKC makes it Carol
    ("Coco", "Сосо"),  # all Cyrillic: one script, and still Coco to the eye
    ("Paul", "PauI"),  # a capital I for the l
    ("Olga", "0lga"),  # a zero for the O
]


class Clock:
    def __init__(self) -> None:
        self.now_s = 1000.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def clock() -> Clock:
    return Clock()


def desk_on(clock: Clock, **limits) -> ControlDesk:
    return ControlDesk(TOKEN, clock=clock, **limits)


# -- guessing the token ------------------------------------------------------------------------


def test_ten_wrong_tokens_within_the_window_hold_every_login_from_that_client_until_the_window_allows(clock):
    desk = desk_on(clock, login_failures_allowed=10, login_failure_window_s=60.0)
    for _ in range(10):
        clock.now_s += 1.0
        with pytest.raises(AuthError):
            desk.login("guess", "mallory", client="10.0.0.66")
    with pytest.raises(LoginThrottledError) as held:
        desk.login(TOKEN, "mallory", client="10.0.0.66")  # even the right token: it is not tried
    assert held.value.retry_after_s == pytest.approx(51.0)  # the first failure leaves the window then
    assert desk.login(TOKEN, "operator", client="10.0.0.7").name == "operator"  # from elsewhere: not held
    clock.now_s += 50.0
    with pytest.raises(LoginThrottledError):
        desk.login(TOKEN, "mallory", client="10.0.0.66")
    clock.now_s += 1.5
    assert desk.login(TOKEN, "mallory", client="10.0.0.66").name == "mallory"


def test_refused_attempts_do_not_prolong_the_wait_and_the_right_token_forgets_earlier_mistakes(clock):
    desk = desk_on(clock, login_failures_allowed=3, login_failure_window_s=10.0)
    for _ in range(3):
        with pytest.raises(AuthError):
            desk.login("guess", "x", client="a")
    for _ in range(100):
        with pytest.raises(LoginThrottledError):
            desk.login("guess", "x", client="a")
    clock.now_s += 10.5
    for _ in range(2):
        with pytest.raises(AuthError):
            desk.login("typo", "ana", client="a")
    desk.login(TOKEN, "ana", client="a")
    for _ in range(2):  # the count started again at the right token
        with pytest.raises(AuthError):
            desk.login("typo", "ana", client="a")
    assert desk.login(TOKEN, "bea", client="a").name == "bea"


def test_the_throttle_tracks_a_bounded_number_of_clients_the_longest_quiet_forgotten_first(clock):
    throttle = LoginThrottle(failures_allowed=1, window_s=60.0, max_clients=3, clock=clock)
    for client in ("first", "second", "third", "fourth"):
        clock.now_s += 1.0
        throttle.failed(client)
    assert throttle.tracked() == 3
    throttle.check("first")  # forgotten: heard again
    for client in ("second", "third", "fourth"):
        with pytest.raises(LoginThrottledError):
            throttle.check(client)
    clock.now_s += 61.0
    throttle.check("fourth")
    assert throttle.tracked() == 0  # out of the window: forgotten as met


def test_a_login_names_its_client_and_the_default_is_one_shared_local_client(clock):
    desk = desk_on(clock, login_failures_allowed=1)
    with pytest.raises(AuthError):
        desk.login("guess", "x")
    with pytest.raises(LoginThrottledError):
        desk.login(TOKEN, "x", client="local")
    assert desk.login(TOKEN, "x", replacing=None, client="bus client 7").name == "x"


# -- a token set by hand ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "weak", ["1", "test-token", "bench-token", "hunter2hunter2", "a" * 200, "abcdefgh" * 8, "Tr0ub4dor&3"]
)
def test_a_weak_token_from_the_environment_or_the_settings_is_refused_with_its_strength(weak, monkeypatch):
    monkeypatch.setenv(TOKEN_ENV, weak)
    with pytest.raises(WeakTokenError, match=r"\$PEPPER_GRASP_TOKEN .*bits.*token_urlsafe\(18\)"):
        resolve_token(Settings())
    monkeypatch.delenv(TOKEN_ENV)
    settings = Settings.model_validate({"app": {"token": weak}})
    with pytest.raises(WeakTokenError, match=r"\[app\] token"):
        resolve_token(settings)


def test_generated_and_strong_hand_made_tokens_pass(monkeypatch):
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    for _ in range(200):
        assert token_bits(ControlDesk.generate_token()) >= MIN_TOKEN_BITS
    token, generated = resolve_token(Settings())
    assert generated and token_bits(token) >= 130
    strong = secrets.token_urlsafe(18)
    assert resolve_token(Settings.model_validate({"app": {"token": strong}})) == (strong, False)
    monkeypatch.setenv(TOKEN_ENV, "correct-Horse-battery-staple-42")
    assert resolve_token(Settings()) == ("correct-Horse-battery-staple-42", False)


def serve_command(folder, **env: str) -> subprocess.CompletedProcess:
    """`pepper-grasp serve` run in `folder` (its ./pepper-grasp.toml, if any, is the settings file)."""
    environment = {k: v for k, v in os.environ.items() if k not in (TOKEN_ENV, "PEPPER_GRASP_CONFIG")}
    environment.update(env, PEPPER_GRASP_CACHE=str(folder / "cache"))
    command = [sys.executable, "-m", "backend.cli", "serve", "--robot", "sim", "--port", "0"]
    return subprocess.run(command, cwd=folder, env=environment, capture_output=True, text=True, timeout=60)


def test_serve_with_a_weak_token_exits_with_status_2_and_the_reason_before_opening_the_robot(tmp_path):
    started = time.monotonic()
    done = serve_command(tmp_path, **{TOKEN_ENV: "1"})
    assert done.returncode == 2, done.stderr
    assert "about 3 bits, at least 80 needed" in done.stderr
    assert 'python -c "import secrets; print(secrets.token_urlsafe(18))"' in done.stderr
    assert "serving" not in done.stdout and time.monotonic() - started < 30.0


def test_serve_with_a_weak_token_in_the_settings_file_exits_with_status_2(tmp_path):
    (tmp_path / "pepper-grasp.toml").write_text('[app]\ntoken = "robot-pc-1"\n')
    done = serve_command(tmp_path)
    assert done.returncode == 2, done.stderr
    assert "[app] token is too easy to guess" in done.stderr


# -- names ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("live", "look_alike"), [*LIVE_AND_LOOK_ALIKE, ("rn", "m")])
def test_a_look_alike_of_a_live_name_is_taken(clock, live, look_alike):
    desk = desk_on(clock)
    desk.login(TOKEN, live)
    assert name_skeleton(live) == name_skeleton(look_alike)
    with pytest.raises(NameTakenError, match=live):
        desk.login(TOKEN, look_alike)


@pytest.mark.parametrize("name", ["Cаrol", "Ivan Иван", "Αlice", "Petrа 7"])
def test_a_name_that_mixes_scripts_is_refused(clock, name):
    assert mixed_scripts(name)
    with pytest.raises(MixedScriptNameError, match="mixes scripts"):
        desk_on(clock).login(TOKEN, name)


@pytest.mark.parametrize("name", ["Иван", "Ελένη", "山田 はなこ", "김철수", "José Müller", "ana_2.b@c-d", "Сосо"])
def test_names_in_one_script_or_a_customary_mix_are_welcome(clock, name):
    assert desk_on(clock).login(TOKEN, name).name == name


def test_the_log_and_the_takeover_record_use_the_normalised_name(clock, caplog):
    desk = desk_on(clock)
    ana = desk.login(TOKEN, "Ａｎａ")  # fullwidth
    bea = desk.login(TOKEN, "  Ｂｅａ   Ｌｕｚ ")
    assert (ana.name, bea.name) == ("Ana", "Bea Luz")
    desk.take(ana.session_token)
    with caplog.at_level(logging.WARNING, logger="backend.app.logins.control"):
        desk.take(bea.session_token, takeover=True)
    assert "Bea Luz took control over from Ana" in caplog.text
    assert desk.log[-1]["action"] == "taken over"
    assert (desk.log[-1]["operator"], desk.log[-1]["previous"]) == ("Bea Luz", "Ana")


def test_a_look_alike_may_take_the_name_of_a_login_that_went_quiet(clock):
    desk = desk_on(clock, idle_release_s=60.0)
    quiet = desk.login(TOKEN, "Carol")
    clock.now_s += 61.0
    again = desk.login(TOKEN, "CAROL")
    assert desk.peek(quiet.session_token) is None and desk.peek(again.session_token).name == "CAROL"


# -- bounded, cheap logins -----------------------------------------------------------------------


def test_at_the_cap_the_login_unused_longest_ends_but_never_the_controllers(clock):
    desk = desk_on(clock, max_logins=3)
    controller = desk.login(TOKEN, "controller")
    desk.take(controller.session_token)
    clock.now_s += 1.0
    older, newer = desk.login(TOKEN, "older"), desk.login(TOKEN, "newer")
    clock.now_s += 1.0
    desk.who(older.session_token)  # now used more recently than `newer`
    latest = desk.login(TOKEN, "latest")
    assert desk.peek(newer.session_token) is None
    assert [desk.peek(o.session_token) is not None for o in (controller, older, latest)] == [True, True, True]
    assert desk.controller().name == "controller"
    desk.login(TOKEN, "newer")  # its name was given up with its login


def test_logins_unused_too_long_end_while_a_used_one_stays(clock):
    desk = desk_on(clock, login_idle_timeout_s=60.0)
    logins = [desk.login(TOKEN, f"operator {i}") for i in range(50)]
    clock.now_s += 30.0
    kept = desk.who(logins[10].session_token)
    clock.now_s += 31.0
    assert desk.who(kept.session_token) is kept
    assert [o for o in logins if desk.peek(o.session_token) is not None] == [kept]


def test_who_costs_the_same_with_8000_logins_as_with_one():
    def per_call_s(desk: ControlDesk, session_token: str, calls: int = 2000, repeats: int = 7) -> float:
        best = float("inf")
        for _ in range(repeats):
            started = time.perf_counter()
            for _ in range(calls):
                desk.who(session_token)
            best = min(best, (time.perf_counter() - started) / calls)
        return best

    alone = ControlDesk(TOKEN)
    one = alone.login(TOKEN, "alone").session_token
    crowded = ControlDesk(TOKEN, max_logins=10_000)
    sessions = [crowded.login(TOKEN, f"operator {i}").session_token for i in range(8000)]
    assert crowded.who(sessions[0]).name == "operator 0"  # all still live: none was dropped
    alone_s, crowded_s = per_call_s(alone, one), per_call_s(crowded, sessions[4000])
    # A scan of every login would cost thousands of times one lookup; noise on a shared host stays far below 5x.
    assert crowded_s < 5 * alone_s, f"who(): {crowded_s * 1e6:.1f} us with 8000 logins, {alone_s * 1e6:.1f} us with 1"


# -- through the real server ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def base() -> str:
    settings = Settings()
    settings = settings.model_copy(
        update={"app": settings.app.model_copy(update={"bus_enabled": False, "viewer_enabled": False})}
    )
    with serve_app(create_app(settings, token=TOKEN)) as url:
        yield url


def client_at(address: str) -> httpx.Client:
    """A client whose connections come from `address` (any of 127.0.0.0/8 is this machine)."""
    return httpx.Client(transport=httpx.HTTPTransport(local_address=address), timeout=10.0)


def log_in(client: httpx.Client, base: str, name: str, token: str = TOKEN) -> httpx.Response:
    return client.post(f"{base}/api/login", json={"token": token, "name": name})


def test_eleven_wrong_tokens_from_one_address_get_429_while_another_address_logs_in(base):
    with client_at(ATTACKER) as attacker, client_at(OPERATOR) as operator:
        statuses = [log_in(attacker, base, "mallory", token=f"guess-{i}").status_code for i in range(11)]
        assert statuses == [401] * 10 + [429]
        held = log_in(attacker, base, "mallory")  # the right token: held all the same
        assert held.status_code == 429
        assert held.headers["Retry-After"].isdigit() and 1 <= int(held.headers["Retry-After"]) <= 60
        assert "try again in" in held.json()["detail"]
        reply = log_in(operator, base, "operator")
        assert reply.status_code == 200, reply.text
        operator.post(f"{base}/api/logout", headers={"Authorization": f"Bearer {reply.json()['session_token']}"})


@pytest.mark.parametrize(("live", "look_alike"), LIVE_AND_LOOK_ALIKE)
def test_a_look_alike_beside_a_live_login_gets_409(base, live, look_alike):
    with client_at(NAMER) as client:
        first = log_in(client, base, live)
        assert first.status_code == 200, first.text
        client.cookies.clear()  # another browser: not the live login's own, which may log in again
        try:
            reply = log_in(client, base, look_alike)
            assert reply.status_code == 409, reply.text
            assert live in reply.json()["detail"]
        finally:
            client.post(f"{base}/api/logout", headers={"Authorization": f"Bearer {first.json()['session_token']}"})


def test_a_mixed_script_name_gets_422(base):
    with client_at(NAMER) as client:
        reply = log_in(client, base, "Ivan Иван")
        assert reply.status_code == 422
        assert "mixes scripts" in reply.json()["detail"]
