"""The paper's quantitative tables as data: which rows (F, G, structure, options) run on which sequences,
which summary key fills each column, and the claim each table makes.

No number of ours is written here: a row is a config layer over the preset, and its cells come from the
runs (`engine.paper.runner`). The published cells come from published.json (`engine.paper.published`),
joined by the row's name.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from engine.labels import FIELD_LABELS, RENDERER_LABELS, STRUCTURE_LABELS
from engine.paper import published
from engine.presets import LEADERBOARD_FIELDS, LEADERBOARD_RENDERERS
from engine.presets import TRADEOFF_VARIANTS, parse_variant

SyntheticKind = Literal["lab", "practical"]


@dataclass(frozen=True)
class Dataset:
    """The sequences of one dataset the paper ran: `name` is what `nerfslam datasets fetch` takes, each
    sequence a (slug, folder) pair (the service's scenario `scenario` names them by these slugs)."""

    name: str
    title: str
    scenario: str
    sequences: tuple[tuple[str, str], ...]
    synthetic_kind: SyntheticKind

    def folders(self, slugs: tuple[str, ...] | None = None) -> tuple[str, ...]:
        return tuple(folder for slug, folder in self.sequences if slugs is None or slug in slugs)

    def slug_of(self, folder: str) -> str:
        return next(slug for slug, f in self.sequences if f == folder)


REPLICA = Dataset(
    "replica",
    "Replica",
    "lab",
    tuple((s, s) for s in ("room0", "room1", "room2", "office0", "office1", "office2", "office3", "office4")),
    "lab",
)
NEURALRGBD = Dataset(
    "neuralrgbd",
    "NeuralRGBD",
    "practical",
    (
        ("br", "breakfast_room"),
        ("ck", "complete_kitchen"),
        ("gr", "green_room"),
        ("gwr", "grey_white_room"),
        ("ma", "morning_apartment"),
        ("tg", "thin_geometry"),
        ("wr", "whiteroom"),
    ),
    "practical",
)
SCANNET = Dataset(
    "scannet",
    "ScanNet",
    "scannet",
    tuple((f"scene{n}", f"scene{n}_00") for n in ("0000", "0059", "0169", "0181", "0207")),
    "practical",
)


@dataclass(frozen=True)
class Row:
    """One printed row. `layer` is its config over the preset (None: another system's row, printed with the
    published numbers only); `run` names the run it reads (rows of one config share a run); `dataset` and
    `slugs` the sequences it runs on (all of the dataset's when None); `metric` the summary key of every cell
    where the table's columns are sequences."""

    name: str
    layer: dict | None
    run: str = ""
    dataset: Dataset | None = None
    slugs: tuple[str, ...] | None = None
    metric: str | None = None


@dataclass(frozen=True)
class Column:
    """A printed column: its key in published.json, its header, and the summary key (times `scale`) of ours."""

    key: str
    header: str
    source: str
    scale: float = 1.0
    direction: Literal["lower", "higher"] = "lower"
    precision: int = 2


Cells = dict[str, dict[str, float | None]]  # row name -> column key -> value


@dataclass(frozen=True)
class Claim:
    text: str
    check: Callable[[Cells], bool | None]  # None: a cell it needs is missing


@dataclass(frozen=True)
class TableSpec:
    command: str  # the subcommand: table2, table3, ...
    key: str  # its table in published.json
    rows: tuple[Row, ...]
    columns: tuple[Column, ...]
    claim: Claim
    kind: Literal["run", "init"] = "run"  # init: Table 2's one-frame fit (engine.studies.init_row)
    by_sequence: bool = False  # columns are the sequences (plus avg), every cell the row's `metric`
    dataset: Dataset = REPLICA
    # a printed row computed from the others (the trade-off's saving), with its own columns
    derived_row: str | None = None
    derived: Callable[[Cells], dict[str, float | None]] | None = None
    derived_columns: tuple[Column, ...] = ()
    # lines printed under the table from ours and the published cells (the strategy table's arrows)
    annotate: Callable[[Cells, Cells], list[str]] | None = None

    @property
    def published(self) -> published.PublishedTable:
        return published.table(self.key)

    def row_dataset(self, row: Row) -> Dataset:
        return row.dataset or self.dataset


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-").replace("--", "-")


def _value(cells: Cells, row: str, column: str) -> float | None:
    value = cells.get(row, {}).get(column)
    return None if value is None or not math.isfinite(value) else value


def _all_known(*values: float | None) -> bool:
    return all(v is not None for v in values)


# ---------------------------------------------------------------------------------------------- Table 2

_STRUCTURES = tuple(STRUCTURE_LABELS)
_INIT_FIELDS = ("mlp", "dense", "hash", "triplane", "factorisation")


def _table2_claim(cells: Cells) -> bool | None:
    for field_type in _INIT_FIELDS[1:]:
        psnr = {s: _value(cells, f"{FIELD_LABELS[field_type]} / {STRUCTURE_LABELS[s]}", "psnr") for s in _STRUCTURES}
        if not _all_known(*psnr.values()):
            return None
        if max(psnr, key=lambda s: psnr[s] or -math.inf) != "decoupled":
            return False
    return True


TABLE2 = TableSpec(
    "table2",
    "table2",
    tuple(
        Row(
            f"{FIELD_LABELS[f]} / {STRUCTURE_LABELS[s]}",
            {"field": {"type": f, "structure": s}, "renderer": {"type": "sdf_direct"}},
            run=f"init-{f}-{s}",
            slugs=("room0",),
        )
        for f in _INIT_FIELDS
        for s in _STRUCTURES
    ),
    (
        Column("psnr", "PSNR[dB]", "psnr", direction="higher"),
        Column("depth_l1_cm", "Depth L1[cm]", "depth_l1_cm"),
        Column("time_s", "Time[s]", "time_s"),
    ),
    Claim(
        "for every grid and decomposition F (Dense, Sparse, Tri., Fact.) the decoupled structure fits the "
        "first frame to the highest PSNR",
        _table2_claim,
    ),
    kind="init",
)

# ------------------------------------------------------------------------------------ Tables 3 and 4

_LEADERBOARD_COLUMNS = (
    Column("acc_cm", "Acc.[cm]", "acc_cm"),
    Column("comp_cm", "Comp.[cm]", "comp_cm"),
    Column("comp_ratio", "Comp.%", "comp_ratio", direction="higher"),
    Column("ate_cm", "ATE[cm]", "ate_cm"),
    Column("procedural_psnr", "PSNR[dB]", "procedural_psnr", direction="higher"),
    Column("procedural_depth_l1_cm", "Depth L1[cm]", "procedural_depth_l1_cm"),
    Column("tracking_ms", "Track.[ms]", "tracking_ms", precision=0),
    Column("mapping_ms", "Map.[ms]", "mapping_ms", precision=0),
)


def _leaderboard_rows(fields: list[tuple[str, dict]]) -> tuple[Row, ...]:
    return tuple(
        Row(
            f"{renderer_label} / {field_label}",
            {"field": dict(field_layer), "renderer": dict(renderer_layer)},
            run=f"{renderer_layer['type']}-{_slug(field_layer['type'])}",
        )
        for renderer_label, renderer_layer in LEADERBOARD_RENDERERS
        for field_label, field_layer in fields
    )


def _best_row(cells: Cells, column: str, lower: bool = True) -> str | None:
    known = {row: _value(cells, row, column) for row in cells}
    if not known or not _all_known(*known.values()):
        return None
    return (min if lower else max)(known, key=lambda r: known[r] or 0.0)


def _table3_claim(cells: Cells) -> bool | None:
    best = _best_row(cells, "ate_cm")
    return None if best is None else best.endswith(f"/ {FIELD_LABELS['dense']}")


TABLE3 = TableSpec(
    "table3",
    "table3",
    # Table 3 prints the SDF(surface) rows too; the renderers of LEADERBOARD_RENDERERS are all three G
    _leaderboard_rows(LEADERBOARD_FIELDS),
    _LEADERBOARD_COLUMNS,
    Claim("the lowest ATE of the lab leaderboard is a Dense row (F = Dense grid)", _table3_claim),
)

_PRACTICAL_FIELDS = [*LEADERBOARD_FIELDS, ("Hybrid", {"type": "dense+tri"})]


def _table4_claim(cells: Cells) -> bool | None:
    best = _best_row(cells, "ate_cm")
    return None if best is None else best == f"{RENDERER_LABELS['sdf_direct']} / Hybrid"


TABLE4 = TableSpec(
    "table4",
    "table4",
    tuple(r for r in _leaderboard_rows(_PRACTICAL_FIELDS) if not r.name.startswith(RENDERER_LABELS["sdf_surface"])),
    _LEADERBOARD_COLUMNS[:6],
    Claim(
        "the hybrid encoding (Dense+Tri) with SDF(direct) has the lowest ATE of the practical leaderboard",
        _table4_claim,
    ),
    dataset=NEURALRGBD,
)

# ----------------------------------------------------------------------------------------------- SOTA

_DENSE_DIRECT = {"field": {"type": "dense", "structure": "coupled_base"}, "renderer": {"type": "sdf_direct"}}
_HYBRID_DIRECT = {"field": {"type": "dense+tri"}, "renderer": {"type": "sdf_direct"}}


def _sota_claim(cells: Cells) -> bool | None:
    pairs = (("Lab / Ours", "Lab / NICE-SLAM"), ("Practical / Ours", "Practical / Co-SLAM"))
    for ours, theirs in pairs:
        for column in ("procedural_depth_l1_cm", "acc_cm"):
            a, b = _value(cells, ours, column), _value(cells, theirs, column)
            if a is None or b is None:
                return None
            if a >= b:
                return False
    return True


SOTA = TableSpec(
    "sota",
    "sota",
    (
        Row("Lab / NICE-SLAM", None, dataset=REPLICA),
        Row("Lab / Ours", _DENSE_DIRECT, run="lab-dense-direct", dataset=REPLICA),
        Row("Practical / Co-SLAM", None, dataset=NEURALRGBD),
        Row("Practical / Ours", _HYBRID_DIRECT, run="practical-dense-tri-direct", dataset=NEURALRGBD),
    ),
    (
        Column("procedural_depth_l1_cm", "Depth L1[cm]", "procedural_depth_l1_cm"),
        Column("acc_cm", "Acc.[cm]", "acc_cm"),
        Column("comp_cm", "Comp.[cm]", "comp_cm"),
        Column("comp_ratio", "Comp.%", "comp_ratio", direction="higher"),
        Column("ate_cm", "ATE[cm]", "ate_cm"),
    ),
    Claim(
        "ours has a lower Depth L1 and Acc. than NICE-SLAM (lab) and Co-SLAM (practical), as printed for "
        "them (their rows are the paper's numbers, not runs)",
        _sota_claim,
    ),
)

# ------------------------------------------------------------------------------- the hybrids (suppl.)


def _hybrid(field_type: str, levels: int, dims: int) -> dict:
    return {"field": {"type": field_type, "levels": levels, "feature_dim": dims}, "renderer": {"type": "sdf_direct"}}


def _compute_claim(cells: Cells) -> bool | None:
    dense, hashed = "Hybrid(Dense+Tri) 2x8", "Hybrid(Hash+Tri) 16x2"
    size_d, size_h = _value(cells, dense, "model_mb"), _value(cells, hashed, "model_mb")
    ate_d, ate_h = _value(cells, dense, "ate_cm"), _value(cells, hashed, "ate_cm")
    if size_d is None or size_h is None or ate_d is None or ate_h is None:
        return None
    return size_h < 0.1 * size_d and abs(ate_h - ate_d) <= 0.5


COMPUTE = TableSpec(
    "compute",
    "compute",
    (
        Row("Hybrid(Dense+Tri) 2x8", _hybrid("dense+tri", 2, 8), run="dense-tri-2x8"),
        Row("Hybrid(Hash+Tri) 16x2", _hybrid("hash+tri", 16, 2), run="hash-tri-16x2"),
        Row("Co-SLAM* 16x2", None),
    ),
    (
        Column("ate_cm", "ATE[cm]", "ate_cm"),
        Column("procedural_depth_l1_cm", "Depth L1[cm]", "procedural_depth_l1_cm"),
        Column("procedural_psnr", "PSNR[dB]", "procedural_psnr", direction="higher"),
        Column("model_mb", "Model Size[MB]", "model_mb"),
    ),
    Claim(
        "the hash-based hybrid (16x2) is under a tenth of the dense-based one's (2x8) model size at an ATE "
        "within 0.5 cm of it",
        _compute_claim,
    ),
    dataset=NEURALRGBD,
)


def _acc_claim(cells: Cells) -> bool | None:
    rows = ("Hybrid(Dense+Tri) 2x2", "Hybrid(Dense+Tri) 2x8", "Hybrid(Hash+Tri) 16x2")
    acc = [_value(cells, r, "acc_cm") for r in rows]
    ratio = [_value(cells, r, "comp_ratio") for r in rows]
    if not _all_known(*acc, *ratio):
        return None
    return max(acc) - min(acc) <= 0.1 and max(ratio) - min(ratio) <= 0.5  # type: ignore[type-var,operator]


ACC = TableSpec(
    "acc",
    "acc",
    (
        Row("Hybrid(Dense+Tri) 2x2", _hybrid("dense+tri", 2, 2), run="dense-tri-2x2"),
        # "LxD": levels x features per level, as the trade-off study names them; the same run as the compute table's
        Row("Hybrid(Dense+Tri) 2x8", _hybrid("dense+tri", 2, 8), run="dense-tri-2x8"),
        Row("Hybrid(Hash+Tri) 16x2", _hybrid("hash+tri", 16, 2), run="hash-tri-16x2"),
        Row("Co-SLAM* 16x2", None),
    ),
    (
        Column("acc_cm", "Acc.[cm]", "acc_cm"),
        Column("comp_cm", "Comp.[cm]", "comp_cm"),
        Column("comp_ratio", "Comp.%", "comp_ratio", direction="higher"),
    ),
    Claim(
        "the three hybrids reconstruct alike: Acc. within 0.1 cm and Comp.% within 0.5 points of each other",
        _acc_claim,
    ),
    dataset=NEURALRGBD,
)

# ------------------------------------------------------------------------------------------- strategy

_ORIGINAL = {"field": {"type": "dense", "structure": "coupled_base"}, "renderer": {"type": "sdf_density"}}
# the variants of the supplementary's strategy table over the original (docs/protocol.md, "Strategy
# variants"): importance sampling (the 12 depth-guided surface samples become 12 drawn from the weights),
# the free-space loss target, every pixel of every keyframe
STRATEGY_VARIANTS: dict[str, dict] = {
    "Sampling variant": {"sampling": {"surface_samples": 0, "importance_samples": 12}},
    "Loss variant": {"loss": {"fs_target": 0.1}},
    "Keyframe variant": {"mapping": {"keyframe_fraction": 1.0}},
}
_STRATEGY_COLUMNS = (
    Column("procedural_depth_l1_cm", "DepthL1[cm]", "procedural_depth_l1_cm"),
    Column("procedural_psnr", "PSNR[dB]", "procedural_psnr", direction="higher"),
    Column("tracking_ms", "TrackTime[ms]", "tracking_ms", precision=0),
    Column("mapping_ms", "MapTime[ms]", "mapping_ms", precision=0),
)


def _merge(base: dict, layer: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for key, value in layer.items():
        out[key] = {**out.get(key, {}), **value} if isinstance(value, dict) else value
    return out


def strategy_directions(cells: Cells, variant: str) -> list[str | None]:
    """'up' (better than Original) or 'down' (worse) per column of the strategy table, as its arrows print."""
    out: list[str | None] = []
    for column in _STRATEGY_COLUMNS:
        mine, base = _value(cells, variant, column.key), _value(cells, "Original", column.key)
        if mine is None or base is None:
            out.append(None)
            continue
        better = mine < base if column.direction == "lower" else mine > base
        out.append("up" if better else "down")
    return out


def _strategy_arrows(ours: Cells, printed: Cells) -> list[str]:
    """Per variant, the direction of each column against Original: ours, and as the paper prints it."""
    lines = ["direction against Original (up = better, down = worse), columns as above: ours | paper"]
    for variant in STRATEGY_VARIANTS:
        mine = " ".join(d or "-" for d in strategy_directions(ours, variant))
        lines.append(f"  {variant:<17} {mine} | {published.table('strategy').row_named(variant).extra['arrows']}")
    return lines


def _strategy_claim(cells: Cells) -> bool | None:
    """Depth L1 and PSNR of every variant move the way the paper's arrows say (the times are machine-bound)."""
    for variant in STRATEGY_VARIANTS:
        printed = published.table("strategy").row_named(variant).extra["arrows"].split()
        ours = strategy_directions(cells, variant)
        if None in ours[:2]:
            return None
        if ours[:2] != printed[:2]:
            return False
    return True


STRATEGY = TableSpec(
    "strategy",
    "strategy",
    (
        *(
            Row(name, _merge(_ORIGINAL, layer), run=_slug(name), slugs=("room0",))
            for name, layer in STRATEGY_VARIANTS.items()
        ),
        Row("Original", _ORIGINAL, run="original", slugs=("room0",)),
    ),
    _STRATEGY_COLUMNS,
    Claim(
        "each variant moves Depth L1 and PSNR against the original F(dense) + G(density) the way the paper's "
        "arrows print (sampling: Depth L1 better, PSNR worse; loss: both worse; keyframe: both better)",
        _strategy_claim,
    ),
    annotate=_strategy_arrows,
)

# ---------------------------------------------------------------------------------------- the runtimes


def _map_time_claim(cells: Cells) -> bool | None:
    ours, nice = _value(cells, "Explicit Hybrid Encoding 1x2", "avg"), _value(cells, "NICE-SLAM* 3x32", "avg")
    return None if ours is None or nice is None else 3.0 * ours <= nice


MAP_TIME = TableSpec(
    "map-time",
    "map_time",
    (
        Row("NICE-SLAM* 3x32", None, dataset=SCANNET),
        Row(
            "Explicit Hybrid Encoding 1x2",
            {
                "field": {"type": "explicit", "feature_dim": 2},
                "renderer": {"type": "sdf_direct"},
                "poses": {"source": "gt"},
            },
            run="explicit-1x2",
            dataset=SCANNET,
            metric="mapping_ms",
        ),
    ),
    # by sequence: a column's source is its sequence's slug ("" for the average); ms -> s
    (*(Column(slug[5:], slug[5:], slug, scale=1e-3) for slug, _ in SCANNET.sequences), Column("avg", "Avg.", "", 1e-3)),
    Claim(
        "the explicit hybrid encoding updates its map about 3x faster than NICE-SLAM (its average is at most a "
        "third of NICE-SLAM's printed one)",
        _map_time_claim,
    ),
    by_sequence=True,
    dataset=SCANNET,
)

# the paper's column "w" is whiteroom (slug wr)
_HYBRID_TIME_COLUMNS = (
    ("br", "br"),
    ("ck", "ck"),
    ("gr", "gr"),
    ("gwr", "gwr"),
    ("ma", "ma"),
    ("tg", "tg"),
    ("w", "wr"),
)


def _hybrid_time_claim(cells: Cells) -> bool | None:
    for timing in ("Tracking", "Mapping"):
        dense, hashed = (
            _value(cells, f"{timing} / Dense+Tri 2x8", "avg"),
            _value(cells, f"{timing} / Hash+Tri 2x8", "avg"),
        )
        if dense is None or hashed is None:
            return None
        if hashed >= dense:
            return False
    return True


HYBRID_TIME = TableSpec(
    "hybrid-time",
    "hybrid_time",
    tuple(
        Row(
            f"{timing} / {FIELD_LABELS[f]} 2x8",
            _hybrid(f, 2, 8),
            run=f"{_slug(f)}-2x8",  # the compute and acc tables' Dense+Tri 2x8 run
            metric=f"{timing.lower()}_ms",
        )
        for timing in ("Tracking", "Mapping")
        for f in ("dense+tri", "hash+tri")
    ),
    (*(Column(k, k, slug, precision=0) for k, slug in _HYBRID_TIME_COLUMNS), Column("avg", "Avg.", "", precision=0)),
    Claim("Hash+Tri tracks and maps faster than Dense+Tri on average", _hybrid_time_claim),
    by_sequence=True,
    dataset=NEURALRGBD,
)

# ------------------------------------------------------------------------------------------ trade-off

TRADEOFF_PAIR = ("hash+tri:2x2", "dense+tri:2x2")  # the saving is the hash-based one's against the dense-based one
TRADEOFF_ROW = "Hash-based hybrid vs Dense+Tri"


def _tradeoff_name(variant: str) -> str:
    field_type, levels, dims = parse_variant(variant)
    return f"Hybrid({FIELD_LABELS[field_type]}) {levels}x{dims}"


def tradeoff_derived(cells: Cells) -> dict[str, float | None]:
    """The published trade-off row from the variant rows: the model-size saving (%) of the hash-based
    hybrid against the dense-based one at the same levels x dims, and its ATE increase (mm)."""
    hashed, dense = (_tradeoff_name(v) for v in TRADEOFF_PAIR)
    size_h, size_d = _value(cells, hashed, "model_mb"), _value(cells, dense, "model_mb")
    ate_h, ate_d = _value(cells, hashed, "ate_cm"), _value(cells, dense, "ate_cm")
    saving = None if size_h is None or not size_d else 100.0 * (1.0 - size_h / size_d)
    increase = None if ate_h is None or ate_d is None else 10.0 * (ate_h - ate_d)
    return {"memory_saving_percent": saving, "ate_increase_mm": increase}


def _tradeoff_claim(cells: Cells) -> bool | None:
    derived = cells.get(TRADEOFF_ROW) or tradeoff_derived(cells)
    saving, increase = derived.get("memory_saving_percent"), derived.get("ate_increase_mm")
    return None if saving is None or increase is None else saving >= 50.0 and increase <= 5.0


TRADEOFF = TableSpec(
    "tradeoff",
    "tradeoff",
    tuple(
        Row(_tradeoff_name(v), _hybrid(*parse_variant(v)), run=_slug(v.replace(":", "-"))) for v in TRADEOFF_VARIANTS
    ),
    (
        Column("model_mb", "Model[MB]", "model_mb"),
        Column("peak_memory_mb", "Peak mem[MB]", "peak_memory_mb", precision=0),
        Column("ate_cm", "ATE[cm]", "ate_cm"),
        Column("procedural_psnr", "PSNR[dB]", "procedural_psnr", direction="higher"),
        Column("procedural_depth_l1_cm", "Depth L1[cm]", "procedural_depth_l1_cm"),
        Column("mapping_ms", "Mapping[ms]", "mapping_ms", precision=0),
    ),
    derived_row=TRADEOFF_ROW,
    derived=tradeoff_derived,
    derived_columns=(
        Column("memory_saving_percent", "Model saving[%]", "", direction="higher"),
        Column("ate_increase_mm", "ATE increase[mm]", ""),
    ),
    claim=Claim(
        "a hash-based hybrid saves at least half of the dense-based hybrid's model size for at most 5 mm more "
        "ATE (the paper: 87.93 % for 1 mm)",
        _tradeoff_claim,
    ),
    dataset=NEURALRGBD,
)

TABLES: dict[str, TableSpec] = {
    t.command: t for t in (TABLE2, TABLE3, TABLE4, SOTA, COMPUTE, ACC, STRATEGY, MAP_TIME, HYBRID_TIME, TRADEOFF)
}

__all__ = [
    "NEURALRGBD",
    "REPLICA",
    "SCANNET",
    "STRATEGY_VARIANTS",
    "TABLES",
    "Cells",
    "Claim",
    "Column",
    "Dataset",
    "Row",
    "TableSpec",
    "strategy_directions",
    "tradeoff_derived",
]
