"""Ranking as pure functions, on hand-made numbers and on the paper's Table 3 (lab leaderboard)."""

from __future__ import annotations

from datetime import datetime

from server import ranking
from engine.labels import Labels
from server.boards.build import labels_of
from server.boards.exports import to_csv, to_latex
from server.ranking import RankColumn
from server.schemas import (
    LeaderboardCell,
    LeaderboardOut,
    LeaderboardRow,
    MethodInfo,
    MethodLabels,
    MetricOut,
    PublishedCell,
    PublishedRowOut,
)


def test_mean_over_sequences_needs_every_sequence():
    per_seq = [{"ate": 1.0, "psnr": 20.0, "acc": None}, {"ate": 3.0, "psnr": float("nan"), "acc": None}]
    assert ranking.mean_over_sequences(per_seq, ["ate", "psnr", "acc"]) == {"ate": 2.0, "psnr": None, "acc": None}
    assert ranking.mean_over_sequences([], ["ate"]) == {"ate": None}


def test_ranks_follow_direction_ties_share_and_skip():
    assert ranking.rank_values([2.0, 1.0, 1.0, 3.0, None], "lower", 2) == [3, 1, 1, 4, None]
    assert ranking.rank_values([2.0, 1.0, 1.0, 3.0, None], "higher", 2) == [2, 3, 3, 1, None]
    # equal at display precision = a tie (1.004 and 1.001 both show as 1.00)
    assert ranking.rank_values([1.004, 1.001, 0.99], "lower", 2) == [2, 2, 1]
    assert ranking.rank_values([293.4, 288.4, 289.6], "lower", 0) == [3, 1, 2]
    assert ranking.rank_values([288.6, 289.4], "lower", 0) == [1, 1]  # both show as 289


def test_marks_respect_the_columns_marked_ranks():
    cols = [RankColumn("a", "lower", 2, marked_ranks=2), RankColumn("b", "lower", 2, marked_ranks=3)]
    assert ranking.marks({"a": 3, "b": 3}, cols) == {"a": None, "b": "third"}
    assert ranking.marks({"a": 1, "b": None}, cols) == {"a": "best", "b": None}


def test_top_marks_count_marked_places_then_firsts():
    cols = [RankColumn(k, "lower", 0, 2) for k in "abc"]
    table = [
        {"a": 1, "b": 1, "c": 5},  # 2 marked, 2 firsts
        {"a": 2, "b": 2, "c": 2},  # 3 marked -> top
        {"a": 3, "b": 3, "c": 1},  # 1 marked
        {"a": 2, "b": 2, "c": 2},  # same as row 1: shares its mark
        {"a": 4, "b": 4, "c": 4},
    ]  # nothing marked -> no mark
    assert ranking.top_marks(table, cols) == [3, 1, 4, 1, None]
    assert ranking.top_marks(table, cols, n=2) == [None, 1, None, 1, None]


# The paper's Table 3: G, F, Acc, Comp, Comp%, ATE, PSNR, Depth L1, tracking ms, mapping ms.
TABLE3 = [
    ("direct", "MLP", 11.95, 8.36, 76.82, 14.41, 24.20, 3.12, 293, 421),
    ("direct", "Dense", 1.65, 5.62, 83.93, 1.37, 27.88, 1.50, 288, 286),
    ("direct", "Sparse", 1.76, 5.66, 83.61, 1.40, 28.23, 1.65, 197, 300),
    ("direct", "Tri.", 1.69, 5.64, 83.60, 1.42, 27.52, 1.80, 352, 820),
    ("direct", "Fact.", 1.69, 5.60, 83.69, 1.50, 27.52, 1.74, 419, 911),
    ("density", "MLP", 9.64, 9.92, 72.22, 24.58, 23.51, 7.01, 250, 419),
    ("density", "Dense", 1.60, 5.58, 84.01, 1.31, 27.77, 4.42, 253, 585),
    ("density", "Sparse", 1.69, 5.65, 83.72, 1.40, 28.10, 4.45, 207, 310),
    ("density", "Tri.", 1.80, 5.59, 83.82, 1.49, 27.55, 4.51, 376, 829),
    ("density", "Fact.", 1.75, 5.60, 83.73, 1.55, 27.54, 4.48, 414, 897),
    ("surface", "MLP", 30.44, 24.28, 20.21, 44.68, 17.13, 98.24, 342, 585),
    ("surface", "Dense", 32.83, 20.71, 42.28, 135.39, 16.21, 176.15, 418, 669),
    ("surface", "Sparse", 48.22, 25.73, 30.73, 176.68, 16.49, 174.94, 258, 359),
    ("surface", "Tri.", 30.28, 18.06, 41.77, 87.71, 16.05, 180.68, 490, 897),
    ("surface", "Fact.", 30.75, 20.45, 31.31, 85.63, 16.43, 168.81, 584, 1009),
]
LAB = [
    RankColumn("acc", "lower", 2),
    RankColumn("comp", "lower", 2),
    RankColumn("comp_ratio", "higher", 2),
    RankColumn("ate", "lower", 2),
    RankColumn("psnr", "higher", 2),
    RankColumn("depth_l1", "lower", 2),
    RankColumn("tracking", "lower", 0),
    RankColumn("mapping", "lower", 0),
]


def test_reproduces_the_marks_and_top5_of_the_papers_table3():
    rows = [dict(zip([c.key for c in LAB], r[2:])) for r in TABLE3]
    ranks = ranking.rank_table(rows, LAB)
    marks = [ranking.marks(r, LAB) for r in ranks]
    names = [f"{g}/{f}" for g, f, *_ in TABLE3]
    best = {c.key: [n for n, m in zip(names, marks) if m[c.key] == "best"] for c in LAB}
    second = {c.key: [n for n, m in zip(names, marks) if m[c.key] == "second"] for c in LAB}
    assert best == {
        "acc": ["density/Dense"],
        "comp": ["density/Dense"],
        "comp_ratio": ["density/Dense"],
        "ate": ["density/Dense"],
        "psnr": ["direct/Sparse"],
        "depth_l1": ["direct/Dense"],
        "tracking": ["direct/Sparse"],
        "mapping": ["direct/Dense"],
    }
    assert second == {
        "acc": ["direct/Dense"],
        "comp": ["density/Tri."],
        "comp_ratio": ["direct/Dense"],
        "ate": ["direct/Dense"],
        "psnr": ["density/Sparse"],
        "depth_l1": ["direct/Sparse"],
        "tracking": ["density/Sparse"],
        "mapping": ["direct/Sparse"],
    }
    tops = dict(zip(names, ranking.top_marks(ranks, LAB)))
    # the superscripts 1-5 of the paper: Dense^1, Dense^2 (density), Sparse^3, Sparse^4 (density), Tri.^5
    assert {n: t for n, t in tops.items() if t} == {
        "direct/Dense": 1,
        "density/Dense": 2,
        "direct/Sparse": 3,
        "density/Sparse": 4,
        "density/Tri.": 5,
    }


def _board() -> LeaderboardOut:
    cols = [
        MetricOut(
            key="ate_cm", label="ATE", unit="cm", direction="lower", precision=2, group="Targets", marked_ranks=3
        ),
        MetricOut(
            key="comp_ratio",
            label="Comp.",
            unit="%",
            direction="higher",
            precision=2,
            group="Indicators",
            marked_ranks=2,
        ),
    ]

    def row(run_id, name, renderer, ate, comp, marks, top):
        cells = {
            "ate_cm": LeaderboardCell(value=ate, rank=None, mark=marks[0]),
            "comp_ratio": LeaderboardCell(value=comp, rank=None, mark=marks[1]),
        }
        return LeaderboardRow(
            run_id=run_id,
            run_ids=[run_id],
            submission_id=run_id,
            method_name=name,
            kind="engine",
            labels=MethodLabels(renderer=renderer, representation=name, structure="-"),
            top_mark=top,
            cells=cells,
            per_sequence={},
            diverged=[],
            created_at=datetime(2024, 1, 1),
        )

    rows = [
        row(1, "Dense", "SDF(direct)", 1.234, 83.9, ("best", "second"), 1),
        row(2, "Tri_plane & co", "SDF(direct)", 2.0, None, ("third", None), None),
        row(3, "MLP", "SDF(density)", 3.5, 90.0, (None, "best"), 2),
    ]
    # who made row 1, as a public row names them (an anonymous row has no submitter and no authors)
    method = MethodInfo(authors="A. One, B. Two", paper_url="https://arxiv.org/abs/2403.19473")
    rows[0] = rows[0].model_copy(update={"submitter": "ann", "method": method})
    # row 1 is two runs of one config: the mean and its spread
    rows[0].run_ids, rows[0].n = [1, 4], 2
    rows[0].cells["ate_cm"].spread = 0.021
    printed = PublishedRowOut(
        table="Table 4",
        row="SDF(direct) / Dense",
        labels=MethodLabels(renderer="SDF(direct)", representation="Dense", structure="Coupled(base)", dims="2x2"),
        cells={"ate_cm": PublishedCell(value=1.96)},
    )
    return LeaderboardOut(scenario="demo", sequence=None, columns=cols, rows=rows, published=[printed])


def test_csv_of_known_rows():
    assert to_csv(_board()) == (
        "source,run_id,run_ids,n,method,kind,renderer,representation,structure,dims,ate_cm,comp_ratio,ate_cm_sd,"
        "comp_ratio_sd,top_mark,track,official,unofficial_reasons,published_row,protocol,hardware,plugins,failed,"
        "submitter,authors,paper_url,code_url\n"
        'measured,1,1;4,2,Dense,engine,SDF(direct),Dense,-,-,1.23,83.90,0.02,,1,paper,yes,,,,,,,ann,"A. One, B. Two",'
        "https://arxiv.org/abs/2403.19473,\n"
        "measured,2,2,1,Tri_plane & co,engine,SDF(direct),Tri_plane & co,-,-,2.00,,,,,paper,yes,,,,,,,,,,\n"
        "measured,3,3,1,MLP,engine,SDF(density),MLP,-,-,3.50,90.00,,,2,paper,yes,,,,,,,,,,\n"
        "paper,,,,Table 4: SDF(direct) / Dense,paper,SDF(direct),Dense,Coupled(base),2x2,1.96,,,,,paper,,,,,,,,,,,\n"
    )


def test_latex_of_known_rows_in_the_papers_style():
    assert to_latex(_board()) == "\n".join(
        [
            r"% \usepackage{booktabs,multirow,graphicx,xcolor}",
            r"\begin{tabular}{cccc}",
            r"\toprule",
            r"\multirow{2}{*}{$\mathcal{G}$} & \multirow{2}{*}{$\mathcal{F}$} & \multicolumn{1}{c}{Targets} & "
            r"\multicolumn{1}{c}{Indicators}\\",
            r"\cmidrule(lr){3-3}",
            r"\cmidrule(lr){4-4}",
            r" & & ATE{[}cm{]}$\downarrow$ & Comp.{[}$\%${]}$\uparrow$ \\",
            r"\hline",
            r"\multirow{2}{*}{\rotatebox{90}{SDF(direct)}}",
            r" & Dense$^{1}$ ($n=2$) & \textbf{1.23{\scriptsize$\pm$0.02}} & \textcolor{blue}{\textbf{83.90}} \\",
            r" & Tri\_plane \& co & \underline{2.00} & - \\",
            r"\hline",
            r"\multirow{1}{*}{\rotatebox{90}{SDF(density)}}",
            r" & MLP$^{2}$ & 3.50 & \textbf{90.00} \\",
            r"\hline",
            r"\multirow{1}{*}{\rotatebox{90}{paper}}",
            r" & SDF(direct) / Dense & 1.96 & - \\",
            r"\bottomrule",
            r"\multicolumn{4}{l}{\footnotesize Track: paper. Evaluation protocol: paper. $\pm$: sample standard "
            r"deviation over the row's $n$ runs. paper: the values the paper prints, with its marks.} \\",
            r"\end{tabular}",
            "% run 1 (Dense): submitter: ann; authors: A. One, B. Two; paper_url: https://arxiv.org/abs/2403.19473; "
            "runs: 1, 4",
            "",
        ]
    )


def test_configs_are_labelled_as_in_the_papers_tables():
    def labels(field_type: str, renderer_type: str, **field) -> Labels | None:
        return labels_of({"field": {"type": field_type, **field}, "renderer": {"type": renderer_type}})

    assert labels("hash", "sdf_density", structure="decoupled", feature_dim=2, levels=2) == Labels(
        field="Sparse", renderer="SDF(density)", structure="Decoupled", dims="2x2"
    )
    assert labels("hash+tri", "sdf_direct").field == "Hash+Tri"  # type: ignore[union-attr]
    assert labels("dense+tri", "sdf_direct").field == "Dense+Tri"  # type: ignore[union-attr]
    assert labels("explicit", "sdf_direct").field == "Explicit"  # type: ignore[union-attr]
    # the pure MLP and Fact. name no structure: the paper's vocabulary (engine.labels) shows "-"
    assert labels("factorisation", "sdf_surface") == Labels(field="Fact.", renderer="SDF(surface)", structure="-")
    assert labels_of(None) is None  # external results carry no engine config
    # one order for every table: by G, then F, in the paper's order
    shuffled = [labels("mlp", "sdf_density"), labels("dense", "sdf_direct"), labels("mlp", "sdf_direct")]
    assert sorted(shuffled, key=lambda la: la.paper_order()) == [  # type: ignore[union-attr]
        labels("mlp", "sdf_direct"),
        labels("dense", "sdf_direct"),
        labels("mlp", "sdf_density"),
    ]


def test_ranks_compare_what_the_display_shows_even_next_to_a_half():
    """numpy rounds by scaling, which moves a value stored just below a half (2.675 is 2.67499...) across it;
    the ranking rounds as the display does, so values shown alike tie and values shown apart do not."""
    import numpy as np

    assert ranking.display_round(np.array([2.675, 0.125, 1.005, 2.665]), 2).tolist() == [2.67, 0.12, 1.0, 2.67]
    assert ranking.rank_values([2.675, 2.67, 2.68], "lower", 2) == [1, 1, 3]  # 2.675 shows as 2.67
    rng = np.random.default_rng(0)
    values = np.round(rng.uniform(0, 100, 5000), 3)  # many exact thousandths: halves at precision 2
    for precision in (0, 1, 2):
        shown = [float(f"{v:.{precision}f}") for v in values.tolist()]
        assert ranking.display_round(values, precision).tolist() == shown
