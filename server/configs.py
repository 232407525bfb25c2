"""Submitted engine configs: resolved and validated by the engine's own loader, errors as 422 field paths."""
from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path
from typing import Any

import yaml


class ConfigInvalid(Exception):
    """A submitted config does not validate; `details` are FastAPI-style error entries with dotted fields."""

    def __init__(self, details: list[dict[str, Any]]) -> None:
        super().__init__("; ".join(f"{d['field']}: {d['msg']}" for d in details))
        self.details = details


def _details(message: str, source: str) -> list[dict[str, Any]]:
    """ConfigError text -> entries. The engine lists one '  dotted.path: message' line per bad key."""
    entries = []
    for line in message.splitlines():
        path, sep, msg = line.strip().partition(": ")
        if line.startswith("  ") and sep:
            field = f"config.{path}"
            entries.append({"loc": ["body", *field.split(".")], "field": field, "msg": msg, "type": "config"})
    if not entries:
        entries.append({"loc": ["body", source], "field": source, "msg": message, "type": "config"})
    return entries


def resolve_config(preset: str | None, config: dict[str, Any] | None, overrides: list[str]) -> dict[str, Any]:
    """The complete engine config (defaults filled) of a preset or a config dict, with overrides applied."""
    from engine.config import ConfigError, load_config

    try:
        if config is None:
            resolved = load_config(preset=preset, overrides=overrides)
        else:
            # load_config layers a file under the overrides; YAML keeps floats such as 1e-05 floats
            with tempfile.TemporaryDirectory() as tmp:
                path = Path(tmp) / "config.yaml"
                path.write_text(yaml.safe_dump(config))
                resolved = load_config(file=path, overrides=overrides)
    except ConfigError as exc:
        message = str(exc)
        source = "overrides" if message.startswith("override") else "preset" if preset is not None else "config"
        raise ConfigInvalid(_details(message, source)) from None
    return resolved.model_dump(mode="json")


def config_digest(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
