"""The lazy SparseAdam against torch.optim.Adam, and the grids' sparse gradients against their dense ones."""

import pytest
import torch

from engine.fields.dense import DenseGrid
from engine.fields.hash import HashGrid
from engine.fields.sparse_adam import SparseAdam

EXTENT = torch.tensor([1.0, 0.5, 0.3], dtype=torch.float64)


def _sparse(rows: torch.Tensor, values: torch.Tensor, shape) -> torch.Tensor:
    return torch.sparse_coo_tensor(rows[None], values, shape, check_invariants=False).coalesce()


def test_rows_touched_every_step_follow_adam_bit_for_bit_and_untouched_rows_stay_put():
    gen = torch.Generator().manual_seed(0)
    init = torch.randn(40, 3, generator=gen)
    dense_p = torch.nn.Parameter(init[:10].clone())  # rows 0..9 of the sparse tensor, touched every step
    sparse_p = torch.nn.Parameter(init.clone())
    decoder_a = torch.nn.Parameter(torch.randn(5, generator=gen))
    decoder_b = torch.nn.Parameter(decoder_a.detach().clone())
    adam = torch.optim.Adam([{"params": [dense_p], "lr": 0.01}, {"params": [decoder_a], "lr": 0.003}])
    lazy = SparseAdam([{"params": [sparse_p], "lr": 0.01}, {"params": [decoder_b], "lr": 0.003}])
    for step in range(60):
        g = torch.randn(10, 3, generator=gen) * 10.0 ** (step % 5 - 2)
        g_decoder = torch.randn(5, generator=gen)
        dense_p.grad, decoder_a.grad = g.clone(), g_decoder.clone()
        sparse_p.grad, decoder_b.grad = _sparse(torch.arange(10), g, sparse_p.shape), g_decoder.clone()
        adam.step()
        lazy.step()
        # Identical operations in the same order and precision on the same values: equal, not close.
        assert torch.equal(sparse_p[:10], dense_p), f"step {step}"
        assert torch.equal(decoder_b, decoder_a), f"step {step}"
    assert torch.equal(sparse_p[10:], init[10:])  # never touched: bit-identical
    assert (lazy.state[sparse_p]["row_steps"] == torch.tensor([60] * 10 + [0] * 30, dtype=torch.int32)).all()


def test_a_row_touched_now_and_then_is_corrected_by_its_own_step_count():
    gen = torch.Generator().manual_seed(1)
    p = torch.nn.Parameter(torch.zeros(4, 2))
    alone = torch.nn.Parameter(torch.zeros(1, 2))
    lazy = SparseAdam([p], lr=0.1)
    adam = torch.optim.Adam([alone], lr=0.1)
    for step in range(12):
        g = torch.randn(2, 2, generator=gen)
        rows = torch.tensor([0, 3]) if step % 3 == 0 else torch.tensor([0, 1])
        p.grad = _sparse(rows, g, p.shape)
        lazy.step()
        if step % 3 == 0:  # row 3's own history: Adam on that row alone, stepped only when touched
            alone.grad = g[1:].clone()
            adam.step()
    assert torch.equal(p[3:], alone)
    assert lazy.state[p]["row_steps"].tolist() == [12, 8, 0, 4]
    assert torch.equal(p[2], torch.zeros(2))


def test_repeated_rows_in_an_uncoalesced_gradient_are_summed():
    p = torch.nn.Parameter(torch.ones(3, 1))
    q = torch.nn.Parameter(torch.ones(3, 1))
    a, b = SparseAdam([p], lr=0.5), torch.optim.Adam([q], lr=0.5)
    p.grad = torch.sparse_coo_tensor(torch.tensor([[1, 1, 1]]), torch.tensor([[1.0], [2.0], [-4.0]]), (3, 1))
    q.grad = torch.tensor([[0.0], [-1.0], [0.0]])
    a.step()
    b.step()
    assert torch.equal(p[1], q[1]) and torch.equal(p[0], torch.ones(1)) and torch.equal(p[2], torch.ones(1))


def test_bad_hyperparameters_are_refused():
    p = [torch.nn.Parameter(torch.zeros(1))]
    for kwargs in ({"lr": 0.0}, {"betas": (1.0, 0.9)}, {"eps": -1.0}):
        with pytest.raises(ValueError):
            SparseAdam(p, **kwargs)


@pytest.mark.parametrize("grid_class", [DenseGrid, HashGrid])
def test_sparse_table_gradients_equal_the_dense_ones_on_the_touched_rows(grid_class):
    kwargs = {"log2_table_size": 5} if grid_class is HashGrid else {}  # the hash grid's fine level is hashed
    grid = grid_class(EXTENT, [0.24, 0.05], 3, **kwargs)
    p_hat = torch.rand(300, 3, generator=torch.Generator().manual_seed(2))
    weights = torch.randn(300, grid.out_dim, generator=torch.Generator().manual_seed(3))
    (grid(p_hat) * weights).sum().backward()
    dense = [t.grad.clone() for t in grid.tables]
    grid.zero_grad(set_to_none=True)
    grid.sparse_grad = True
    (grid(p_hat) * weights).sum().backward()
    for table, expected in zip(grid.tables, dense):
        assert table.grad.is_sparse
        rows = table.grad._indices()[0]
        assert torch.equal(rows, torch.unique(rows))  # sorted and unique
        torch.testing.assert_close(table.grad.to_dense(), expected, rtol=1e-6, atol=1e-7)
        untouched = torch.ones(len(expected), dtype=torch.bool)
        untouched[rows] = False
        assert (expected[untouched] == 0).all()
