"""`nerfslam paper TABLE`: one subcommand per quantitative table of the paper (docs/paper.md).

Each runs that table's rows (engine.paper.tables) on the paper's sequences, or with `--synthetic` on
synthetic stand-ins, and prints the table in the paper's layout with every cell as ours / published /
difference, checks the table's claim, and writes TABLE.csv, TABLE.tex and TABLE.json into `--out`.
`table1` prints the F x G taxonomy (the paper's Table 1) with each formula's parameters under the preset.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from engine.cli import positive_int

DEFAULT_OUT = Path("paper-results")


def _size(text: str) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 160x120, got {text!r}") from None
    if width < 8 or height < 8:
        raise argparse.ArgumentTypeError(f"width and height must be at least 8, got {text!r}")
    return width, height


def register(sub) -> None:
    """Add `paper` and its table subcommands to the `nerfslam` parser."""
    from engine import presets
    from engine.paper.tables import TABLES

    paper = sub.add_parser("paper", help="the paper's tables, each run here and printed beside the published one")
    tables = paper.add_subparsers(dest="table", required=True, metavar="TABLE")

    table1 = tables.add_parser("table1", help="Table 1: the F x G taxonomy with each formula's parameters")
    table1.add_argument("--preset", choices=presets.names(), default="paper", help="whose parameters (default paper)")
    table1.add_argument("--out", type=Path, help="also write table1.csv, table1.tex and table1.json here")
    table1.set_defaults(func=run_table1)

    for command, spec in TABLES.items():
        published = spec.published
        parser = tables.add_parser(command, help=f"{published.label}: {published.title}")
        parser.add_argument(
            "--dataset-root",
            dest="roots",
            type=Path,
            action="append",
            default=[],
            metavar="DIR",
            help="a folder holding the paper's sequences, searched by folder name (repeatable; default ./datasets)",
        )
        parser.add_argument(
            "--synthetic",
            action="store_true",
            help="run the rows on synthetic stand-ins (engine.data.synthetic) instead of the paper's sequences",
        )
        parser.add_argument("--synthetic-frames", type=positive_int, default=60, metavar="N", help="default 60")
        parser.add_argument("--synthetic-size", type=_size, default=(160, 120), metavar="WxH", help="default 160x120")
        parser.add_argument(
            "--synthetic-sequences", type=positive_int, default=1, metavar="N", help="stand-ins per dataset (default 1)"
        )
        parser.add_argument("--preset", choices=presets.names(), default="paper", help="default paper")
        parser.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override one key in every row whose config has it, e.g. --set tracking.iters=10 (repeatable)",
        )
        parser.add_argument(
            "--out", type=Path, help=f"results, per-run folders and the table files (default {DEFAULT_OUT}/{command})"
        )
        parser.add_argument(
            "--row",
            dest="rows",
            action="append",
            default=[],
            metavar="NAME",
            help="run only this row, as the table names it, e.g. --row Original (repeatable; default every row; "
            "the others print without ours)",
        )
        parser.add_argument("--resume", action="store_true", help="keep the finished runs found in --out")
        parser.add_argument("--jobs", type=positive_int, default=1, help="runs at once, one process each (default 1)")
        parser.add_argument(
            "--via", metavar="URL", help="submit the rows to a nerfslam service instead of running here"
        )
        parser.add_argument("--token", default=None, help="the service token for --via (default $NERFSLAM_TOKEN)")
        parser.add_argument(
            "--eval-samples", type=positive_int, default=None, metavar="N", help="surface samples for Acc / Comp"
        )
        parser.set_defaults(func=run_table, spec=command)


def run_table(args) -> int:
    from engine.errors import UserError
    from engine.paper import report as reports
    from engine.paper.runner import (
        SequenceRef,
        Task,
        check_overrides,
        find_sequences,
        row_config,
        run_tasks,
        synthetic_sequences,
    )
    from engine.paper.tables import TABLES
    from engine.pipeline import DEFAULT_EVAL_SAMPLES

    spec = TABLES[args.spec]
    out: Path = args.out or DEFAULT_OUT / spec.command
    if args.via and args.synthetic:
        raise UserError("--via runs the rows on the service's scenarios; --synthetic runs them here: choose one")
    check_overrides(spec.rows, args.preset, args.overrides)
    names = [r.name for r in spec.rows if r.layer is not None]
    unknown = [n for n in args.rows if n not in names]
    if unknown:
        raise UserError(
            f"--row {unknown[0]!r}: not a row of {spec.command} that runs here; its rows: {', '.join(names)}"
        )
    ran = [r for r in spec.rows if r.layer is not None and (not args.rows or r.name in args.rows)]
    needed: dict = {}
    for row in ran:
        dataset = spec.row_dataset(row)
        slugs = row.slugs or tuple(slug for slug, _ in dataset.sequences)
        needed[dataset] = tuple(dict.fromkeys([*needed.get(dataset, ()), *slugs]))

    if args.synthetic:
        stand_ins = synthetic_sequences(
            needed, out / "synthetic", args.synthetic_frames, args.synthetic_size, args.synthetic_sequences
        )
        sequences_of = lambda row: stand_ins[spec.row_dataset(row)]  # noqa: E731
    else:
        if args.via:
            refs = {(d.name, s): SequenceRef(d, s, None) for d, slugs in needed.items() for s in slugs}
        else:
            refs = find_sequences(needed, args.roots)

        def sequences_of(row):
            dataset = spec.row_dataset(row)
            return [refs[(dataset.name, s)] for s in (row.slugs or tuple(slug for slug, _ in dataset.sequences))]

    tasks: dict[tuple[str, str], Task] = {}
    row_tasks: dict[str, list[Task]] = {}
    for row in ran:
        config = row_config(row, args.preset, args.overrides)
        for ref in sequences_of(row):
            key = (row.run, ref.slug)
            task = tasks.get(key) or Task(row.run, spec.kind, ref, config, out / "runs" / row.run / ref.slug)
            tasks[key] = task
            row_tasks.setdefault(row.name, []).append(task)

    header = _header(spec, args, needed, tasks)
    print("\n".join(header), flush=True)
    results = run_tasks(
        list(tasks.values()),
        resume=args.resume,
        jobs=args.jobs,
        protocol="symmetric" if args.synthetic else "paper",
        eval_samples=args.eval_samples or DEFAULT_EVAL_SAMPLES,
        via=args.via,
        token=args.token or os.environ.get("NERFSLAM_TOKEN"),
    )
    runs = {name: [(t.sequence.slug, results[t]) for t in ts] for name, ts in row_tasks.items()}
    report = reports.build(spec, runs, header, args.synthetic)
    failed = sorted({t.label for t, s in results.items() if s.get("status") == "failed"})
    if failed:
        report.notes.append(f"failed runs (their cells are '-'): {', '.join(failed)}")
    print()
    print(reports.text(report))
    files = reports.write(report, out)
    print(f"written: {', '.join(str(p) for p in files.values())}")
    return 1 if failed else 0


def _header(spec, args, needed, tasks) -> list[str]:
    published = spec.published
    number = f"Table {published.number}" if published.number else "Supplementary"
    lines = [f"{number} ({published.label}): {published.title}"]
    preset = f"preset {args.preset}" + (f", overrides {' '.join(args.overrides)}" if args.overrides else "")
    lines.append(preset)
    if args.synthetic:
        width, height = args.synthetic_size
        kinds = ", ".join(f"{d.title} -> synthetic {d.synthetic_kind}" for d in needed)
        lines.append(
            f"data: SYNTHETIC STAND-INS ({kinds}; {args.synthetic_frames} frames, {width}x{height}, "
            f"{args.synthetic_sequences} per dataset), not the paper's sequences; reconstruction scored symmetric"
        )
    else:
        where = f"the service at {args.via}" if args.via else "here"
        seqs = "; ".join(f"{d.title}: {', '.join(slugs)}" for d, slugs in needed.items())
        lines.append(f"data: the paper's sequences ({seqs}), run {where}")
    lines.append(
        f"{len(tasks)} runs ({len(spec.rows)} rows), {args.jobs} at once" + (", resuming" if args.resume else "")
    )
    return lines


# ------------------------------------------------------------------------------------------------- Table 1

# The paper's Table 1, as printed: each F and G with its formula (the text is the paper's, the parameters
# below it are the preset's config keys of that type)
FIELD_FORMULAS: dict[str, str] = {
    "mlp": "(g, h) = MLP(gamma(p))",
    "dense": "(g, h) = MLP(Phi_dense*(p), gamma(p))",
    "hash": "(g, h) = MLP(Phi_hash*(p), gamma(p))",
    "triplane": "(g, h) = MLP(Phi_tri*(p), gamma(p))",
    "factorisation": "(g, h) = MLP(Phi_fac*(p), gamma(p))",
}
FIELD_FAMILIES: dict[str, str] = {
    "mlp": "MLP",
    "dense": "Grid",
    "hash": "Grid",
    "triplane": "Decomposition",
    "factorisation": "Decomposition",
}
RENDERER_FORMULAS: dict[str, str] = {
    "sdf_direct": "w_i = sig(g_i / tr) * sig(-g_i / tr)",
    "sdf_density": "w_i = exp(-sum_{k<i} sigma_k) (1 - exp(-sigma_i)), sigma_i = beta * sig(-beta * g_i)",
    "sdf_surface": "w_i = alpha_i prod_{j<i} (1 - alpha_j), alpha_i = max((sig(g_i) - sig(g_i+1)) / sig(g_i), 0)",
}


def taxonomy(preset: str) -> list[dict]:
    """Table 1's rows: every F and G of engine.labels with its formula and its config parameters under the
    preset (nested keys such as learning rates left out)."""
    from engine.config import load_config
    from engine.labels import FIELD_LABELS, RENDERER_LABELS

    rows = []
    for field_type, formula in FIELD_FORMULAS.items():
        config = load_config(preset, layers=[{"field": {"type": field_type}}])
        params = {
            k: v for k, v in config.field.model_dump(mode="json").items() if k != "type" and not isinstance(v, dict)
        }
        rows.append(
            {"part": "F", "family": FIELD_FAMILIES[field_type], "type": field_type,
             "label": FIELD_LABELS[field_type], "formula": formula, "parameters": params}
        )  # fmt: skip
    for renderer_type, formula in RENDERER_FORMULAS.items():
        config = load_config(preset, layers=[{"renderer": {"type": renderer_type}}])
        params = {k: v for k, v in config.renderer.model_dump(mode="json").items() if k != "type"}
        params["truncation_m"] = config.truncation_m  # tr of SDF(direct); the SDF unit of every G
        rows.append(
            {"part": "G", "family": RENDERER_LABELS[renderer_type], "type": renderer_type,
             "label": RENDERER_LABELS[renderer_type], "formula": formula, "parameters": params}
        )  # fmt: skip
    return rows


def run_table1(args) -> int:
    import csv
    import io

    from engine.paper.report import tex_escape

    rows = taxonomy(args.preset)
    print(f"Table 1 (tab:representation): the selection of F_geo and G; parameters of preset {args.preset}")
    for part in ("F", "G"):
        print(f"\n{part}")
        for row in (r for r in rows if r["part"] == part):
            params = ", ".join(f"{k}={v}" for k, v in row["parameters"].items())
            print(f"  {row['family']:<14} {row['label']:<13} {row['formula']}")
            print(f"  {'':<14} {'':<13} [{row['type']}] {params}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        buffer = io.StringIO()
        writer = csv.writer(buffer)
        writer.writerow(["part", "family", "type", "label", "formula", "parameters"])
        for r in rows:
            writer.writerow([r["part"], r["family"], r["type"], r["label"], r["formula"], json.dumps(r["parameters"])])
        (args.out / "table1.csv").write_text(buffer.getvalue())
        (args.out / "table1.json").write_text(json.dumps({"preset": args.preset, "rows": rows}, indent=1))
        tex = [r"\begin{tabular}{lll}", r"\toprule", r"Part & Type & Formula \\", r"\midrule"]
        tex += [f"{r['part']} & {tex_escape(r['label'])} & \\texttt{{{tex_escape(r['formula'])}}} \\\\" for r in rows]
        tex += [r"\bottomrule", r"\end{tabular}"]
        (args.out / "table1.tex").write_text("\n".join(tex) + "\n")
        print(f"\nwritten: {args.out / 'table1.csv'}, {args.out / 'table1.tex'}, {args.out / 'table1.json'}")
    sys.stdout.flush()
    return 0
