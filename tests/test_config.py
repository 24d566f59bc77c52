"""Settings: defaults, a TOML file, the environment variable, and typos refused."""

from __future__ import annotations

import pydantic
import pytest

from backend.config import CONFIG_ENV, Settings, load_settings


def test_defaults_need_no_file(tmp_path, monkeypatch):
    monkeypatch.delenv(CONFIG_ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    assert load_settings() == Settings()
    assert Settings().ik.position_tolerance_m == 1e-3


def test_a_toml_file_overrides_what_it_names(tmp_path):
    path = tmp_path / "pepper-grasp.toml"
    path.write_text("[ik]\nmax_iterations = 7\n[camera]\nwidth_px = 640\nheight_px = 480\n")
    settings = load_settings(path)
    assert settings.ik.max_iterations == 7
    assert settings.camera.width_px == 640
    assert settings.ik.regularization_weight == Settings().ik.regularization_weight


def test_the_environment_variable_names_the_file(tmp_path, monkeypatch):
    path = tmp_path / "robot.toml"
    path.write_text("[ik]\nposition_tolerance_m = 0.002\n")
    monkeypatch.setenv(CONFIG_ENV, str(path))
    assert load_settings().ik.position_tolerance_m == 0.002


@pytest.mark.parametrize(
    "text",
    [
        "[ik]\nmax_iteration = 7\n",
        "[ik]\nmax_iterations = 0\n",
        "[nope]\nx = 1\n",
        # TOML has nan and inf literals: they are refused as the API refuses them.
        "[grasp]\nphase_timeout_s = nan\n",
        "[grasp]\nsession_timeout_s = inf\n",
        "[grasp]\nphase_timeout_s = 1e308\n",
        "[grasp]\nhead_scan_yaws_rad = [0.0, -inf]\n",
        "[app]\njog_deadman_s = -inf\n",
        "[app]\nallowed_hosts = ['evil.example/path']\n",
    ],
)
def test_typos_and_impossible_values_are_refused(tmp_path, text):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(pydantic.ValidationError):
        load_settings(path)
