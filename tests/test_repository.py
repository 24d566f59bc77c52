"""The repository keeps its promises: two set-up commands, CI runs the README's test command."""

from __future__ import annotations

import re


def _setup_commands(readme: str) -> list[str]:
    section = readme.split("## Set-up: two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.+?)\n```", section)


def test_the_readme_gives_exactly_two_setup_commands(repo_root):
    run, test = _setup_commands((repo_root / "README.md").read_text())
    assert run.startswith("pip install -e .") and "pepper-grasp" in run
    assert "[test" in test and "pytest" in test


def test_ci_runs_the_readmes_test_command(repo_root):
    _, test = _setup_commands((repo_root / "README.md").read_text())
    ci = (repo_root / ".ci" / "run").read_text()
    assert test in ci.splitlines()


def test_the_design_cards_top_level_folders_exist(repo_root):
    for folder in ("backend", "web", "robot_adapters", "models", "urdf", "tests"):
        assert (repo_root / folder).is_dir(), folder
