"""`nerfslam study init | tradeoff`: the paper's initialisation and trade-off studies, printed as tables."""

from __future__ import annotations

from pathlib import Path

from engine.cli import positive_int


def register(sub) -> None:
    """Add `study init` and `study tradeoff` to the `nerfslam` parser."""
    from engine import presets

    study = sub.add_parser("study", help="the paper's studies on any dataset, printed as tables")
    kinds = study.add_subparsers(dest="study", required=True, metavar="STUDY")

    def common(parser) -> None:
        parser.add_argument("--dataset", type=Path, required=True, help="the sequence folder (any supported format)")
        parser.add_argument(
            "--preset", choices=presets.names(), help="the config every row starts from (default: paper)"
        )
        parser.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override one key of that config, e.g. --set field.fine_cell_m=0.06 (repeatable)",
        )

    init = kinds.add_parser("init", help="Table 2: every F x structure fitted to one posed frame")
    common(init)
    init.add_argument("--iters", type=positive_int, default=500, help="optimisation steps (default 500)")
    init.add_argument("--frame", type=int, default=0, help="the posed frame to fit (default 0)")
    init.set_defaults(func=run_init)

    tradeoff = kinds.add_parser("tradeoff", help="model size and memory vs ATE / PSNR / Depth L1 of the hybrids")
    common(tradeoff)
    tradeoff.add_argument(
        "--variant",
        dest="variants",
        action="append",
        metavar="TYPE:LEVELSxDIM",
        help=f"a hybrid to run, e.g. hash+tri:16x2 (repeatable; default: {', '.join(presets.TRADEOFF_VARIANTS)})",
    )
    tradeoff.set_defaults(func=run_tradeoff)


def run_init(args) -> int:
    from engine.data import open_sequence
    from engine.studies import base_config, init_study, init_table

    base = base_config(args.preset, args.overrides)
    sequence = open_sequence(args.dataset)
    print(f"{sequence.name}: frame {args.frame}, {args.iters} steps, G = {base.config({}).renderer.type}")
    print(init_table(init_study(sequence, base, args.iters, args.frame)))
    print("PSNR / Depth L1: mean over the last 10 % of the steps of the training batches")
    return 0


def run_tradeoff(args) -> int:
    from engine.data import open_sequence
    from engine.presets import TRADEOFF_VARIANTS
    from engine.studies import base_config, tradeoff_study, tradeoff_table

    base = base_config(args.preset, args.overrides)
    sequence = open_sequence(args.dataset)  # fails early on a bad dataset, before any run
    variants = args.variants or list(TRADEOFF_VARIANTS)
    print(f"{sequence.name}: {len(variants)} hybrid variants, G = {base.config({}).renderer.type}")
    print(tradeoff_table(tradeoff_study(args.dataset, base, variants)))
    print("PSNR / Depth L1: procedural means over the mapping iterations; peak memory: per run")
    return 0
