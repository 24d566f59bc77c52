"""Where the product keeps files it makes or fetches (never inside the repository)."""

from __future__ import annotations

import os
from pathlib import Path

CACHE_ENV = "PEPPER_GRASP_CACHE"


def cache_dir(*parts: str) -> Path:
    """$PEPPER_GRASP_CACHE or ~/.cache/pepper-grasp, with sub-folders created on demand."""
    root = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "pepper-grasp")
    path = root.joinpath(*parts)
    path.mkdir(parents=True, exist_ok=True)
    return path
