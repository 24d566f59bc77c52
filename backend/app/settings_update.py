"""PATCH /api/config: new values for one settings section, checked as the settings file would be."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from backend.app.schemas import ConfigUpdate
from backend.config import marked_fields, shown_settings
from backend.errors import InvalidRequestError
from backend.util.bounded_text import bounded_detail


def update_settings(runtime: Any, update: ConfigUpdate) -> dict[str, Any]:
    """The section's tunables changed in the runtime's settings; a start-only field, or a value the section's
    model refuses, is an InvalidRequestError (422) and changes nothing."""
    current = getattr(runtime.settings, update.section)
    fixed = sorted(marked_fields(type(current), "start_only") & set(update.values))
    if fixed:
        raise InvalidRequestError(f"{', '.join(fixed)}: set at start (the settings file), not through the API")
    try:
        updated = type(current).model_validate({**current.model_dump(), **update.values})
    except ValidationError as error:
        raise InvalidRequestError(
            bounded_detail([f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in error.errors()])
        ) from None
    runtime.settings = runtime.settings.model_copy(update={update.section: updated})
    return {update.section: shown_settings(updated)}
