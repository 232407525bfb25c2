"""The typed experiment config: one complete, validated description of an engine run on one sequence.

Every model rejects unknown keys and checks bounds, so a bad config fails before any work with the
dotted path of the key. `load_config` builds one from a named preset, a YAML/JSON file and `--set`
overrides (in that order). A config describes one of two systems, chosen by `field.type`: the unified SLAM
loop (`ImplicitExperiment`) or the explicit hybrid encoding (`ExplicitExperiment`); a key the chosen
system does not have is an error. `config_schema()` is the JSON Schema (`nerfslam schema`).
Key reference: docs/config.md; protocol choices: docs/protocol.md.
"""

from __future__ import annotations

import json
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, Union

import yaml
from pydantic import (
    BaseModel,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from engine import plugins, presets
from engine.config_file import read_config_file
from engine.errors import ConfigError
from engine.fields.config import DenseField, FieldConfigBase
from engine.fields.explicit import ExplicitFieldConfig, ExplicitLossWeights, ExplicitMappingConfig
from engine.render.config import DEFAULT_TRUNCATION_M, RendererConfigBase, SamplingConfig, SdfDirectConfig
from engine.roles import ENVIRONMENT, METHOD, PROTOCOL
from engine.strict import StrictModel


def _union(models: list[type[BaseModel]]) -> Any:
    """The discriminated union on `type` of the installed plugins' config models."""
    return Annotated[Union[tuple(models)], Field(discriminator="type")]  # noqa: UP007 (a runtime tuple of members)


# F and G: one member per installed plugin (engine.plugins), the built-ins included. The checker sees their
# common base; pydantic sees the union of what is installed, so `nerfslam schema` shows every plugin's keys.
if TYPE_CHECKING:
    FieldConfig = FieldConfigBase
    RendererConfig = RendererConfigBase
else:
    FieldConfig = _union([p.plugin.config for p in plugins.installed_fields().values()])
    RendererConfig = _union([p.plugin.config for p in plugins.installed_renderers().values()])


class LossWeights(StrictModel):
    """lambda of each loss term (the paper's supplementary, Implementation Details)."""

    rgb: float = Field(5.0, ge=0, le=1e6, description="colour MSE (lambda_p)")
    depth: float = Field(1.0, ge=0, le=1e6, description="rendered depth MSE (lambda_g)")
    fs: float = Field(10.0, ge=0, le=1e6, description="free-space SDF (lambda_fs)")
    center: float = Field(50.0, ge=0, le=1e6, description="SDF within 0.4 T of the surface (lambda_c)")
    tail: float = Field(200.0, ge=0, le=1e6, description="SDF between 0.4 T and T (lambda_t)")
    fs_target: float = Field(
        1.0,
        ge=-1.0,
        le=1.0,
        description="the free-space samples' SDF target in units of T: 1 is +T (the supplementary's e_fs = s - 1); "
        "the strategy study's loss variant sets 0.1 (docs/protocol.md)",
    )


class TrackingConfig(StrictModel):
    """Per-frame camera tracking against the frozen map (the paper's section 3.2; docs/protocol.md)."""

    enabled: bool = Field(True, description="false: poses are the constant-velocity prediction only")
    iters: int = Field(20, ge=1, le=10_000, description="optimisation steps per frame")
    pixels: int = Field(1024, ge=1, le=1_000_000, description="rays per frame, fixed for all its steps")
    edge_px: int = Field(20, ge=0, le=10_000, description="border excluded from the tracking pixels")
    lr_rot: float = Field(1e-3, gt=0, le=1.0, description="Adam lr of the quaternion")
    lr_trans: float = Field(1e-3, gt=0, le=1.0, description="Adam lr of the translation (m)")
    fixed_jitter: bool = Field(
        False,
        description="draw the sampling jitter once per frame and reuse it in every step, so the best-loss pose "
        "is chosen by the pose alone (default false: redrawn every step, as the reference code)",
    )


class MappingConfig(StrictModel):
    """First-frame initialisation, keyframes and global bundle adjustment (the paper's section 3.2; docs/protocol.md)."""

    first_iters: int = Field(500, ge=1, le=100_000, description="map steps on frame 0 at its ground-truth pose")
    first_pixels: int = Field(2048, ge=1, le=1_000_000, description="rays per initialisation step")
    iters: int = Field(20, ge=1, le=10_000, description="bundle-adjustment steps per mapping call")
    pixels: int = Field(2048, ge=1, le=1_000_000, description="keyframe-store rays per BA step")
    min_current_pixels: int = Field(100, ge=0, le=1_000_000, description="floor of the current-frame rays per BA step")
    every: int = Field(5, ge=1, le=10_000, description="every n-th frame is a keyframe and triggers mapping")
    keyframe_fraction: float = Field(0.05, gt=0, le=1.0, description="fraction of a keyframe's pixels stored")
    pose_step_every: int = Field(5, ge=1, le=10_000, description="BA pose step every n-th iteration (gradients summed)")
    lr_rot: float = Field(1e-3, ge=0, le=1.0, description="BA Adam lr of keyframe quaternions")
    lr_trans: float = Field(1e-3, ge=0, le=1.0, description="BA Adam lr of keyframe translations (m)")
    optimise_poses: bool = Field(True, description="refine keyframe poses in BA (ignored with given poses)")
    pose_moments: Literal["per_call", "persistent"] = Field(
        "per_call",
        description="per_call: a fresh pose Adam every mapping call (the reference), whose first step moves every "
        "pose by lr per parameter whatever its gradient; persistent: each keyframe keeps its Adam moments "
        "from call to call, so a noisy gradient moves it little",
    )
    optimizer: Literal["adam", "sparse_adam"] = Field(
        "sparse_adam",
        description="map optimiser: adam steps every parameter every iteration (the reference); sparse_adam "
        "steps only the grid rows the batch touched, each with its own step count (docs/protocol.md)",
    )


class PosesConfig(StrictModel):
    """Where the camera poses come from: the tracker, or given poses (mapping from external poses)."""

    source: Literal["track", "gt", "file"] = Field(
        "track", description="track: SLAM; gt: the sequence's ground truth; file: a TUM / traj.txt file"
    )
    path: str | None = Field(None, description="trajectory file for source 'file'")

    @model_validator(mode="after")
    def _path_matches_source(self):
        if self.source == "file" and not self.path:
            raise ValueError("source 'file' needs path: a TUM or traj.txt trajectory file")
        if self.source != "file" and self.path is not None:
            raise ValueError(f"path is only read with source 'file' (source is '{self.source}'); remove it")
        return self


class DivergenceConfig(StrictModel):
    """When a run counts as diverged: it stops and reports what it has with status 'diverged'."""

    max_loss: float = Field(1e4, gt=0, description="a loss above this (or NaN / inf) is divergence")
    max_step_m: float = Field(1.0, gt=0, description="a tracked camera moving further than this between frames")


class _ExperimentBase(StrictModel):
    """The keys every system has: G, the truncation, the poses, the box, meshing, held-out frames, device."""

    renderer: RendererConfig = Field(
        default_factory=SdfDirectConfig, description="geometric rendering G", json_schema_extra=METHOD
    )
    truncation_m: float = Field(
        DEFAULT_TRUNCATION_M, gt=0, le=10.0, description="SDF truncation T (m)", json_schema_extra=PROTOCOL
    )
    poses: PosesConfig = Field(default_factory=PosesConfig, json_schema_extra=PROTOCOL)
    bound: list[list[float]] | None = Field(
        None,
        description="[[xmin,xmax],[ymin,ymax],[zmin,zmax]] (m); default: published or estimated",
        json_schema_extra=PROTOCOL,
    )
    mesh_voxel_m: float = Field(
        0.02, gt=0, le=10.0, description="marching-cubes voxel size (m)", json_schema_extra=PROTOCOL
    )
    heldout_frames: int = Field(
        5,
        ge=0,
        le=10_000,
        description="non-keyframes rendered in full at the end for PSNR / Depth L1",
        json_schema_extra=PROTOCOL,
    )
    max_frames: int | None = Field(
        None, ge=1, description="process only the first n frames", json_schema_extra=PROTOCOL
    )
    seed: int = Field(
        919,
        ge=0,
        le=2**32 - 1,
        description="python, numpy and torch seeds (the reference uses 919)",
        json_schema_extra=METHOD,
    )
    device: Literal["auto", "cpu", "cuda"] = Field(
        "auto", description="auto: CUDA when present", json_schema_extra=ENVIRONMENT
    )
    threads: int | None = Field(
        None,
        ge=1,
        le=1024,
        description="torch CPU threads of the run; default: the cores this process may use",
        json_schema_extra=ENVIRONMENT,
    )
    divergence: DivergenceConfig = Field(default_factory=DivergenceConfig, json_schema_extra=PROTOCOL)

    @field_validator("bound")
    @classmethod
    def _bound_shape(cls, bound):
        if bound is None:
            return None
        if len(bound) != 3 or any(len(axis) != 2 for axis in bound):
            raise ValueError("bound must be 3 rows [min, max] for x, y and z, e.g. [[-1,1],[-1,1],[0,2]]")
        for name, (lo, hi) in zip("xyz", bound):
            if not lo < hi:
                raise ValueError(f"bound {name}: min {lo} must be below max {hi}")
        return bound


class ImplicitExperiment(_ExperimentBase):
    """The unified SLAM loop (the paper's section 3): F (field), G, sampling, losses, tracking and mapping."""

    system: ClassVar[str] = "implicit"
    field: FieldConfig = Field(
        default_factory=DenseField, description="scene representation F", json_schema_extra=METHOD
    )
    sampling: SamplingConfig = Field(default_factory=SamplingConfig, json_schema_extra=PROTOCOL)
    loss: LossWeights = Field(default_factory=LossWeights, json_schema_extra=PROTOCOL)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig, json_schema_extra=PROTOCOL)
    mapping: MappingConfig = Field(default_factory=MappingConfig, json_schema_extra=PROTOCOL)

    @model_validator(mode="after")
    def _structure_of_the_field(self):
        """A plugin declares the structures (paper eq. 6) it implements; any other is refused up front."""
        structures = plugins.field_plugin(self.field.type).structures
        if self.field.structure not in structures:
            raise ValueError(
                f"field.structure: '{self.field.structure}' is not defined for field.type '{self.field.type}'; "
                f"choose {', '.join(structures)}"
            )
        return self


class ExplicitExperiment(_ExperimentBase):
    """The explicit hybrid encoding (the paper's section 4.2): mapping with given poses, its own protocol."""

    system: ClassVar[str] = "explicit"
    field: ExplicitFieldConfig = Field(
        description="the explicit hybrid encoding (field.type: explicit)", json_schema_extra=METHOD
    )
    mapping: ExplicitMappingConfig = Field(default_factory=ExplicitMappingConfig, json_schema_extra=PROTOCOL)
    loss: ExplicitLossWeights = Field(default_factory=ExplicitLossWeights, json_schema_extra=PROTOCOL)
    # mapping with given poses is what this system is (section 4.2): its poses are part of the method
    poses: PosesConfig = Field(default_factory=PosesConfig, json_schema_extra=METHOD)

    @model_validator(mode="after")
    def _what_it_can_run(self):
        """A mapping-only system without SDF gradients: refuse what it cannot run up front."""
        if self.poses.source == "track":
            raise ValueError(
                "poses.source: the explicit field maps with given poses only; set poses.source to gt or file"
            )
        if plugins.renderer_plugin(self.renderer.type).needs_gradient:
            usable = [t for t, p in plugins.installed_renderers().items() if not p.plugin.needs_gradient]
            raise ValueError(
                f"renderer.type: {self.renderer.type} needs SDF gradients, which the explicit mapper does not "
                f"compute; use {', '.join(usable)} (sdf_direct is the reference)"
            )
        return self


# A config is one of the two systems, chosen by field.type (explicit, or any implicit F).
ExperimentConfig = ImplicitExperiment | ExplicitExperiment
SYSTEMS: dict[str, type[ImplicitExperiment] | type[ExplicitExperiment]] = {
    "implicit": ImplicitExperiment,
    "explicit": ExplicitExperiment,
}


def system_of(data: Any) -> str:
    """Which system a config (dict or model) describes: 'explicit' when field.type is explicit."""
    if isinstance(data, BaseModel):
        return getattr(data, "system", "implicit")
    field = data.get("field") if isinstance(data, dict) else None
    return "explicit" if isinstance(field, dict) and field.get("type") == "explicit" else "implicit"


_CONFIG_ADAPTER: TypeAdapter = TypeAdapter(
    Annotated[
        Annotated[ImplicitExperiment, Tag("implicit")] | Annotated[ExplicitExperiment, Tag("explicit")],
        Discriminator(system_of),
    ]
)


def load_config(
    preset: str | None = None,
    file: str | Path | None = None,
    overrides: typing.Sequence[str] = (),
    *,
    layers: typing.Sequence[dict] = (),
) -> ExperimentConfig:
    """Build a validated config: a preset (or the defaults), then a YAML/JSON file, then partial configs
    (`layers`, plain dicts such as a submitted config), then `key.path=value` overrides.

    Override values are parsed as YAML scalars / flow collections (so JSON works: `bound=[[0,1],[0,1],[0,1]]`).
    Changing a component's `type` (e.g. `field.type=hash`) drops the preset's keys that the new type
    does not have. Raises ConfigError naming the dotted path of every bad key.
    """
    stack: list[dict] = []
    if file is not None:
        stack.append(read_config_file(Path(file)))
    for layer in layers:
        if not isinstance(layer, dict):
            raise ConfigError(f"a config must be a mapping of keys, got {type(layer).__name__}", source="config")
        stack.append(layer)
    if overrides:
        stack.append(overrides_layer(overrides))
    return validate_config(resolve_preset(preset, *stack))


def resolve_preset(name: str | None, *layers: dict) -> dict:
    """The preset (or nothing) with `layers` applied in order, plus the preset's keys for the field type
    the result selects (beneath the layers, so a layer's own value wins)."""
    base = presets.get(name) if name else {}
    merged = merge_layers(base, *layers)
    if system_of(merged) == "explicit":
        # the preset's protocol sections are the SLAM loop's; the explicit system has its own defaults
        base = {k: v for k, v in base.items() if k not in _LOOP_ONLY_SECTIONS}
        merged = merge_layers(base, *layers)
    field_type = merged.get("field", {}).get("type") if isinstance(merged.get("field"), dict) else None
    typed = presets.field_type_keys(name, field_type) if name else None
    if typed is None:
        return merged
    return merge_layers(base, {"field": {"type": field_type, **typed}}, *layers)


# sections of a preset that only the SLAM loop has (tracking, sampling) or that mean another thing to the
# explicit system (mapping, loss: its own keys)
_LOOP_ONLY_SECTIONS = ("sampling", "loss", "tracking", "mapping")


def preset_config(name: str) -> ExperimentConfig:
    """The validated ExperimentConfig of a preset."""
    return validate_config(presets.get(name))


def overrides_layer(overrides: typing.Sequence[str]) -> dict:
    """A partial config from `key.path=value` strings (for merge_layers)."""
    layer: dict = {}
    for item in overrides:
        path, value = _parse_override(item)
        _set_path(layer, path, value)
    return layer


# The format of a stored config (the service's submission.config_version): bump it when a key is renamed, removed
# or changes meaning, so a worker never runs an older stored config as if it were validated in its own format.
CONFIG_VERSION = 1


def trusted_config(data: dict, version: int | None) -> ExperimentConfig:
    """A config this engine validated and the service stored (`model_dump(mode="json")`), rebuilt without
    validating it again: the worker runs what the API checked at submission. ConfigError when it was stored
    in another format version, or names an F or G this process does not have installed."""
    if version != CONFIG_VERSION:
        raise ConfigError(
            f"the stored config is in format version {version}, this engine reads version {CONFIG_VERSION}: "
            "submit the run again to this service (its config is then checked by this engine)",
            source="config_version",
        )
    return typing.cast(ExperimentConfig, _construct(SYSTEMS[system_of(data)], data, ""))


def _construct(model: type[BaseModel], data: dict, prefix: str) -> BaseModel:
    """model_construct all the way down: each sub-config its own model, a component's by its `type` tag."""
    values: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        if name not in data:
            continue  # model_construct fills the default
        value = data[name]
        members = _models_in(info.annotation)
        if isinstance(value, dict) and members:
            chosen = members[0]
            if len(members) > 1:
                tags = {typing.get_args(m.model_fields["type"].annotation)[0]: m for m in members}
                found = tags.get(value.get("type"))
                if found is None:
                    raise ConfigError([(f"{prefix}{name}.type", _unknown_type(name, str(value.get("type"))))])
                chosen = found
            value = _construct(chosen, value, f"{prefix}{name}.")
        values[name] = value
    return model.model_construct(**values)


def validate_config(data: dict) -> ExperimentConfig:
    """ExperimentConfig from a plain dict; errors become one ConfigError listing every dotted path."""
    try:
        return _CONFIG_ADAPTER.validate_python(data)
    except ValidationError as exc:
        system = system_of(data)
        raise ConfigError([_describe(err, system) for err in exc.errors()]) from None


def _parse_override(item: str) -> tuple[list[str], Any]:
    key, sep, raw = item.partition("=")
    if not sep or not key.strip():
        raise ConfigError(
            f"override {item!r} must look like key.path=value, e.g. tracking.iters=10", source="overrides"
        )
    path = key.strip().split(".")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw  # not YAML: keep the text, validation then names the key if it must be a number
    return path, value


def _models_in(annotation) -> list[type[BaseModel]]:
    """The pydantic models an annotation can hold (the members of a discriminated union, or one model)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    return [m for arg in typing.get_args(annotation) for m in _models_in(arg)]


def _describe(err, system: str) -> tuple[str, str]:
    """(dotted key path, message) of one pydantic error of a config of `system`."""
    loc = [str(p) for p in err["loc"]]
    if loc and loc[0] in SYSTEMS:  # the tag of the system union
        system, loc = loc[0], loc[1:]
    model = SYSTEMS[system]
    if err["type"] == "extra_forbidden":
        if len(loc) == 1 and system == "explicit" and loc[0] in ImplicitExperiment.model_fields:
            return loc[0], (
                f"not a key of the explicit system (field.type: explicit maps with given poses and has "
                f"its own mapping and loss keys); remove it. Top-level keys: {', '.join(sorted(model.model_fields))}"
            )
        return _key_path(model, loc), f"unknown key; {_valid_keys_hint(model, loc[:-1])}"
    if err["type"] == "union_tag_invalid" and loc and loc[-1] in _COMPONENTS:
        return f"{_key_path(model, loc)}.type", _unknown_type(loc[-1], err["ctx"]["tag"])
    return _key_path(model, loc), err["msg"]


def _unknown_type(component: str, tag: str) -> str:
    """The message of a field / renderer type nothing installed registers: the installed ones, by name."""
    if component == "field":
        known = [*plugins.installed_fields(), "explicit"]  # explicit: the other system (ExplicitExperiment)
        what = "F"
    else:
        known = list(plugins.installed_renderers())
        what = "G"
    return (
        f"unknown type '{tag}': no installed {what} is called that; installed: {', '.join(known)} "
        "(`nerfslam plugins` lists them with their packages; docs/extending.md adds one)"
    )


def _key_path(model: type[BaseModel], loc: list[str]) -> str:
    """The dotted key path of an error location, without the union tag pydantic inserts (field.dense.x)."""
    if len(loc) > 1 and loc[1] in _union_members(model, loc[0]):
        loc = [loc[0], *loc[2:]]
    return ".".join(loc)


def _valid_keys_hint(top: type[BaseModel], parent: list[str]) -> str:
    """The keys allowed at an error location, resolving a union by the tag in the location."""
    model: type[BaseModel] | None = top
    parts = list(parent)
    shown: list[str] = []
    while parts and model is not None:
        part = parts.pop(0)
        shown.append(part)
        members = _union_members(model, part) if model is top else {}
        if members:
            tag = parts.pop(0) if parts else None
            model = members.get(tag or "")
            continue
        info = model.model_fields.get(part)
        found = _models_in(info.annotation) if info else []
        model = found[0] if len(found) == 1 else None
    if model is None:
        return "see docs/config.md for the valid keys"
    return f"valid keys under {'.'.join(shown) or 'the top level'}: {', '.join(sorted(model.model_fields))}"


def _union_members(model: type[BaseModel], name: str) -> dict[str, type[BaseModel]]:
    """tag -> model of a discriminated component (chosen by its `type`) of a system's config; {} otherwise."""
    info = model.model_fields.get(name)
    members = _models_in(info.annotation) if info is not None else []
    if len(members) < 2:
        return {}
    return {typing.get_args(m.model_fields["type"].annotation)[0]: m for m in members}


def _component_members(name: str) -> dict[str, type[BaseModel]]:
    """tag -> model of `field` or `renderer` over both systems (the explicit field is a member too)."""
    members: dict[str, type[BaseModel]] = {}
    for model in SYSTEMS.values():
        for m in _models_in(model.model_fields[name].annotation):
            members[typing.get_args(m.model_fields["type"].annotation)[0]] = m
    return members


def _set_path(tree: dict, path: list[str], value: Any) -> None:
    for part in path[:-1]:
        child = tree.get(part)
        if not isinstance(child, dict):
            child = tree[part] = {}
        tree = child
    tree[path[-1]] = value


def _merge(base: dict, layer: dict) -> dict:
    """Recursive merge; mappings merge key by key, anything else in `layer` replaces."""
    out = dict(base)
    for key, value in layer.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


_COMPONENTS = ("field", "renderer")  # the components chosen by their `type` key


def _drop_keys_of_replaced_types(base: dict, layer: dict) -> dict:
    """Where `layer` switches field/renderer to another type, keep only the base keys the new type has."""
    out = dict(base)
    for name in _COMPONENTS:
        new_type = layer[name].get("type") if isinstance(layer.get(name), dict) else None
        old = out.get(name)
        if new_type is None or not isinstance(old, dict) or old.get("type") == new_type:
            continue
        model = _component_members(name).get(new_type)
        out[name] = {k: v for k, v in old.items() if model is not None and k in model.model_fields and k != "type"}
    return out


def merge_layers(base: dict, *layers: dict) -> dict:
    """Apply partial configs over a base in order (what load_config does with preset, file and overrides)."""
    merged = base
    for layer in layers:
        merged = _merge(_drop_keys_of_replaced_types(merged, layer), layer)
    return merged


def config_schema() -> dict:
    """The JSON Schema of a config, either system (what `nerfslam schema` prints)."""
    return _CONFIG_ADAPTER.json_schema()


def dump_config(config: ExperimentConfig) -> str:
    """The complete resolved config as indented JSON."""
    return json.dumps(config.model_dump(mode="json"), indent=2)
