"""The leaderboard grid: the F x G combinations of the paper's Tables 3 and 4 as validated configs."""

from __future__ import annotations

from dataclasses import dataclass

from engine.config import ExperimentConfig, resolve_preset, validate_config
from engine.errors import ConfigError
from engine.presets import LEADERBOARD_FIELDS, LEADERBOARD_RENDERERS


@dataclass(frozen=True)
class GridEntry:
    """One F x G combination of the leaderboard, on a given preset."""

    field: str  # label as in the paper's tables: MLP, Dense, Sparse, Tri., Fact.
    renderer: str  # SDF(direct), SDF(density), SDF(surface)
    config: ExperimentConfig


def leaderboard_grid(
    preset: str = "paper", *layers: dict, fields: list[str] | None = None, renderers: list[str] | None = None
) -> list[GridEntry]:
    """The 15 F x G combinations of the paper's Tables 3 and 4, G-major as the tables list them; `layers`
    (partial configs, e.g. from `--set` overrides) apply over each combination. `fields` / `renderers` keep
    only the combinations with those labels (None: all), and only those are validated, so a layer may set a
    key that the other field types lack (`field.fine_cell_m` for the grids alone)."""
    _check_labels("F", fields, [label for label, _ in LEADERBOARD_FIELDS])
    _check_labels("G", renderers, [label for label, _ in LEADERBOARD_RENDERERS])
    return [
        GridEntry(
            f_label, g_label, validate_config(resolve_preset(preset, {"field": field, "renderer": renderer}, *layers))
        )
        for g_label, renderer in LEADERBOARD_RENDERERS
        if renderers is None or g_label in renderers
        for f_label, field in LEADERBOARD_FIELDS
        if fields is None or f_label in fields
    ]


def _check_labels(kind: str, given: list[str] | None, known: list[str]) -> None:
    unknown = [label for label in given or [] if label not in known]
    if unknown:
        raise ConfigError(
            f"unknown {kind} label(s) {', '.join(unknown)}; choose from: {' '.join(known)}", source="preset"
        )
