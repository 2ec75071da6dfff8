"""Adam over stacked parameters with a step count per member and a member mask.

Shapes: every parameter is [M, ...] with M stacked members (roles x seeds x agents). Seeds of one
stack may be at different progress (one resumed at update 900, one fresh), and a seed that does
not learn in an update must keep its parameters and moments bit-for-bit, so the bias
corrections are per member and masked members are left untouched.

The formula is torch.optim.Adam's (no weight decay, no amsgrad), per member j with step t_j:

    m <- lerp(m, g, 1 - beta1)                 v <- beta2 v + (1 - beta2) g^2
    p <- p - lr / (1 - beta1^t_j) * m / (sqrt(v) / sqrt(1 - beta2^t_j) + eps)

A seed's bits must not depend on the other seeds in the stack, so every element's result must
not depend on its position in the tensor. Two kernels are used, each on the parameters where
that holds:

- torch's fused Adam (``torch._fused_adam_``, one pass over p, g, m, v: 3 ms against 11-22 ms
  for the elementwise ops below on a 10-seed quick critic stack of 1M values) on the parameters whose per-member size is a multiple of
  ``FUSED_ALIGN`` elements. Its CPU kernel computes a vector body and a scalar tail that round
  differently, so an element's bits depend on whether it falls in the tail; with member
  segments a multiple of the vector width, a member's elements land on the same lanes whatever
  other members are in the call (checked bit for bit in tests/test_agents_optim.py). It takes
  one step count per tensor: members at different steps (or masked) are stepped per step count
  on gathered copies of their members.
- foreach/elementwise ops with per-member bias corrections on the others (per-member sizes such
  as 1 or 7: output biases).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

#: Per-member size (elements) that a parameter needs for the fused kernel: a multiple of the
#: widest CPU vector (AVX-512: 16 float32), so no member element falls in a scalar tail.
FUSED_ALIGN = 16


class StackedAdam:
    """Adam for parameters stacked over members; ``step(member_mask)`` steps only those members."""

    def __init__(
        self,
        params: Sequence[torch.Tensor],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        self.members = int(self.params[0].shape[0])
        if any(int(p.shape[0]) != self.members for p in self.params):
            raise ValueError("every parameter must have the same leading member dimension")
        self.lr, self.betas, self.eps = float(lr), betas, float(eps)
        self.steps = np.zeros(self.members, dtype=np.int64)  # Adam step count per member
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.contiguous_format) for p in params]
        self.exp_avg_sq = [
            torch.zeros_like(p, memory_format=torch.contiguous_format) for p in params
        ]
        per_member = [p[0].numel() for p in self.params]
        #: parameter indices stepped by the fused kernel / by the elementwise ops
        self.fused = [i for i, n in enumerate(per_member) if n % FUSED_ALIGN == 0]
        self.loop = [i for i, n in enumerate(per_member) if n % FUSED_ALIGN != 0]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    def _per_member(self, values: np.ndarray, like: torch.Tensor) -> torch.Tensor:
        """[M] float64 -> a tensor [M, 1, ...] broadcastable against ``like``."""
        t = torch.as_tensor(values, dtype=like.dtype).to(like.device, non_blocking=True)
        return t.view(-1, *([1] * (like.dim() - 1)))

    @torch.no_grad()
    def step(self, member_mask: np.ndarray | None = None) -> None:
        """One Adam step of the members in ``member_mask`` ([M] bool; None = all)."""
        if member_mask is None:
            member_mask = np.ones(self.members, dtype=bool)
        member_mask = np.asarray(member_mask, dtype=bool)
        if not member_mask.any():
            return
        steps = self.steps + member_mask  # t_j after this step
        grads = [
            p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params
        ]  # a member without gradient moves like one with g = 0 (torch skips such params)
        if self.fused:
            self._step_fused(grads, steps, member_mask)
        if self.loop:
            self._step_loop(grads, steps, member_mask)
        self.steps = steps

    def _fused(
        self,
        params: list[torch.Tensor],
        grads: list[torch.Tensor],
        exp_avg: list[torch.Tensor],
        exp_avg_sq: list[torch.Tensor],
        t: int,
    ) -> None:
        beta1, beta2 = self.betas
        step = torch.tensor(float(t), dtype=torch.float32, device=params[0].device)
        torch._fused_adam_(
            params,
            grads,
            exp_avg,
            exp_avg_sq,
            [],
            [step] * len(params),
            lr=self.lr,
            beta1=beta1,
            beta2=beta2,
            weight_decay=0.0,
            eps=self.eps,
            amsgrad=False,
            maximize=False,
        )

    def _step_fused(self, grads: list[torch.Tensor], steps: np.ndarray, mask: np.ndarray) -> None:
        """The fused kernel on ``self.fused``: all members at once where they share a step count
        and all step, else per step count on gathered copies of those members."""
        idx = self.fused
        params = [self.params[i] for i in idx]
        g = [grads[i] for i in idx]
        m = [self.exp_avg[i] for i in idx]
        v = [self.exp_avg_sq[i] for i in idx]
        counts = np.unique(steps[mask])
        if mask.all() and counts.size == 1:
            self._fused(params, g, m, v, int(counts[0]))
            return
        for t in counts:
            members = torch.as_tensor(np.flatnonzero(mask & (steps == t)), device=params[0].device)
            sub = [[x.index_select(0, members) for x in xs] for xs in (params, g, m, v)]
            self._fused(sub[0], sub[1], sub[2], sub[3], int(t))
            for xs, new in zip((params, m, v), (sub[0], sub[2], sub[3]), strict=True):
                for old, part in zip(xs, new, strict=True):
                    old.index_copy_(0, members, part)

    def _step_loop(
        self, grads: list[torch.Tensor], steps: np.ndarray, member_mask: np.ndarray
    ) -> None:
        """Elementwise ops with per-member bias corrections on ``self.loop``."""
        params = [self.params[i] for i in self.loop]
        grads = [grads[i] for i in self.loop]
        exp_avg_all = [self.exp_avg[i] for i in self.loop]
        exp_avg_sq_all = [self.exp_avg_sq[i] for i in self.loop]
        beta1, beta2 = self.betas
        t = np.maximum(steps, 1).astype(np.float64)
        step_size = self.lr / (1.0 - beta1**t)
        bias_correction2_sqrt = np.sqrt(1.0 - beta2**t)
        step_sizes = [self._per_member(step_size, p) for p in params]
        corrections = [self._per_member(bias_correction2_sqrt, p) for p in params]
        everyone = bool(member_mask.all())
        exp_avg: Sequence[torch.Tensor]
        exp_avg_sq: Sequence[torch.Tensor]
        if everyone:
            exp_avg, exp_avg_sq = exp_avg_all, exp_avg_sq_all
            torch._foreach_lerp_(exp_avg, grads, 1.0 - beta1)
            torch._foreach_mul_(exp_avg_sq, beta2)
            torch._foreach_addcmul_(list(exp_avg_sq), grads, grads, value=1.0 - beta2)
        else:
            exp_avg = torch._foreach_lerp(exp_avg_all, grads, 1.0 - beta1)
            exp_avg_sq = torch._foreach_mul(exp_avg_sq_all, beta2)
            torch._foreach_addcmul_(list(exp_avg_sq), grads, grads, value=1.0 - beta2)
        denom = torch._foreach_sqrt(list(exp_avg_sq))
        torch._foreach_div_(denom, corrections)
        torch._foreach_add_(denom, self.eps)
        update = torch._foreach_div(list(exp_avg), denom)
        torch._foreach_mul_(update, step_sizes)
        if everyone:
            torch._foreach_sub_(params, update)
        else:
            new_params = torch._foreach_sub(params, update)
            mask = torch.as_tensor(member_mask).to(params[0].device, non_blocking=True)
            for olds, news in (
                (params, new_params),
                (exp_avg_all, exp_avg),
                (exp_avg_sq_all, exp_avg_sq),
            ):
                for old, new in zip(olds, news, strict=True):
                    old.copy_(torch.where(mask.view(-1, *([1] * (old.dim() - 1))), new, old))

    # ------------------------------------------------------------------ checkpoints
    def members_state(self, members: np.ndarray) -> dict[str, Any]:
        """Step counts and moments of ``members`` (int indices), as plain tensors."""
        index = torch.as_tensor(members, device=self.params[0].device)
        return {
            "step": torch.as_tensor(self.steps[members].copy()),
            "exp_avg": [m.index_select(0, index).clone() for m in self.exp_avg],
            "exp_avg_sq": [v.index_select(0, index).clone() for v in self.exp_avg_sq],
        }

    def load_members_state(self, members: np.ndarray, state: dict[str, Any]) -> None:
        """Put what :meth:`members_state` returned into ``members``."""
        index = torch.as_tensor(members, device=self.params[0].device)
        steps = np.asarray(torch.as_tensor(state["step"]).cpu().numpy(), dtype=np.int64)
        if steps.shape != (len(members),) or len(state["exp_avg"]) != len(self.params):
            raise ValueError("optimizer state does not fit this stack")
        with torch.no_grad():
            for mine, saved in zip(self.exp_avg, state["exp_avg"], strict=True):
                mine.index_copy_(0, index, saved.to(device=mine.device, dtype=mine.dtype))
            for mine, saved in zip(self.exp_avg_sq, state["exp_avg_sq"], strict=True):
                mine.index_copy_(0, index, saved.to(device=mine.device, dtype=mine.dtype))
        self.steps = self.steps.copy()
        self.steps[members] = steps
