"""The one base class every config section's pydantic model derives from.

Strict on purpose: unknown keys are typos (Klipper's rule), and a loaded config never
changes under a running daemon.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    """A config section: unknown keys rejected, values immutable after validation."""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)
