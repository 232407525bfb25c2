"""What a config will allocate over a scene box, counted before anything runs (docs/rest.md "Limits and errors").

A service worker must not be handed a config whose field or mesh grid cannot fit: a 1e-9 m cell would ask
for more memory than exists. `estimate` counts the field's parameters exactly by building it on torch's
meta device (shapes, no storage), and the marching-cubes grid from `mesh_voxel_m` as engine.mesh.extract
samples it; `step_bytes` counts the tensors of one tracking or mapping step (its rays times their samples
times what the field's forward keeps per sample for the backward pass, also counted on the meta device);
`over_budget` names the key that drives each excess, the memory it implies and the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from engine.config import ExperimentConfig, ExplicitExperiment, ImplicitExperiment
from engine.plugins import PluginError

# Training holds each parameter with its gradient and Adam's two moments: four copies.
TRAINING_COPIES = 4
# extract_mesh holds the float32 SDF volume twice while it concatenates its slabs, plus the cube mask (1 byte)
MESH_BYTES_PER_POINT = 9


@dataclass(frozen=True)
class Estimate:
    parameters: int  # learnable values of the field (the explicit prior table at its full capacity)
    parameter_bytes: int
    buffer_bytes: int
    mesh_points: int  # marching-cubes samples (0 for the explicit system, which meshes per voxel)

    @property
    def training_bytes(self) -> int:
        """Parameters, gradients and Adam moments, plus the field's buffers."""
        return TRAINING_COPIES * self.parameter_bytes + self.buffer_bytes

    @property
    def mesh_bytes(self) -> int:
        return MESH_BYTES_PER_POINT * self.mesh_points


def _box(bound: np.ndarray | list[list[float]]) -> torch.Tensor:
    box = torch.as_tensor(np.asarray(bound, dtype=np.float64), device="cpu")
    if box.shape != (3, 2) or not torch.isfinite(box).all() or not (box[:, 1] > box[:, 0]).all():
        raise ValueError(f"bound must be a finite [3, 2] box with min < max per axis, got {box.tolist()}")
    return box


def mesh_points(bound: np.ndarray | list[list[float]], voxel_m: float) -> int:
    """Samples of engine.mesh.extract.extract_mesh: (round(L / voxel) + 1) per axis, at least 2."""
    extent = (_box(bound)[:, 1] - _box(bound)[:, 0]).numpy()
    points = 1
    for length in extent:
        cells = max(round(float(length) / voxel_m + 0.0005), 1)
        points *= cells + 1
    return points


def estimate(config: ExperimentConfig, bound: np.ndarray | list[list[float]]) -> Estimate:
    """Count what `config` allocates over `bound` ([3, 2] metres) without allocating it."""
    box = _box(bound)
    if isinstance(config, ExplicitExperiment):
        return _explicit(config, box)
    from engine.fields import build_field

    with torch.device("meta"):
        field = build_field(config.field, box)
    params = list(field.parameters())
    parameter_bytes = sum(p.numel() * p.element_size() for p in params)
    buffer_bytes = sum(b.numel() * b.element_size() for b in field.buffers())
    points = mesh_points(box.numpy(), config.mesh_voxel_m) if isinstance(config, ImplicitExperiment) else 0
    return Estimate(sum(p.numel() for p in params), parameter_bytes, buffer_bytes, points)


def _build_renderer_on_meta(config: ExperimentConfig) -> None:
    """Build G as the run will (on the meta device, so nothing is allocated): a builder that raises is a
    PluginError before the run is stored."""
    from engine.render import build_renderer

    with torch.device("meta"):
        build_renderer(config.renderer)


# Per sample, besides the field's saved tensors: the renderer's own (depth, SDF, colour, alpha, weight and their
# products: about 16 float32 values), and during the backward pass a gradient beside each saved tensor.
RENDER_BYTES_PER_SAMPLE = 64
BACKWARD_COPIES = 2
_PROBE_SAMPLES = 1024


def step_bytes(config: ExperimentConfig, bound: np.ndarray | list[list[float]]) -> dict[str, int]:
    """Bytes of one step's ray and sample tensors, per key that sets its rays (`tracking.pixels`,
    `mapping.pixels` with its `min_current_pixels`, `mapping.first_pixels`): rays x samples per ray x (what the
    field's forward saves for backward per sample, counted on the meta device, plus the renderer's) x 2. The
    explicit system's steps are sized by its sparse voxels, not by these keys: none for it."""
    if not isinstance(config, ImplicitExperiment):
        return {}
    from engine.fields import build_field

    box = _box(bound)
    saved = 0

    def pack(tensor: torch.Tensor) -> torch.Tensor:
        nonlocal saved
        saved += tensor.numel() * tensor.element_size()
        return tensor

    with torch.device("meta"):
        field = build_field(config.field, box).to("meta")
        points = torch.zeros(_PROBE_SAMPLES, 3, requires_grad=True)  # tracking differentiates the points too
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
            field(points)
    per_sample = BACKWARD_COPIES * (math.ceil(saved / _PROBE_SAMPLES) + RENDER_BYTES_PER_SAMPLE)
    samples = config.sampling.samples_per_ray
    rays = {
        "tracking.pixels": config.tracking.pixels,
        "mapping.pixels": config.mapping.pixels + config.mapping.min_current_pixels,
        "mapping.first_pixels": config.mapping.first_pixels,
    }
    return {key: n * samples * per_sample for key, n in rays.items()}


def _explicit(config: ExplicitExperiment, box: torch.Tensor) -> Estimate:
    """The explicit field (engine.fields.explicit.ExplicitField) part by part: its dense grid built on the meta
    device, the prior table at its capacity (a float32 parameter and two bool flags per vertex) and its two
    bias-free MLPs on [features, p_hat]."""
    from engine.fields.dense import DenseGrid

    cfg = config.field
    with torch.device("meta"):
        grid = DenseGrid((box[:, 1] - box[:, 0]).float(), [cfg.fine_cell_m], cfg.feature_dim)
    grid_values = sum(p.numel() for p in grid.parameters())
    inputs = cfg.feature_dim + 3
    mlp_values = (
        inputs * cfg.decoder_hidden + cfg.decoder_hidden * 1 + inputs * cfg.decoder_hidden + cfg.decoder_hidden * 3
    )
    values = grid_values + mlp_values + cfg.max_vertices
    return Estimate(values, 4 * values, 2 * cfg.max_vertices, 0)


# Past this many cells a table cannot be built at all (its size overflows torch's 64-bit shapes long before);
# such a key is reported from the cell count alone.
CELLS_UNCOUNTABLE = 2**40


def cell_keys(config: ExperimentConfig, bound: np.ndarray | list[list[float]]) -> dict[str, int]:
    """Cells of a dense 3D grid at each cell-size key of the field (`*_cell_m`, `voxel_m`) over `bound`: a
    lower bound on what the key allocates (a tri-plane needs fewer, a dense grid about these); the explicit
    system's sparse voxel_m allocates only where depth falls, so it is not one of them."""
    box = _box(bound)
    extent = (box[:, 1] - box[:, 0]).tolist()
    found = {}
    for key, value in config.field.model_dump().items():
        if key.endswith("_cell_m") and isinstance(value, int | float) and value > 0:
            found[f"field.{key}"] = math.prod(math.ceil(length / value) for length in extent)
    return found


def _gb(value: float) -> str:
    return f"{value / 1e9:.3g} GB"


def _field_key(config: ExperimentConfig, found: Estimate) -> str:
    """The key that sizes the field most directly, for the message."""
    field = config.field
    if isinstance(config, ExplicitExperiment) and 2 * config.field.max_vertices > found.parameters:
        return "field.max_vertices"  # the prior table holds most of the parameters
    for key in ("fine_cell_m", "voxel_m", "plane_cell_m", "log2_table_size", "width"):
        if hasattr(field, key):
            return f"field.{key}"
    return "field"


def over_budget(
    config: ExperimentConfig, bound: np.ndarray | list[list[float]], max_model_bytes: float
) -> list[tuple[str, str]]:
    """(dotted key, message) for every part of the run that would pass `max_model_bytes` over `bound`; empty
    when it fits. The field is checked with its training copies, the mesh grid with its volume."""
    if not math.isfinite(max_model_bytes) or max_model_bytes <= 0:
        raise ValueError("max_model_bytes must be a positive number")
    issues = []
    huge = {key: cells for key, cells in cell_keys(config, bound).items() if cells > CELLS_UNCOUNTABLE}
    for key, cells in huge.items():
        issues.append(
            (
                key,
                f"{cells:.3g} cells over this scene's box: at least {_gb(4.0 * cells)} for one value per cell, "
                f"above the limit of {_gb(max_model_bytes)}; use a larger cell",
            )
        )
    if huge:
        return issues
    try:
        found = estimate(config, bound)
        _build_renderer_on_meta(config)
    except PluginError as exc:  # a plugin's builder refused these keys: the run could not start either
        return [(f"{exc.group}.type", str(exc))]
    if found.training_bytes > max_model_bytes:
        issues.append(
            (
                _field_key(config, found),
                f"the field would hold {found.parameters} parameters: {_gb(found.training_bytes)} with gradients "
                f"and Adam moments over this scene's box, above the limit of {_gb(max_model_bytes)}; use coarser "
                "cells or a smaller table",
            )
        )
    # each step's tensors come on top of the field it trains (the implicit system's: step_bytes)
    if isinstance(config, ImplicitExperiment) and found.training_bytes <= max_model_bytes:
        for key, step in step_bytes(config, bound).items():
            if found.training_bytes + step > max_model_bytes:
                issues.append(
                    (
                        key,
                        f"{getattr(config, key.split('.')[0]).model_dump()[key.split('.')[1]]} rays of "
                        f"{config.sampling.samples_per_ray} samples hold {_gb(step)} in one step, beside the "
                        f"field's {_gb(found.training_bytes)}: above the limit of {_gb(max_model_bytes)}; use fewer rays",
                    )
                )
    if found.mesh_bytes > max_model_bytes:
        issues.append(
            (
                "mesh_voxel_m",
                f"a {config.mesh_voxel_m} m mesh voxel samples {found.mesh_points} points over this scene's box: "
                f"{_gb(found.mesh_bytes)}, above the limit of {_gb(max_model_bytes)}; use a larger mesh_voxel_m",
            )
        )
    return issues
