"""Submitted engine configs: resolved and validated by the engine's own loader, errors as 422 field paths."""

from __future__ import annotations

import hashlib
import importlib
import json
import threading
from collections import OrderedDict
from collections.abc import Sequence
from functools import cache
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from engine.config import ExperimentConfig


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


def resolve_config(preset: str | None, config: dict[str, Any] | None, overrides: list[str]) -> ExperimentConfig:
    """The complete engine config (defaults filled) of a preset or a config dict, with overrides applied: the
    one validation of a submission's config. The checks after it and the stored copy take this model; the
    worker rebuilds it from the stored JSON without validating again (engine.config.trusted_config)."""
    from engine.config import load_config
    from engine.errors import ConfigError

    try:
        resolved = load_config(preset=preset, layers=[] if config is None else [config], overrides=overrides)
    except ConfigError as exc:
        raise ConfigInvalid(_details(exc)) from None
    refused = server_file_keys(resolved.model_dump(mode="json"))
    if refused:
        raise ConfigInvalid(refused)
    return resolved


# Keys that make the worker open a file by its path on the server. A submission may use only what it uploads
# (/external-runs) or the registered datasets, so these are refused: a path would let a caller probe the
# server's files through the run's error message.
SERVER_FILE_KEYS = {
    "poses.source": (
        "file",
        "poses.source 'file' reads a trajectory from the server's disk; a submission may "
        "use 'track' or 'gt' (submit another system's trajectory through /api/v1/external-runs)",
    ),
    "poses.path": (None, "a submission may not name a file on the server; remove poses.path"),
}


def server_file_keys(config: dict[str, Any]) -> list[dict[str, Any]]:
    """422 entries for every key of a resolved config that names a server file (empty when there is none)."""
    entries = []
    for dotted, (refused_value, message) in SERVER_FILE_KEYS.items():
        value: Any = config
        for part in dotted.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if value is not None and (refused_value is None or value == refused_value):
            field = f"config.{dotted}"
            entries.append({"loc": ["body", *field.split(".")], "field": field, "msg": message, "type": "config"})
    return entries


KEPT_BUDGETS = 256  # budget verdicts kept per process (each a short list)
_budgets: OrderedDict[tuple[str, str, float], list[tuple[str, str]]] = OrderedDict()
_budgets_lock = threading.Lock()


def _over_budget(experiment: ExperimentConfig, box: str, bound: Any, max_model_bytes: float) -> list[tuple[str, str]]:
    """engine.budget.over_budget, kept per resolved config, box and limit: the verdict depends on nothing else
    (the plugins a process has installed do not change while it runs), and a service sees the same configs
    again and again (a preset, a sweep's repeats), where one check sizes the model on the meta device."""
    from engine.budget import over_budget

    key = (experiment.model_dump_json(), box, max_model_bytes)
    with _budgets_lock:
        found = _budgets.get(key)
        if found is not None:
            _budgets.move_to_end(key)
            return found
    found = over_budget(experiment, bound, max_model_bytes)
    with _budgets_lock:
        _budgets[key] = found
        while len(_budgets) > KEPT_BUDGETS:
            _budgets.popitem(last=False)
    return found


@cache
def warm_up() -> None:
    """Once per process, in the background at the API's start: what its first submission would otherwise wait
    for (seconds, holding the interpreter): the engine modules the checks import, torch among them, and torch's
    own imports on its first use of the meta device."""
    from engine.budget import over_budget
    from engine.config import load_config

    for name in ("engine.data.bounds", "engine.data.synthetic.scene"):  # server.runs.sequence_bounds's
        importlib.import_module(name)
    over_budget(load_config("quick"), [[-1.0, 1.0]] * 3, 1e12)


def check_budget(experiment: ExperimentConfig, bounds: list[tuple[str, Any]], max_model_gb: float) -> None:
    """422 when the config would allocate more than NERFSLAM_MAX_MODEL_GB over a sequence's scene box.

    `bounds` are (sequence, [3, 2] box) pairs: the config's own `bound` or the sequences' published boxes
    (engine.data.bounds); a sequence without either is sized when it runs (its box comes from its depth).
    """
    checked: set[str] = set()
    for sequence, bound in bounds:
        box = json.dumps(bound)  # sequences sharing a box (a synthetic scenario's, the config's own) fit alike
        if box in checked:
            continue
        checked.add(box)
        issues = _over_budget(experiment, box, bound, max_model_gb * 1e9)
        if issues:
            raise ConfigInvalid(
                [
                    {
                        "loc": ["body", "config", *key.split(".")],
                        "field": f"config.{key}",
                        "msg": f"{message} (sequence {sequence}; NERFSLAM_MAX_MODEL_GB)",
                        "type": "budget",
                    }
                    for key, message in issues
                ]
            )


def track_changes(experiment: ExperimentConfig, preset: str, overrides: Sequence[str] = ()) -> list[str]:
    """The protocol keys a resolved config changes against its track, the protocol of `preset` with
    `overrides` (engine.protocol; server.scenarios.TrackSpec): empty for an official run."""
    from engine.protocol import protocol_changes

    return protocol_changes(experiment, preset, overrides)


def config_digest(config: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
