"""The base of every config model: unknown keys are errors (a typo must not silently fall back to a default),
and so are NaN and infinite numbers (a config must stay valid JSON, and no size or rate is infinite)."""

from pydantic import BaseModel, ConfigDict


class StrictModel(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
