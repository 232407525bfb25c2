"""The registry of scene representations F and rendering functions G (the paper's unified loop, section 3,
takes any F and any G): every one of them, the built-ins included, is a plugin found through an entry point.

- group `nerfslam.fields`: an entry point names a `FieldPlugin` (config model, builder, label, citation,
  structures, parameter kinds);
- group `nerfslam.renderers`: an entry point names a `RendererPlugin` (config model, builder, label, citation).

This project registers its own F and G in those groups (pyproject.toml), so a plugin installed with pip is
found the same way and validated against the same contract (docs/extending.md). Plugins are loaded once per
process, the first time the registry is asked; a plugin that breaks the contract is a `PluginError` naming
its entry point and its package.
"""

from __future__ import annotations

import builtins
import functools
import re
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from typing import TYPE_CHECKING, Any

from engine.errors import UserError

if TYPE_CHECKING:
    import torch
    from pydantic import BaseModel

    from engine.fields.field import Field
    from engine.render.weights import Renderer

FIELD_GROUP = "nerfslam.fields"
RENDERER_GROUP = "nerfslam.renderers"
# the package whose entry points are the built-ins: sorted first, in the order they declare, and never routed
# (every worker has them)
HOME_DISTRIBUTION = "nerfslam-bench"
STRUCTURES = ("coupled_base", "coupled", "decoupled")  # paper eq. 6
PARAMETER_KINDS = ("grid", "plane", "decoder")  # the learning-rate kinds of engine.fields.config.LearningRates
# the built-ins' citation: the paper this benchmark reproduces
THE_PAPER = (
    "Hua and Wang, Benchmarking Implicit Neural Representation and Geometric Rendering in Real-Time RGB-D SLAM, "
    "CVPR 2024"
)
# A type is a config value, a queue-name part and a label fallback: lower case, no dots or spaces.
_TYPE_NAME = re.compile(r"^[a-z][a-z0-9_+-]{0,39}$")


class PluginError(UserError):
    """A plugin that cannot be loaded or breaks the registry's contract, or a builder that raised; `group`
    ("field" or "renderer") names the config section it is about."""

    def __init__(self, message: str, group: str = "field") -> None:
        super().__init__(message)
        self.group = group


@dataclass(frozen=True)
class FieldPlugin:
    """A scene representation F.

    `config` is a pydantic model derived from engine.fields.config.FieldConfigBase whose `type` is
    `Literal[<type>]`; `build(config, bound)` returns an engine.fields.field.Field over the [3, 2] float64
    box on the CPU (or on the device torch's default device context names, e.g. meta for the memory budget).
    `structures`: the values of `structure` it implements (paper eq. 6). `parameter_kinds`: the learning-rate
    kinds of its `Field.parameter_kinds()`; `sparse_kinds`: the kinds whose encodings read `sparse_grad` and then
    give row-sparse gradients, which `mapping.optimizer: sparse_adam` steps lazily (docs/protocol.md).
    """

    type: str
    label: str
    citation: str
    config: builtins.type[BaseModel]
    build: Callable[[Any, torch.Tensor], Field]
    structures: tuple[str, ...] = STRUCTURES
    parameter_kinds: tuple[str, ...] = PARAMETER_KINDS
    sparse_kinds: tuple[str, ...] = ()
    order: int = 1000  # the built-ins' table order; plugins sort after them by type


@dataclass(frozen=True)
class RendererPlugin:
    """A geometric rendering function G: `build(config)` returns an engine.render.weights.Renderer, whose
    `weights(sdf, z, ...)` maps [R, S] normalised SDF values at sorted depths to [R, S] ray weights.
    `needs_gradient`: it reads the SDF gradient at the samples (the explicit system cannot give one)."""

    type: str
    label: str
    citation: str
    config: builtins.type[BaseModel]
    build: Callable[[Any], Renderer]
    needs_gradient: bool = False
    order: int = 1000


@dataclass(frozen=True)
class Installed:
    """One registered plugin and the package that provides it."""

    group: str  # "field" or "renderer"
    entry_point: str
    distribution: str
    version: str
    plugin: FieldPlugin | RendererPlugin = field(compare=False)

    @property
    def type(self) -> str:
        return self.plugin.type

    @property
    def builtin(self) -> bool:
        return self.distribution == HOME_DISTRIBUTION


def _literal_type(config: Any) -> str | None:
    """The single value of a config model's `type: Literal[...]`, or None when it has no such key."""
    info = getattr(config, "model_fields", {}).get("type")
    if info is None:
        return None
    values = typing.get_args(info.annotation)
    return values[0] if typing.get_origin(info.annotation) is typing.Literal and len(values) == 1 else None


def _contract_errors(group: str, plugin: Any) -> list[str]:
    """What a loaded entry point breaks of the registry's contract (empty when it meets it)."""
    from engine.fields.config import FieldConfigBase
    from engine.render.config import RendererConfigBase

    wanted = FieldPlugin if group == "field" else RendererPlugin
    if not isinstance(plugin, wanted):
        return [f"it names a {type(plugin).__name__}, not an engine.plugins.{wanted.__name__}"]
    errors = []
    if not _TYPE_NAME.match(plugin.type):
        errors.append(f"type {plugin.type!r} must be lower case letters, digits, '_', '+' or '-' (at most 40)")
    if plugin.type == "explicit":
        errors.append("type 'explicit' is the explicit system's (engine.config.ExplicitExperiment)")
    base: type = FieldConfigBase if group == "field" else RendererConfigBase
    if not (isinstance(plugin.config, type) and issubclass(plugin.config, base)):
        errors.append(f"config must be a pydantic model derived from {base.__module__}.{base.__name__}")
    elif _literal_type(plugin.config) != plugin.type:
        errors.append(f"config {plugin.config.__name__} needs the key `type: Literal[{plugin.type!r}]`")
    elif plugin.config.model_fields["type"].default != plugin.type:
        errors.append(f"config {plugin.config.__name__}: `type` must default to {plugin.type!r}")
    if not callable(plugin.build):
        errors.append("build must be callable")
    if not plugin.label.strip():
        errors.append("label must not be empty")
    if not plugin.citation.strip():
        errors.append("citation must name the paper the plugin implements")
    if isinstance(plugin, FieldPlugin):
        if not plugin.structures or set(plugin.structures) - set(STRUCTURES):
            errors.append(f"structures must be a non-empty subset of {', '.join(STRUCTURES)}")
        if not plugin.parameter_kinds or set(plugin.parameter_kinds) - set(PARAMETER_KINDS):
            errors.append(f"parameter_kinds must be a non-empty subset of {', '.join(PARAMETER_KINDS)}")
        if set(plugin.sparse_kinds) - set(plugin.parameter_kinds):
            errors.append("sparse_kinds must be among its parameter_kinds")
    return errors


def _version(entry_point: metadata.EntryPoint) -> tuple[str, str]:
    dist = entry_point.dist
    if dist is None:
        return "?", "?"
    return dist.metadata["Name"] or "?", dist.version or "?"


def _load(group: str, entry_group: str) -> dict[str, Installed]:
    found: dict[str, Installed] = {}
    for entry_point in metadata.entry_points(group=entry_group):
        distribution, version = _version(entry_point)
        where = f"entry point {entry_point.name!r} ({entry_group}) of {distribution} {version}"
        try:
            plugin = entry_point.load()
        except Exception as exc:  # any import-time failure of someone else's package
            raise PluginError(f"{where} failed to load: {type(exc).__name__}: {exc}; fix or uninstall it") from exc
        errors = _contract_errors(group, plugin)
        if errors:
            raise PluginError(f"{where} breaks the plugin contract (docs/extending.md): " + "; ".join(errors))
        other = found.get(plugin.type)
        if other is not None and other.entry_point != entry_point.name:
            raise PluginError(
                f"{group} type {plugin.type!r} is registered twice: by {other.distribution} and by {distribution}; "
                "uninstall one"
            )
        same_label = [p for p in found.values() if p.plugin.label == plugin.label and p.type != plugin.type]
        if same_label:
            raise PluginError(
                f"{where}: label {plugin.label!r} is already {group} type {same_label[0].type!r}'s "
                f"({same_label[0].distribution}); a board could not tell them apart"
            )
        found[plugin.type] = Installed(group, entry_point.name, distribution, version, plugin)
    ranked = sorted(found.values(), key=lambda p: (not p.builtin, p.plugin.order, p.type))
    return {p.type: p for p in ranked}


@functools.cache
def installed_fields() -> dict[str, Installed]:
    """type -> the installed F, the built-ins first in the paper's table order."""
    return _load("field", FIELD_GROUP)


@functools.cache
def installed_renderers() -> dict[str, Installed]:
    """type -> the installed G, the built-ins first in the paper's table order."""
    return _load("renderer", RENDERER_GROUP)


def field_plugin(type_: str) -> FieldPlugin:
    found = installed_fields().get(type_)
    if found is None:
        raise PluginError(f"field.type {type_!r}: no such F is installed; installed: {', '.join(installed_fields())}")
    assert isinstance(found.plugin, FieldPlugin)  # _contract_errors checked the group's class
    return found.plugin


def renderer_plugin(type_: str) -> RendererPlugin:
    found = installed_renderers().get(type_)
    if found is None:
        raise PluginError(
            f"renderer.type {type_!r}: no such G is installed; installed: {', '.join(installed_renderers())}",
            "renderer",
        )
    assert isinstance(found.plugin, RendererPlugin)
    return found.plugin


def installed() -> list[Installed]:
    """Every installed F and G (what `nerfslam plugins` prints)."""
    return [*installed_fields().values(), *installed_renderers().values()]


def external() -> list[Installed]:
    """The installed plugins that are not this project's own: what a worker reports and what routes a run."""
    return [p for p in installed() if not p.builtin]


def external_versions() -> dict[str, str]:
    """plugin key -> version of every installed plugin from another package: what a worker reports."""
    return {plugin_key(p.group, p.type): p.version for p in external()}


def plugin_key(group: str, type_: str) -> str:
    """How a worker names a plugin it has, and a run one it needs: 'field:kplanes', 'renderer:occupancy'."""
    return f"{group}:{type_}"


def used_by(config: dict[str, Any]) -> dict[str, Installed]:
    """plugin_key -> the external plugins a resolved config dict names (its field and renderer types)."""
    used = {}
    for group, table in (("field", installed_fields()), ("renderer", installed_renderers())):
        section = config.get(group)
        type_ = section.get("type") if isinstance(section, dict) else None
        found = table.get(str(type_))
        if found is not None and not found.builtin:
            used[plugin_key(group, found.type)] = found
    return used


def provenance(config: dict[str, Any]) -> dict[str, str]:
    """plugin_key -> version of the external plugins a config uses (a run's provenance `plugins`)."""
    return {key: p.version for key, p in used_by(config).items()}


def run_builder(group: str, type_: str, build: Callable[[], Any]) -> Any:
    """Call a plugin's builder; an exception from it becomes a PluginError naming the key, plugin and package."""
    table = installed_fields() if group == "field" else installed_renderers()
    try:
        return build()
    except PluginError:
        raise
    except Exception as exc:
        found = table.get(type_)
        package = f" ({found.distribution} {found.version})" if found is not None else ""
        raise PluginError(
            f"{group}.type {type_!r}{package}: its builder raised {type(exc).__name__}: {exc}; check the {group} "
            "keys against its documentation or fix the plugin",
            group,
        ) from exc
