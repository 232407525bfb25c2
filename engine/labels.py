"""The paper's names for F, G and the coupling structure, in the order its tables list them.

The names of F and G are their plugins' labels (engine.plugins), so an installed plugin shows by its own
label. One vocabulary for every table this project prints: the CLI's boards, the service's boards and pages,
and the exports. A config names components by `type`; people read these labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from engine.plugins import installed_fields, installed_renderers

# the explicit hybrid encoding (section 4.2) is a system of its own (engine.config.ExplicitExperiment), not a
# plugin of the unified loop, but it is an F on the boards
EXPLICIT_LABEL = "Explicit"
# field type -> label, from the registry (engine.plugins): the built-ins in table order (Tables 2-4 and
# section 4.2's new designs), the explicit encoding, then the installed plugins
FIELD_LABELS: dict[str, str] = {
    **{t: p.plugin.label for t, p in installed_fields().items() if p.builtin},
    "explicit": EXPLICIT_LABEL,
    **{t: p.plugin.label for t, p in installed_fields().items() if not p.builtin},
}
RENDERER_LABELS: dict[str, str] = {t: p.plugin.label for t, p in installed_renderers().items()}
STRUCTURE_LABELS: dict[str, str] = {
    "coupled_base": "Coupled(base)",
    "coupled": "Coupled",
    "decoupled": "Decoupled",
}
FIELD_ORDER: list[str] = list(FIELD_LABELS.values())
RENDERER_ORDER: list[str] = list(RENDERER_LABELS.values())
STRUCTURE_ORDER: list[str] = list(STRUCTURE_LABELS.values())


@dataclass(frozen=True)
class Labels:
    """What a board shows of one config: F, G and the structure, as the paper names them."""

    field: str
    renderer: str
    structure: str


def describe(config: dict[str, Any] | None) -> Labels:
    """The labels of a resolved config dict; a type this project does not know shows as its own name."""
    config = config or {}
    field = config.get("field") or {}
    renderer = config.get("renderer") or {}
    field_type = str(field.get("type", "?"))
    renderer_type = str(renderer.get("type", "?"))
    structure = field.get("structure")
    return Labels(
        field=FIELD_LABELS.get(field_type, field_type),
        renderer=RENDERER_LABELS.get(renderer_type, renderer_type),
        structure="-" if structure is None else STRUCTURE_LABELS.get(str(structure), str(structure)),
    )


def position(order: list[str], label: str) -> int:
    """Where a label sorts in a table order; unknown labels after the known ones."""
    return order.index(label) if label in order else len(order)
