"""The paper's names for F, G and the coupling structure, in the order its tables list them.

One vocabulary for every table this project prints: the CLI's boards, the service's boards and pages,
and the exports. A config names components by `type`; people read these labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

# field type -> label (Tables 2-4 and section 4.2's new designs), in table order
FIELD_LABELS: dict[str, str] = {
    "mlp": "MLP",
    "dense": "Dense",
    "hash": "Sparse",
    "triplane": "Tri.",
    "factorisation": "Fact.",
    "dense+tri": "Dense+Tri",
    "hash+tri": "Hash+Tri",
    "explicit": "Explicit",
}
RENDERER_LABELS: dict[str, str] = {
    "sdf_direct": "SDF(direct)",
    "sdf_density": "SDF(density)",
    "sdf_surface": "SDF(surface)",
}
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
    """What a board shows of one config: F, G and the structure, as the paper names them, and the grid's
    features per level x levels ("-" where F has none)."""

    field: str
    renderer: str
    structure: str
    dims: str = "-"

    def paper_order(self) -> tuple:
        """Where a row of this method stands in the paper's tables: by G, then F, then structure and dims."""
        return (
            position(RENDERER_ORDER, self.renderer),
            self.renderer,
            position(FIELD_ORDER, self.field),
            self.field,
            position(STRUCTURE_ORDER, self.structure),
            self.structure,
            self.dims,
        )


def describe(config: dict[str, Any] | None) -> Labels:
    """The labels of a resolved config dict; a type this project does not know shows as its own name."""
    config = config or {}
    field = config.get("field") or {}
    renderer = config.get("renderer") or {}
    field_type = str(field.get("type", "?"))
    renderer_type = str(renderer.get("type", "?"))
    structure = field.get("structure")
    dims = f"{field['feature_dim']}x{field['levels']}" if "feature_dim" in field and "levels" in field else "-"
    return Labels(
        field=FIELD_LABELS.get(field_type, field_type),
        renderer=RENDERER_LABELS.get(renderer_type, renderer_type),
        structure="-" if structure is None else STRUCTURE_LABELS.get(str(structure), str(structure)),
        dims=dims,
    )


def position(order: list[str], label: str) -> int:
    """Where a label sorts in a table order; unknown labels after the known ones."""
    return order.index(label) if label in order else len(order)
