"""Submitted engine configs: resolved and validated by the engine's own loader, errors as 422 field paths."""
from __future__ import annotations

import hashlib
import json
from typing import Any


class ConfigInvalid(Exception):
    """A submitted config does not validate; `details` are FastAPI-style error entries with dotted fields."""

    def __init__(self, details: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(f"{d['field']}: {d['msg']}" for d in details))
        self.details = details


def _details(error) -> list[dict[str, Any]]:
    """engine ConfigError -> FastAPI-style entries: one per offending key, under `config.`, or the input it is about."""
    entries = []
    for path, message in error.issues:
        field = f"config.{path}" if path else error.source
        entries.append({"loc": ["body", *field.split(".")], "field": field, "msg": message, "type": "config"})
    return entries


def resolve_config(preset: str | None, config: dict[str, Any] | None, overrides: list[str]) -> dict[str, Any]:
    """The complete engine config (defaults filled) of a preset or a config dict, with overrides applied."""
    from engine.config import load_config
    from engine.errors import ConfigError

    try:
        resolved = load_config(preset=preset, layers=[] if config is None else [config], overrides=overrides)
    except ConfigError as exc:
        raise ConfigInvalid(_details(exc)) from None
    return resolved.model_dump(mode="json")


def config_digest(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
