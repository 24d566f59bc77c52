"""The README's Python examples run as written: the whole-body IK, a simulated Pepper, and a state-bus client
against the app served for real. The NAOqi one needs a real robot's address and is only compiled."""

from __future__ import annotations

import contextlib
import io
import re

import pytest

from backend.pepper import REPO_ROOT

README = (REPO_ROOT / "README.md").read_text()
EXAMPLES = re.findall(r"```python\n(.*?)```", README, re.S)
README_TOKEN = "readme-Example-token-4q7Z9wK2"  # as strong as `serve` wants a token set by hand


def example(containing: str) -> str:
    found = [code for code in EXAMPLES if containing in code]
    assert len(found) == 1, f"one README example should contain {containing!r}"
    return found[0]


def run(code: str) -> tuple[dict, str]:
    namespace: dict = {"__name__": "readme_example"}
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), namespace)
    return namespace, out.getvalue()


def test_every_python_example_in_the_readme_compiles():
    assert len(EXAMPLES) >= 4
    for code in EXAMPLES:
        compile(code, "README.md", "exec")


def test_the_whole_body_ik_example_reaches_its_target():
    namespace, _ = run(example("Kinematics().solve"))
    result = namespace["result"]
    assert result.reached and result.residual_m < 1e-3


@pytest.mark.slow
def test_the_simulated_pepper_example_moves_and_sees():
    namespace, _ = run(example("SimSession.from_scenario"))
    frame = namespace["frame"]
    assert frame.camera == "top" and frame.image_rgb.shape == (240, 320, 3)


@pytest.mark.slow
def test_the_state_bus_client_example_hears_the_robot_and_jogs_it(monkeypatch):
    from backend.config import Settings
    from backend.served_app import create_app
    from tests.support.served import serve_app

    settings = Settings()
    settings = settings.model_copy(update={"app": settings.app.model_copy(update={"viewer_enabled": False})})
    app = create_app(settings, token=README_TOKEN)
    with serve_app(app) as base:
        monkeypatch.setenv("PEPPER_GRASP_URL", base)
        monkeypatch.setenv("PEPPER_GRASP_TOKEN", README_TOKEN)
        _, printed = run(example("zenoh.open"))
    assert "'ok': True" in printed and "vx_mps" in printed, printed[-500:]  # the jog's reply, printed
