"""StackedAdam: a member's bits depend on its own parameters, gradients and step count alone.

Members of one stack may be at different step counts (a resumed seed beside a fresh one) or
masked out; the fused kernel runs on parameters whose per-member size is a multiple of
``FUSED_ALIGN`` and the elementwise ops on the others (sizes 1 and 7 below).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from uavsearch.agents.optim import FUSED_ALIGN, StackedAdam

# per-member shapes of a critic / actor layer: weights, 64-wide biases, an output bias of 1 or 7
SHAPES = ((13, 64), (1, 64), (64, 7), (1, 7), (1, 1))


def _params(members: int, seed: int) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(members, *s, generator=g).requires_grad_() for s in SHAPES]


def _grads(members: int, steps: int, seed: int) -> list[list[torch.Tensor]]:
    g = torch.Generator().manual_seed(seed)
    return [[1e-2 * torch.randn(members, *s, generator=g) for s in SHAPES] for _ in range(steps)]


def _pick(tensors: list[torch.Tensor], members: list[int]) -> list[torch.Tensor]:
    index = torch.tensor(members)
    return [t.detach().index_select(0, index).clone().requires_grad_() for t in tensors]


def test_both_kernels_are_used():
    opt = StackedAdam(_params(2, 0), lr=1e-3)
    sizes = [int(np.prod(s)) for s in SHAPES]
    assert [sizes[i] for i in opt.fused] == [n for n in sizes if n % FUSED_ALIGN == 0] != []
    assert [sizes[i] for i in opt.loop] == [7, 1]


@pytest.mark.parametrize("members", [2, 5, 12])
def test_member_bits_do_not_depend_on_the_other_members(members: int):
    """A stack of M members == each subset of them stepped as its own stack, bit for bit,
    with members at different step counts and some masked out in some steps."""
    params, grads = _params(members, 1), _grads(members, 6, 2)
    rng = np.random.default_rng(members)
    # step 0: everyone; then member j sits out every third step from its own offset
    masks = [np.array([i == 0 or (i + j) % 3 != 1 for j in range(members)]) for i in range(6)]
    stack = StackedAdam(params, lr=3e-3)
    subsets = [[0], [members - 1], sorted(rng.choice(members, members // 2 + 1, replace=False))]
    singles = [(list(map(int, sub)), _pick(params, list(map(int, sub)))) for sub in subsets]
    single_opts = [StackedAdam(p, lr=3e-3) for _, p in singles]
    for grad, mask in zip(grads, masks, strict=True):
        for p, g in zip(params, grad, strict=True):
            p.grad = g.clone()
        stack.step(mask)
        for (sub, ps), opt in zip(singles, single_opts, strict=True):
            for p, g in zip(ps, grad, strict=True):
                p.grad = g[sub].clone()
            opt.step(mask[sub])
    assert len(np.unique(stack.steps)) > 1  # the members really are at different steps
    for (sub, ps), opt in zip(singles, single_opts, strict=True):
        assert opt.steps.tolist() == stack.steps[sub].tolist()
        for mine, theirs in zip(_pick(params, sub), ps, strict=True):
            assert torch.equal(mine, theirs.detach())
        for mine, theirs in zip(stack.exp_avg_sq, opt.exp_avg_sq, strict=True):
            assert torch.equal(mine[sub], theirs)
        for mine, theirs in zip(stack.exp_avg, opt.exp_avg, strict=True):
            assert torch.equal(mine[sub], theirs)


def test_masked_members_keep_every_bit():
    params = _params(4, 3)
    before = [p.detach().clone() for p in params]
    opt = StackedAdam(params, lr=1e-2)
    for p, g in zip(params, _grads(4, 1, 4)[0], strict=True):
        p.grad = g
    opt.step(np.array([True, False, True, False]))
    assert opt.steps.tolist() == [1, 0, 1, 0]
    for p, b in zip(params, before, strict=True):
        assert torch.equal(p.detach()[[1, 3]], b[[1, 3]])
        assert not torch.equal(p.detach()[[0, 2]], b[[0, 2]])
    for m in opt.exp_avg:
        assert not m[[1, 3]].any()


def test_equals_torch_adam():
    """One member: bit for bit torch's fused Adam on the fused parameters, to float rounding
    on the others."""
    params = _params(1, 5)
    ref = [p.detach().clone().requires_grad_() for p in params]
    mine, theirs = StackedAdam(params, lr=1e-3), torch.optim.Adam(ref, lr=1e-3, fused=True)
    for grad in _grads(1, 5, 6):
        for p, q, g in zip(params, ref, grad, strict=True):
            p.grad, q.grad = g.clone(), g.clone()
        mine.step()
        theirs.step()
    for i, (p, q) in enumerate(zip(params, ref, strict=True)):
        if i in mine.fused:
            assert torch.equal(p, q)
        else:
            torch.testing.assert_close(p, q, rtol=1e-6, atol=1e-7)
