"""The base of every config model: unknown keys are errors (a typo must not silently fall back to a default)."""
from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid")
