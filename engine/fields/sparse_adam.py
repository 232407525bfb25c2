"""A lazy ("sparse") Adam for the map: a grid row that no sample touched is not updated.

Parameters whose gradient is a sparse tensor (the grids' tables with `sparse_grad`, engine.fields.dense)
advance the moments and take a step only on the rows present in that gradient, and each row counts its
own steps, so the bias correction of a row that has been touched k times is 1 - beta^k, as if Adam had
run on that row alone. A dense gradient is an ordinary Adam step of the whole tensor with one step count.

Arithmetic: the same elementwise operations, in the same order and precision, as torch.optim.Adam's
default (single-tensor, non-capturable) path, applied to the gathered rows; the per-row bias corrections
are computed in double precision as Adam computes its scalar ones. So a row touched at every step follows
Adam bit for bit (tests/fields/test_sparse_adam.py), and an untouched row is left exactly as it was. The
difference from Adam is only for rows not touched at every step: Adam decays their moments and keeps
stepping them on the stale first moment; here they wait (docs/protocol.md).
"""

from __future__ import annotations

import torch

from engine.fields.rows import gather_rows, write_rows_


class SparseAdam(torch.optim.Optimizer):
    """Adam (no weight decay, no amsgrad) with lazy per-row updates for sparse gradients."""

    def __init__(self, params, lr: float = 1e-3, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        if not lr > 0.0:
            raise ValueError(f"lr must be positive, got {lr}")
        if not (0.0 <= betas[0] < 1.0 and 0.0 <= betas[1] < 1.0):
            raise ValueError(f"betas must lie in [0, 1), got {betas}")
        if not eps >= 0.0:
            raise ValueError(f"eps must not be negative, got {eps}")
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps})

    @torch.no_grad()
    def step(self, closure=None):
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            beta1, beta2 = group["betas"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                    state["step"] = 0  # dense steps; sparse rows count in row_steps
                if p.grad.is_sparse:
                    self._sparse_step(p, state, group["lr"], beta1, beta2, group["eps"])
                else:
                    self._dense_step(p, state, group["lr"], beta1, beta2, group["eps"])
        return loss

    @staticmethod
    def _dense_step(p, state, lr, beta1, beta2, eps) -> None:
        grad, exp_avg, exp_avg_sq = p.grad, state["exp_avg"], state["exp_avg_sq"]
        state["step"] += 1
        exp_avg.lerp_(grad, 1 - beta1)
        exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        step_size = lr / (1 - beta1 ** state["step"])
        denom = (exp_avg_sq.sqrt() / (1 - beta2 ** state["step"]) ** 0.5).add_(eps)
        p.addcdiv_(exp_avg, denom, value=-step_size)

    @staticmethod
    def _sparse_step(p, state, lr, beta1, beta2, eps) -> None:
        grad = p.grad
        if grad.sparse_dim() != 1:
            raise ValueError("SparseAdam: a sparse gradient must be sparse in its first dimension (rows) only")
        rows, values = grad._indices()[0], grad._values()
        # The grids hand over sorted unique rows, but autograd's accumulation drops the coalesced flag;
        # checking the order is O(rows), coalescing sorts.
        if not grad.is_coalesced() and len(rows) > 1 and not bool((rows[1:] > rows[:-1]).all()):
            grad = grad.coalesce()
            rows, values = grad.indices()[0], grad.values()
        if "row_steps" not in state:
            state["row_steps"] = torch.zeros(p.shape[0], dtype=torch.int32, device=p.device)
        steps = state["row_steps"].index_select(0, rows) + 1
        state["row_steps"].index_copy_(0, rows, steps)
        trailing = (-1,) + (1,) * (p.dim() - 1)  # broadcast one value per row
        exp_avg = gather_rows(state["exp_avg"], rows).lerp_(values, 1 - beta1)
        exp_avg_sq = gather_rows(state["exp_avg_sq"], rows).mul_(beta2).addcmul_(values, values, value=1 - beta2)
        write_rows_(state["exp_avg"], rows, exp_avg)
        write_rows_(state["exp_avg_sq"], rows, exp_avg_sq)
        # No row has more steps than this parameter has had sparse steps.
        state["max_row_step"] = state.get("max_row_step", 0) + 1
        table = _corrections(state, state["max_row_step"], lr, beta1, beta2, p)
        step_size, bc2_sqrt = (t.view(trailing) for t in table.index_select(1, steps - 1))
        denom = (exp_avg_sq.sqrt() / bc2_sqrt).add_(eps)
        # addcdiv(p, m, d, value=-s) computes p + (-s * m) / d
        write_rows_(p, rows, gather_rows(p, rows) + (-step_size * exp_avg) / denom)


def _corrections(state: dict, steps: int, lr: float, beta1: float, beta2: float, p: torch.Tensor) -> torch.Tensor:
    """[2, >= steps]: Adam's step size lr / (1 - beta1^k) and sqrt(1 - beta2^k) for k = 1, 2, ..., computed
    with Python floats exactly as torch.optim.Adam computes them, then cast to the parameter's precision
    as Adam's kernels cast their scalar arguments. Cached per parameter, extended by doubling."""
    key = (lr, beta1, beta2)
    table = state.get("corrections")
    if table is None or state.get("corrections_key") != key or table.shape[1] < steps:
        size = max(steps, 2 * (table.shape[1] if table is not None else 64))
        values = [
            [lr / (1 - beta1**k) for k in range(1, size + 1)],
            [(1 - beta2**k) ** 0.5 for k in range(1, size + 1)],
        ]
        table = torch.tensor(values, dtype=torch.float64).to(device=p.device, dtype=p.dtype)
        state["corrections"], state["corrections_key"] = table, key
    return table
