"""Scene representations F: `build_field(cfg, bound)` turns a field config into a `Field`.

Every F, built-in or not, is a plugin of the registry (engine.plugins); a config names it by `type`, never by
a Python path.
"""

from __future__ import annotations

import numpy as np
import torch

from engine.fields.config import FieldConfigBase
from engine.fields.field import Field, as_bound
from engine.plugins import PluginError, field_plugin, run_builder


def build_field(cfg: FieldConfigBase, bound: torch.Tensor | np.ndarray) -> Field:
    """The field F described by cfg over the scene box bound [3, 2] (metres), on the CPU (or on the device of
    torch's default device context, such as meta for engine.budget).

    Parameters are drawn from torch's global generator (seed it for reproducibility); move the field
    to the run's device with `.to(device)`. A builder that raises, or returns something that is not a Field
    with the parameter kinds its plugin declares, is a PluginError.
    """
    plugin = field_plugin(cfg.type)
    box = as_bound(bound)
    field = run_builder("field", cfg.type, lambda: plugin.build(cfg, box))
    if not isinstance(field, Field):
        raise PluginError(f"field.type {cfg.type!r}: its builder returned a {type(field).__name__}, not a Field")
    kinds = {kind for kind, params in field.parameter_kinds().items() if params}
    if kinds - set(plugin.parameter_kinds):
        raise PluginError(
            f"field.type {cfg.type!r}: its field has parameters of kind {', '.join(sorted(kinds))}, but the plugin "
            f"declares {', '.join(plugin.parameter_kinds)}"
        )
    return field


__all__ = ["Field", "build_field"]
