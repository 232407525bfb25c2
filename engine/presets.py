"""Named configs: the paper's protocol, a reduced CPU protocol, and the leaderboard grid.

A preset is a partial config (a plain dict) applied over the ExperimentConfig defaults; `load_config`
then applies a file and `--set` overrides on top. Every difference of `quick` from `paper` is listed
with its reason in docs/protocol.md.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

from engine.config import ConfigError, ExperimentConfig, merge_layers, validate_config

# The supplementary's protocol (engine-spec 13.1 / the paper's implementation details). The defaults of
# ExperimentConfig already are these values; they are spelled out so the preset documents itself.
PAPER: dict = {
    "field": {"type": "dense", "structure": "coupled_base", "feature_dim": 2, "levels": 2,
              "coarse_cell_m": 0.24, "fine_cell_m": 0.02, "decoder_hidden": 32},
    "renderer": {"type": "sdf_direct"},
    "sampling": {"free_samples": 48, "surface_samples": 12, "surface_band": 1.5, "free_range": 1.2, "jitter": True},
    "truncation_m": 0.1,
    "loss": {"rgb": 5.0, "depth": 1.0, "fs": 10.0, "center": 50.0, "tail": 200.0},
    "tracking": {"enabled": True, "iters": 20, "pixels": 1024, "edge_px": 20, "lr_rot": 1e-3, "lr_trans": 1e-3},
    "mapping": {"first_iters": 500, "first_pixels": 2048, "iters": 20, "pixels": 2048, "min_current_pixels": 100,
                "every": 5, "keyframe_fraction": 0.05, "pose_step_every": 5, "lr_rot": 1e-3, "lr_trans": 1e-3},
    "mesh_voxel_m": 0.02,
    "seed": 919,
}  # fmt: skip

# A reduced protocol for a 60-frame 160x120 synthetic sequence on a laptop CPU in a few minutes.
# Iteration counts, the mapping rays, the tracking border, the mapping interval, the current frame's share
# of the mapping rays, samples per ray, the fine cell, the mesh voxel and the held-out frames differ from
# PAPER (docs/protocol.md gives each reason); tracking draws the paper's 1024 rays.
QUICK: dict = {
    "field": {"type": "dense", "fine_cell_m": 0.06},
    "sampling": {"free_samples": 24, "surface_samples": 8},
    "tracking": {"iters": 16, "edge_px": 8},
    "mapping": {"first_iters": 150, "first_pixels": 1024, "every": 2, "iters": 16, "pixels": 1024,
                "min_current_pixels": 512},
    "mesh_voxel_m": 0.04,
    "heldout_frames": 3,
}  # fmt: skip
# Field keys of `quick` for the types whose keys differ from the dense grid's (the preset's own field is
# one type, so they cannot sit in QUICK).
# - The pure MLP's trunk at the paper's 4 x 256 costs about 9x a grid per point (bench/engine_speed.py);
#   4 x 128 does a quarter of the multiply-adds.
# - The MLP's Fourier bandwidth is lowered with quick's resolution, as the grids' fine cell is coarsened
#   (2 -> 6 cm): at the paper's scale 25 the MLP loses track on the synthetic lab loop (ATE 27 cm); at 10,
#   with QUICK's 1024 tracking rays and 16 mapping steps, it ends at 1.8-2.7 cm over five seeds (2.7 on the
#   board's; 2.7-10.8 with the earlier 512 rays and 8 steps), the grids at 1.1-2.6 on seeds
#   919 and 3 (docs/benchmarks.md).
# - The hash table shrinks with the fine cell: quick's 6 cm cells hold 27x fewer vertices than the paper's
#   2 cm, so a 2^19 table would index a room densely and "Sparse" would be a dense grid; 2^14 keeps the
#   paper's ratio of table rows to fine-level vertices (2^19 / 27 = 2^14.2), so the fine level is hashed.
QUICK_FIELD_TYPES: dict[str, dict] = {
    "mlp": {"width": 128, "fourier_scale": 10.0},
    "hash": {"log2_table_size": 14},
    "hash+tri": {"log2_table_size": 14},
}

_PRESETS = {"paper": PAPER, "quick": QUICK}
_PRESET_FIELD_TYPES = {"quick": QUICK_FIELD_TYPES}


def names() -> list[str]:
    """The preset names, for help texts and error messages."""
    return sorted(_PRESETS)


def get(name: str) -> dict:
    """A copy of the named preset's partial config; ConfigError for an unknown name."""
    if name not in _PRESETS:
        raise ConfigError(f"unknown preset '{name}'; choose one of: {', '.join(names())}")
    return copy.deepcopy(_PRESETS[name])


def resolve(name: str | None, *layers: dict) -> dict:
    """The preset (or nothing) with `layers` applied in order, plus the preset's keys for the field type
    the result selects (beneath the layers, so a layer's own value wins)."""
    base = get(name) if name else {}
    merged = merge_layers(base, *layers)
    field_type = merged.get("field", {}).get("type")
    typed = _PRESET_FIELD_TYPES.get(name, {}).get(field_type) if name else None
    if typed is None:
        return merged
    return merge_layers(base, {"field": {"type": field_type, **typed}}, *layers)


def preset_config(name: str) -> ExperimentConfig:
    """The validated ExperimentConfig of a preset."""
    return validate_config(get(name))


# F as the paper's initialisation study (its Table 2) picks its structure, and the leaderboard's labels.
LEADERBOARD_FIELDS: list[tuple[str, dict]] = [
    ("MLP", {"type": "mlp", "structure": "coupled"}),
    ("Dense", {"type": "dense", "structure": "coupled_base"}),
    ("Sparse", {"type": "hash", "structure": "decoupled"}),
    ("Tri.", {"type": "triplane", "structure": "decoupled"}),
    ("Fact.", {"type": "factorisation", "structure": "decoupled"}),
]
# The paper's new designs (section 4.2), ranked on the same boards: the hybrid encodings and the explicit one.
HYBRID_FIELDS: list[tuple[str, dict]] = [
    ("Dense+Tri", {"type": "dense+tri"}),
    ("Hash+Tri", {"type": "hash+tri"}),
    ("Explicit", {"type": "explicit"}),
]
# Board label of every field type, in the order of the paper's tables.
FIELD_LABELS: dict[str, str] = {f["type"]: label for label, f in [*LEADERBOARD_FIELDS, *HYBRID_FIELDS]}
LEADERBOARD_RENDERERS: list[tuple[str, dict]] = [
    ("SDF(direct)", {"type": "sdf_direct"}),
    ("SDF(density)", {"type": "sdf_density"}),
    ("SDF(surface)", {"type": "sdf_surface"}),
]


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
        GridEntry(f_label, g_label, validate_config(resolve(preset, {"field": field, "renderer": renderer}, *layers)))
        for g_label, renderer in LEADERBOARD_RENDERERS
        if renderers is None or g_label in renderers
        for f_label, field in LEADERBOARD_FIELDS
        if fields is None or f_label in fields
    ]


def _check_labels(kind: str, given: list[str] | None, known: list[str]) -> None:
    unknown = [label for label in given or [] if label not in known]
    if unknown:
        raise ConfigError(f"unknown {kind} label(s) {', '.join(unknown)}; choose from: {' '.join(known)}")
