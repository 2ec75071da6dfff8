"""Adam over stacked parameters with a step count per member and a member mask.

Shapes: every parameter is [M, ...] with M stacked members (roles x seeds x agents). Seeds of one
stack may be at different progress (one resumed at update 900, one fresh), and a seed that does
not learn in an update must keep its parameters and moments bit-for-bit, so the bias
corrections are per member and masked members are left untouched.

The formula is torch.optim.Adam's (no weight decay, no amsgrad), per member j with step t_j:

    m <- lerp(m, g, 1 - beta1)                 v <- beta2 v + (1 - beta2) g^2
    p <- p - lr / (1 - beta1^t_j) * m / (sqrt(v) / sqrt(1 - beta2^t_j) + eps)

written with foreach/elementwise ops only (each element's result does not depend on its position,
so a seed's bits do not depend on the other seeds in the stack). It matches torch's fused Adam to
float rounding, not bit-for-bit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch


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
        beta1, beta2 = self.betas
        steps = self.steps + member_mask  # t_j after this step
        t = np.maximum(steps, 1).astype(np.float64)
        step_size = self.lr / (1.0 - beta1**t)
        bias_correction2_sqrt = np.sqrt(1.0 - beta2**t)
        grads = [
            p.grad if p.grad is not None else torch.zeros_like(p) for p in self.params
        ]  # a member without gradient moves like one with g = 0 (torch skips such params)
        step_sizes = [self._per_member(step_size, p) for p in self.params]
        corrections = [self._per_member(bias_correction2_sqrt, p) for p in self.params]
        everyone = bool(member_mask.all())
        exp_avg: Sequence[torch.Tensor]
        exp_avg_sq: Sequence[torch.Tensor]
        if everyone:
            exp_avg, exp_avg_sq = self.exp_avg, self.exp_avg_sq
            torch._foreach_lerp_(exp_avg, grads, 1.0 - beta1)
            torch._foreach_mul_(exp_avg_sq, beta2)
            torch._foreach_addcmul_(list(exp_avg_sq), grads, grads, value=1.0 - beta2)
        else:
            exp_avg = torch._foreach_lerp(self.exp_avg, grads, 1.0 - beta1)
            exp_avg_sq = torch._foreach_mul(self.exp_avg_sq, beta2)
            torch._foreach_addcmul_(list(exp_avg_sq), grads, grads, value=1.0 - beta2)
        denom = torch._foreach_sqrt(list(exp_avg_sq))
        torch._foreach_div_(denom, corrections)
        torch._foreach_add_(denom, self.eps)
        update = torch._foreach_div(list(exp_avg), denom)
        torch._foreach_mul_(update, step_sizes)
        if everyone:
            torch._foreach_sub_(self.params, update)
        else:
            new_params = torch._foreach_sub(self.params, update)
            mask = torch.as_tensor(member_mask).to(self.params[0].device, non_blocking=True)
            for olds, news in (
                (self.params, new_params),
                (self.exp_avg, exp_avg),
                (self.exp_avg_sq, exp_avg_sq),
            ):
                for old, new in zip(olds, news, strict=True):
                    old.copy_(torch.where(mask.view(-1, *([1] * (old.dim() - 1))), new, old))
        self.steps = steps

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
