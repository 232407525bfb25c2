"""Which protocol keys a config changes against a track (docs/protocol.md, "Method and protocol keys").

A track is a protocol every ranked run on it shares: a preset (`paper`, `quick`), possibly with overrides of
its protocol keys. A config is compared with the track's own config for the same method (the track's preset
with the config's method keys laid over it, so a preset's per-type keys such as quick's MLP width apply
alike, then the track's overrides); every protocol key whose value differs is a change, and a run with
changes is unofficial: stored and shown, never ranked.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel

from engine import presets
from engine.config import ExperimentConfig, load_config
from engine.errors import ConfigError
from engine.roles import DEFAULT_ROLE, ROLE_KEY, Role


def key_roles(config: BaseModel, inherited: Role = DEFAULT_ROLE, prefix: str = "") -> dict[str, Role]:
    """The role of every leaf key of a validated config (dotted path -> role): a key's own declaration, else
    its parent's."""
    roles: dict[str, Role] = {}
    for name, info in type(config).model_fields.items():
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        role: Role = extra.get(ROLE_KEY, inherited)  # type: ignore[assignment]
        value = getattr(config, name)
        dotted = f"{prefix}{name}"
        if isinstance(value, BaseModel):
            roles.update(key_roles(value, role, f"{dotted}."))
        else:
            roles[dotted] = role
    return roles


def _leaves(data: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(data, dict):
        return {prefix.rstrip("."): data}
    out: dict[str, Any] = {}
    for key, value in data.items():
        out.update(_leaves(value, f"{prefix}{key}."))
    return out


def method_layer(config: ExperimentConfig) -> dict[str, Any]:
    """The config's method keys as a partial config (what the track's reference is built with)."""
    roles = key_roles(config)
    dumped = config.model_dump(mode="json")
    layer: dict[str, Any] = {}
    for name in type(config).model_fields:
        if all(role == "method" for key, role in roles.items() if key == name or key.startswith(f"{name}.")):
            layer[name] = dumped[name]
    return layer


def track_reference(config: ExperimentConfig, preset: str, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """The config a run of the same method has on the track of `preset` and `overrides` (ConfigError for a
    preset that does not exist)."""
    if preset not in presets.names():
        raise ConfigError(f"unknown track {preset!r}; tracks are presets: {', '.join(presets.names())}", source="track")
    return load_config(preset=preset, layers=[method_layer(config)], overrides=overrides)


def protocol_changes(config: ExperimentConfig, preset: str, overrides: Sequence[str] = ()) -> list[str]:
    """The protocol keys (dotted, sorted) whose value differs from the track's (its preset and overrides);
    empty for an official run."""
    reference = track_reference(config, preset, overrides)
    roles = key_roles(config)
    mine, theirs = _leaves(config.model_dump(mode="json")), _leaves(reference.model_dump(mode="json"))
    return sorted(
        k
        for k in mine.keys() | theirs.keys()
        if roles.get(k, DEFAULT_ROLE) == "protocol" and mine.get(k) != theirs.get(k)
    )
