"""Named configs: the paper's protocol, a reduced CPU protocol, and the leaderboard grid.

A preset is a partial config (a plain dict) applied over the ExperimentConfig defaults; this module is
data only, and `engine.config.load_config` applies a preset, a file and `--set` overrides on top. Every difference of `quick` from `paper` is listed
with its reason in docs/protocol.md.
"""

from __future__ import annotations

import copy
import re

from engine.errors import ConfigError, UserError
from engine.labels import FIELD_LABELS, RENDERER_LABELS

# The supplementary's protocol (its Implementation Details; the reference implementation's standard
# config where the paper is silent). The defaults of ExperimentConfig already are these values; they are
# spelled out so the preset documents itself.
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
# - The pure MLP's trunk at the paper's 4 x 256 costs several times a grid per point (docs/benchmarks.md,
#   "Engine speed"); 4 x 128 does a quarter of the multiply-adds.
# - The MLP's Fourier bandwidth is lowered with quick's resolution, as the grids' fine cell is coarsened
#   (2 -> 6 cm): at the paper's scale 25 the MLP loses track on the synthetic lab loop; at 10, with QUICK's
#   1024 tracking rays and 16 mapping steps, it tracks the loop on every seed tried (the runs are in
#   docs/benchmarks.md).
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
        raise ConfigError(f"unknown preset '{name}'; choose one of: {', '.join(names())}", source="preset")
    return copy.deepcopy(_PRESETS[name])


def field_type_keys(name: str, field_type: str | None) -> dict | None:
    """The preset's field keys for one field type (QUICK_FIELD_TYPES), or None where it has none."""
    return copy.deepcopy(_PRESET_FIELD_TYPES.get(name, {}).get(field_type or ""))


# F as the paper's initialisation study (its Table 2) picks its structure; labels from engine.labels.
LEADERBOARD_FIELDS: list[tuple[str, dict]] = [
    (FIELD_LABELS[field["type"]], field)
    for field in (
        {"type": "mlp", "structure": "coupled"},
        {"type": "dense", "structure": "coupled_base"},
        {"type": "hash", "structure": "decoupled"},
        {"type": "triplane", "structure": "decoupled"},
        {"type": "factorisation", "structure": "decoupled"},
    )
]
# The paper's new designs (section 4.2), ranked on the same boards: the hybrid encodings and the explicit one.
HYBRID_FIELDS: list[tuple[str, dict]] = [
    (FIELD_LABELS[field_type], {"type": field_type}) for field_type in ("dense+tri", "hash+tri", "explicit")
]
LEADERBOARD_RENDERERS: list[tuple[str, dict]] = [(label, {"type": kind}) for kind, label in RENDERER_LABELS.items()]

# `nerfslam study tradeoff` (engine.studies): the supplementary's hybrid configurations (levels x feature dims) plus the 2 x 2 leaderboard setting
TRADEOFF_VARIANTS = ("dense+tri:2x2", "dense+tri:2x8", "hash+tri:2x2", "hash+tri:2x8", "hash+tri:16x2")


def parse_variant(text: str) -> tuple[str, int, int]:
    """'hash+tri:16x2' -> ('hash+tri', 16 levels, 2 features per level)."""
    match = re.fullmatch(r"(dense\+tri|hash\+tri):(\d+)x(\d+)", text.strip())
    if match is None:
        raise UserError(
            f"--variant {text!r}: write TYPE:LEVELSxDIM with TYPE dense+tri or hash+tri, e.g. hash+tri:16x2"
        )
    return match.group(1), int(match.group(2)), int(match.group(3))
