"""What the settings API shows and lets change, tried against the real server (uvicorn on loopback):

- no reply carries a token or a password: the settings model marks its secrets, and every field whose
  name says secret is marked;
- every path, budget, host, port and what the app opens at start is start-only: PATCH gives 422 and
  changes nothing;
- an error reply stays small whatever the body was (16 KB at most).
"""

from __future__ import annotations

import json
import re

import httpx
import pytest

pytest.importorskip("fastapi")

from pydantic import BaseModel  # noqa: E402

from backend.benchmarks.serve_bench import TOKEN  # noqa: E402
from backend.config import AppSettings, GraspSettings, PerceptionSettings, Settings, marked_fields  # noqa: E402
from backend.served_app import create_app  # noqa: E402
from tests.support.served import serve_app  # noqa: E402

SECRET_NAME = re.compile(r"token|password|passwd|secret|passphrase|credential|api_key", re.IGNORECASE)
# Names of fields that reach files, disks or sockets, or what the app opens at start.
START_ONLY_NAME = re.compile(
    r"(_path|_dir|_file|^host|_host|_hosts|^port|_port|_mb|budget|listen|(^|_)connect$|_enabled$|^bus_|lease)",
    re.IGNORECASE,
)
ROUTER_PASSWORD = "router-password-0123456789"
PATCHABLE = {"app": AppSettings, "grasp": GraspSettings, "perception": PerceptionSettings}
MAX_ERROR_REPLY_BYTES = 16 * 1024


def sections(model: type[BaseModel], where: str = ""):
    """(dotted name, section class) for every settings model reachable from `model`, itself included."""
    yield where or model.__name__, model
    for name, info in model.model_fields.items():
        kind = info.annotation
        if isinstance(kind, type) and issubclass(kind, BaseModel):
            yield from sections(kind, f"{where}.{name}" if where else name)


def unmarked(name_pattern: re.Pattern, mark: str) -> list[str]:
    """Every settings field (at any depth) whose name matches the pattern but that lacks the mark."""
    return [
        f"{where}.{name}"
        for where, section in sections(Settings)
        for name in section.model_fields
        if name_pattern.search(name) and name not in marked_fields(section, mark)
    ]


def test_every_field_named_like_a_secret_is_marked_secret():
    assert not unmarked(SECRET_NAME, "secret"), "secret-like settings that replies would show"


def test_every_path_budget_host_and_port_field_is_start_only():
    assert not unmarked(START_ONLY_NAME, "start_only"), "settings that reach files or sockets but may change"
    for where, section in sections(Settings):  # a secret is never changed through the API either
        assert marked_fields(section, "secret") <= marked_fields(section, "start_only"), where


@pytest.fixture(scope="module")
def served():
    settings = Settings()
    settings = settings.model_copy(
        update={
            "sim": settings.sim.model_copy(update={"realtime_factor": 3.0}),
            "app": settings.app.model_copy(
                update={
                    "viewer_enabled": False,
                    "bus_router_password": ROUTER_PASSWORD,
                }
            ),
        }
    )
    app = create_app(settings, token=TOKEN)
    with serve_app(app) as base:
        reply = httpx.post(base + "/api/login", json={"token": TOKEN, "name": "ada"})
        reply.raise_for_status()
        bearer = {"Authorization": f"Bearer {reply.json()['session_token']}"}
        assert httpx.post(base + "/api/control", json={}, headers=bearer).status_code == 200
        yield base, bearer, app


def assert_no_secret(text: str) -> None:
    for secret in (TOKEN, ROUTER_PASSWORD):
        assert secret not in text


def test_config_read_and_patch_reply_carry_no_secret(served):
    base, bearer, _app = served
    read = httpx.get(base + "/api/config", headers=bearer)
    assert read.status_code == 200
    assert_no_secret(read.text)
    assert read.json()["app"]["bus_router_password"] == "********"
    patched = httpx.patch(base + "/api/config", json={"section": "app", "values": {"jpeg_quality": 70}}, headers=bearer)
    assert patched.status_code == 200, patched.text
    assert patched.json()["app"]["jpeg_quality"] == 70
    assert_no_secret(patched.text)
    refused = httpx.patch(
        base + "/api/config", json={"section": "app", "values": {"bus_router_password": "x" * 20}}, headers=bearer
    )
    assert refused.status_code == 422
    assert_no_secret(refused.text)


def test_extras_and_health_carry_no_secret(served):
    base, bearer, _app = served
    for path in ("/api/extras", "/api/health", "/api/state", "/api/plan"):
        reply = httpx.get(base + path, headers=bearer)
        assert reply.status_code == 200, path
        assert_no_secret(reply.text)


@pytest.mark.parametrize("section", [s for s in sorted(PATCHABLE) if marked_fields(PATCHABLE[s], "start_only")])
def test_patching_any_start_only_field_is_refused_and_changes_nothing(served, section):
    base, bearer, app = served
    fixed = sorted(marked_fields(PATCHABLE[section], "start_only"))
    before = getattr(app.state.runtime.settings, section)
    for name in fixed:
        value = getattr(before, name)
        # A value the request schema takes, of the field's own type (a path, a port, a budget ...).
        if isinstance(value, bool):
            sent = not value
        elif isinstance(value, int | float):
            sent = value + 1
        elif isinstance(value, str):
            sent = "/etc/shadow" if not name.endswith("host") else "0.0.0.0"
        else:
            sent = [1.0]
        reply = httpx.patch(base + "/api/config", json={"section": section, "values": {name: sent}}, headers=bearer)
        assert reply.status_code == 422, (name, reply.text)
        if not isinstance(value, tuple | list):
            assert "set at start" in reply.json()["detail"], name
    assert getattr(app.state.runtime.settings, section) == before


def test_a_huge_body_of_bad_keys_gets_a_small_error(served):
    base, bearer, _app = served
    values = {f"key_{i:06d}_{'x' * 20}": [1.0, "a"] for i in range(20_000)}
    body = json.dumps({"section": "grasp", "values": values})
    assert len(body) > 600_000
    reply = httpx.patch(
        base + "/api/config", content=body, headers={**bearer, "Content-Type": "application/json"}, timeout=30.0
    )
    assert reply.status_code == 422
    assert len(reply.content) <= MAX_ERROR_REPLY_BYTES
    assert "more" in reply.json()["detail"]


def test_a_long_path_gets_a_small_error(served):
    base, bearer, _app = served
    reply = httpx.get(base + "/api/sessions/" + "a" * 30_000, headers=bearer)
    assert reply.status_code == 404
    assert len(reply.content) <= MAX_ERROR_REPLY_BYTES
