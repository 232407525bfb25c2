"""Row gathers and row writes of [R, C] tables, done as one-dimensional operations where a row fits one
machine word (the grids' 2 float32 features per row are 8 bytes).

torch's index_select / index_copy_ along dim 0 of a 2-D tensor copy each row through a generic strided
loop; on the same memory viewed as a 1-D int64 tensor they run a vectorised gather, about 3x faster on
the CPU (docs/benchmarks.md). The bits are moved unchanged, so the values are identical.
"""

from __future__ import annotations

import torch

_WORDS = {2: torch.int16, 4: torch.int32, 8: torch.int64}


def _as_words(t: torch.Tensor) -> torch.Tensor | None:
    """The contiguous 2-D tensor t as a 1-D tensor of one integer word per row, or None if a row is no word."""
    word = _WORDS.get(t.shape[1] * t.element_size()) if t.dim() == 2 and t.is_contiguous() else None
    return None if word is None else t.view(word).view(-1)


def gather_rows(table: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """table.index_select(0, rows): [len(rows), C] from table [R, C] and int64 rows [M]."""
    words = _as_words(table)
    if words is None:
        return table.index_select(0, rows)
    return words.index_select(0, rows).view(table.dtype).view(-1, table.shape[1])


def write_rows_(table: torch.Tensor, rows: torch.Tensor, values: torch.Tensor) -> None:
    """table.index_copy_(0, rows, values) in place: values [len(rows), C] into the rows of table [R, C]."""
    words, value_words = _as_words(table), _as_words(values.contiguous())
    if words is None or value_words is None:
        table.index_copy_(0, rows, values)
    else:
        words.index_copy_(0, rows, value_words)
