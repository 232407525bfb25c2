"""Row gathers and writes through one-word views (engine/fields/rows.py) against index_select / index_copy_."""

import pytest
import torch

from engine.fields.rows import gather_rows, write_rows_


@pytest.mark.parametrize(
    "dtype, channels",
    [
        (torch.float32, 2),  # 8 bytes: int64 words (the grids' default)
        (torch.float32, 1),  # 4 bytes: int32 words
        (torch.float16, 1),  # 2 bytes: int16 words
        (torch.float64, 1),  # 8 bytes
        (torch.float32, 3),  # 12 bytes: no word, the 2-D operations
        (torch.int32, 2),
    ],
)
def test_gather_and_write_equal_the_two_dimensional_operations_bit_for_bit(dtype, channels):
    g = torch.Generator().manual_seed(0)
    table = (torch.randn(50, channels, generator=g) * 1e3).to(dtype)
    if dtype.is_floating_point:
        table[3, 0] = float("nan")  # NaNs and signed zeros must travel as their bits
        table[4, 0] = -0.0
    rows = torch.tensor([3, 4, 0, 49, 3, 17, 17, 8])
    gathered = gather_rows(table, rows)
    expected = table.index_select(0, rows)
    assert gathered.shape == expected.shape == (len(rows), channels) and gathered.dtype == dtype
    assert torch.equal(gathered.view(torch.uint8), expected.view(torch.uint8))

    unique = torch.tensor([0, 4, 9, 49])
    values = (torch.randn(len(unique), channels, generator=g) * 1e3).to(dtype)
    written, expected_table = table.clone(), table.clone()
    write_rows_(written, unique, values)
    expected_table.index_copy_(0, unique, values)
    assert torch.equal(written.view(torch.uint8), expected_table.view(torch.uint8))


def test_non_contiguous_tables_and_values_take_the_two_dimensional_operations():
    base = torch.arange(40.0).view(10, 4)
    table = base[:, ::2]  # two floats per row, but strided: no word view exists
    rows = torch.tensor([9, 0, 5])
    assert torch.equal(gather_rows(table, rows), table.index_select(0, rows))
    values = torch.tensor([[-1.0, -2.0, -3.0, -4.0], [-5.0, -6.0, -7.0, -8.0]])[:, ::2]
    write_rows_(table, torch.tensor([1, 7]), values)
    assert torch.equal(base[1], torch.tensor([-1.0, 5.0, -3.0, 7.0]))
    assert torch.equal(base[7], torch.tensor([-5.0, 29.0, -7.0, 31.0]))
    contiguous = torch.zeros(10, 2)
    write_rows_(contiguous, torch.tensor([2, 3]), values)  # strided values into a word table
    assert torch.equal(contiguous[2:4], torch.tensor([[-1.0, -3.0], [-5.0, -7.0]]))
