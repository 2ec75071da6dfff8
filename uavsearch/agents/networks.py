"""Stacked MLPs: M independent networks evaluated as one batched matmul per layer.

Shapes: M = stacked members (roles x seeds x agents), R = rows (batch), S = samples per row,
D = input features, A = action values. Weights are [M, D_in, D_out], biases [M, 1, D_out]; a
forward pass is one ``torch.baddbmm`` per layer (narrow output layers: :func:`linear`) instead of
a Python loop over members. Member m of a stacked net is numerically the ``nn.Linear`` stack with
``weight = W[m].T``, ``bias = b[m, 0]`` (up to float rounding).

Seed independence (DESIGN.md decision 9): on CPU, member m's result of a batched matmul does not
depend on how many other members are in the batch, *except* that a batch of one member takes
another MKL path (gemv-like shapes differ in the last bit). Every batched matmul here therefore
runs with at least two members: a lone member is padded with a detached copy of itself
(:func:`baddbmm`, :func:`bmm`). Row counts per member must not depend on the seed count either
(gemm results do depend on the row count), hence ``members_per_seed`` in
:func:`critic_forward_samples`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
from torch import nn

Layers = list[tuple[torch.Tensor, torch.Tensor]]


class Joined:
    """Several stacked nets used as one stack of all their members, in order, without copying
    their weights: a pass splits its input by member counts and concatenates the outputs. Each
    member's bits are those of one stack (a member's result does not depend on the other members
    of its matmul, module doc); e.g. both critics of SD3 scored in one call. A part of one member
    would be padded to two (twice its compute), so then the weights are concatenated instead
    (:meth:`split_pays`)."""

    def __init__(self, *parts: Layers) -> None:
        self.parts = parts
        self.sizes = [int(p[0][0].shape[0]) for p in parts]

    def split_pays(self) -> bool:
        """Whether every part has >= 2 members (no padding on the split path)."""
        return min(self.sizes) > 1

    def split(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """[sum(sizes), ...] -> one view per part."""
        return torch.split(x, self.sizes)

    def concatenated(self) -> Layers:
        """The parts' weights as one stack (a copy)."""
        layers = zip(*self.parts, strict=True)
        return [
            (torch.cat([w for w, _ in layer]), torch.cat([b for _, b in layer])) for layer in layers
        ]


class StackedMLP(nn.Module):
    """``members`` MLPs in -> hidden... -> out with ReLU hidden layers, stored stacked.

    Initialisation is PyTorch's ``nn.Linear`` default (weight and bias ~ U(-1/sqrt(in), 1/sqrt(in))),
    drawn from ``generator`` so a learner's seed fixes it.
    """

    def __init__(
        self,
        members: int,
        in_dim: int,
        hidden_sizes: Sequence[int],
        out_dim: int,
        *,
        generator: torch.Generator,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        sizes = (in_dim, *hidden_sizes, out_dim)
        self.members = members
        self.sizes = sizes
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = 1.0 / fan_in**0.5
            w = torch.empty(members, fan_in, fan_out, dtype=dtype, device=device)
            b = torch.empty(members, 1, fan_out, dtype=dtype, device=device)
            w.uniform_(-bound, bound, generator=generator)
            b.uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def layers(self, detach: bool = False) -> Layers:
        """(W, b) per layer; ``detach=True`` for a pass that must not reach these parameters."""
        if detach:
            return [
                (w.detach(), b.detach()) for w, b in zip(self.weights, self.biases, strict=True)
            ]
        return list(zip(self.weights, self.biases, strict=True))

    def tensors(self) -> list[torch.Tensor]:
        """Weights then biases in layer order (for Polyak updates)."""
        return [*self.weights, *self.biases]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x [M, R, D_in] -> [M, R, D_out]."""
        return mlp_forward(self.layers(), x)


def _pad_member(t: torch.Tensor) -> torch.Tensor:
    """[1, ...] -> [2, ...]: the member and a detached copy (no gradient flows through it)."""
    return torch.cat((t, t.detach()))


def baddbmm(b: torch.Tensor, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``torch.baddbmm(b, x, w)`` that never runs a batch of one member (see the module doc)."""
    if x.shape[0] == 1:
        return torch.baddbmm(_pad_member(b), _pad_member(x), _pad_member(w))[:1]
    return torch.baddbmm(b, x, w)


def bmm(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``torch.bmm(x, w)`` that never runs a batch of one member (see the module doc)."""
    if x.shape[0] == 1:
        return torch.bmm(_pad_member(x), _pad_member(w))[:1]
    return torch.bmm(x, w)


CHUNK_ELEMENTS = 1 << 20  # hidden activations per chunk (~4 MB float32): keeps them in cache
GROUP_ELEMENTS = 1 << 18  # hidden activations per member group of a seed stack (~1 MB)


MIN_GROUP = 8  # smaller groups: members this large (paper sizes) stay in one pass


def member_group(members: int, elements_per_member: int) -> int:
    """Members per group so that a group's widest activations hold ~``GROUP_ELEMENTS`` floats,
    or ``members`` (no split) unless that makes at least two groups of >= ``MIN_GROUP``.

    Measured (1 thread, in-process A/B): the target actors of 10 stacked quick MA-SD3 seeds
    20 -> 15.5 ms, the whole update ~3 % (paired median of 20 blocks). Groups of 10 in a pass
    with autograd made a paper-size MA-TD3 update 18 % slower, hence no-grad passes only
    (:func:`mlp_forward`); groups below ``MIN_GROUP`` were not measured. Whether and how a stack
    is split depends on its size, but a member's bits do not: a member's result does not depend
    on the other members of its matmul (module doc; a lone member is padded)."""
    group = max(2, GROUP_ELEMENTS // max(1, elements_per_member))  # a group has >= 2 members
    return members if group < MIN_GROUP or 2 * group > members else group


NARROW = 16  # output widths below this avoid MKL's batched gemm (3x slower for 7 columns)


def linear(b: torch.Tensor, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """b + x @ w per member: x [M, R, D_in], w [M, D_in, D_out], b [M, 1, D_out].

    Narrow outputs (critic: 1 column, actor: the action's 7) run far below peak as a batched
    gemm; one column is a multiply-and-sum instead (3x faster forward, 1.6x with backward), a
    few columns a gemm on weights padded with zero columns to ``NARROW`` (2-3x; not for fewer
    than ``NARROW`` rows, e.g. acting on one env row, where copying the padded weights costs
    more). Both keep member independence: elementwise ops and a per-row reduction, or a gemm
    shape fixed by the rows per member, which never depend on the seed count."""
    d_out = w.shape[-1]
    if d_out == 1:
        return (x * w.transpose(1, 2)).sum(-1, keepdim=True).add_(b)
    if d_out < NARROW <= x.shape[1]:
        pad = (0, NARROW - d_out)
        return baddbmm(nn.functional.pad(b, pad), x, nn.functional.pad(w, pad))[..., :d_out]
    return baddbmm(b, x, w)


def mlp_forward(layers: Layers | Joined, x: torch.Tensor) -> torch.Tensor:
    """x [M, R, D_in] -> [M, R, D_out]; ReLU after every layer but the last.

    A large stack without autograd runs in groups of members whose hidden activations fit in
    cache (:func:`member_group`; e.g. the target actors of 10 stacked MA-SD3 seeds); a member's
    bits do not depend on the other members of its matmul (module doc)."""
    if isinstance(layers, Joined):
        if not layers.split_pays():
            return mlp_forward(layers.concatenated(), x)
        return torch.cat(
            [mlp_forward(p, xi) for p, xi in zip(layers.parts, layers.split(x), strict=True)]
        )
    # with autograd slower (paper MA-TD3 +18 %); on a GPU more kernel launches for nothing
    if torch.is_grad_enabled() or x.device.type != "cpu":
        return _mlp_forward(layers, x)
    m = x.shape[0]
    group = member_group(m, x.shape[1] * max(w.shape[-1] for w, _ in layers))
    if group < m:
        return torch.cat(
            [
                _mlp_forward(
                    [(w[lo : lo + group], b[lo : lo + group]) for w, b in layers],
                    x[lo : lo + group],
                )
                for lo in range(0, m, group)
            ]
        )
    return _mlp_forward(layers, x)


def _mlp_forward(layers: Layers, x: torch.Tensor) -> torch.Tensor:
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = linear(b, x, w)
        if i < last:
            x = torch.relu(x) if x.shape[0] == 1 else torch.relu_(x)
    return x


def actor_forward(actor: StackedMLP, obs: torch.Tensor) -> torch.Tensor:
    """Deterministic policy: obs [M, R, obs_dim] -> actions [M, R, A] in [-1, 1] (tanh)."""
    return torch.tanh(actor(obs))


def critic_forward(
    layers: Layers | Joined, state: torch.Tensor, joint_action: torch.Tensor
) -> torch.Tensor:
    """Q(x, a_1..a_N): state [M, R, Ds], joint_action [M, R, N*A] -> q [M, R]."""
    return mlp_forward(layers, torch.cat((state, joint_action), dim=-1)).squeeze(-1)


def _sample_chunks(
    device: torch.device,
    m: int,
    r: int,
    s: int,
    layers: Layers,
    members_per_seed: int | None,
) -> tuple[int, int]:
    """(samples per chunk, members per group) of :func:`critic_forward_samples`.

    On a CPU, chunks and groups keep the hidden activations in cache (the chunk from
    ``members_per_seed``, so a seed's bits do not depend on the stack). Elsewhere (a GPU) all
    samples and members go in one pass: chunks there only multiply the kernel launches (paper
    sizes, 10 seeds: ~23,000 launches per update instead of ~900)."""
    if device.type != "cpu":
        return s, m
    widest = max(w.shape[-1] for w, _ in layers)
    per_seed = m if members_per_seed is None else members_per_seed
    chunk = max(1, min(s, CHUNK_ELEMENTS // max(1, per_seed * r * widest)))
    # members in groups as well (a stack of many seeds): a member's bits do not depend on which
    # other members share its matmul (>= 2 of them), only its rows per matmul must stay fixed
    group = max(2, GROUP_ELEMENTS // max(1, r * chunk * widest))
    if group >= m - 1:
        group = m
    return chunk, group


def critic_forward_samples(
    layers: Layers | Joined,
    context: torch.Tensor,
    own_actions: torch.Tensor,
    own_rows: torch.Tensor,
    members_per_seed: int | None = None,
) -> torch.Tensor:
    """Q on S own-action samples per row, the rest of the input shared across samples.

    ``context`` [M, R, D] is concat(state, joint action) with the member's own action slot set to
    zero; ``own_actions`` [M, R, S, A] are the S candidates for that slot; ``own_rows`` [M, A] are
    the input rows of the first layer that the own slot occupies. The first layer is split:
    context @ W1 once per row plus own @ W1[own_rows] per sample (equal to the plain forward on the
    concatenated input up to float rounding). On a CPU, large S are processed in chunks of samples
    so the hidden activations stay in cache (1.5x faster at paper sizes); the chunk is sized from
    ``members_per_seed`` (default M) so that a seed's rows per matmul, and hence its bits, do not
    depend on how many seeds are stacked. On a GPU all samples go in one pass
    (:func:`_sample_chunks`). Returns q [M, R, S].
    """
    m, r, s, a = own_actions.shape
    if isinstance(layers, Joined) and not layers.split_pays():
        layers = layers.concatenated()
    if isinstance(layers, Joined):  # same chunks as one stack of all members
        per_seed = m if members_per_seed is None else members_per_seed
        split = zip(
            layers.parts,
            layers.split(context),
            layers.split(own_actions),
            layers.split(own_rows),
            strict=True,
        )
        return torch.cat([critic_forward_samples(p, c, o, w, per_seed) for p, c, o, w in split])
    (w1, b1), rest = layers[0], layers[1:]
    h_context = baddbmm(b1, context, w1).unsqueeze(2)  # [M, R, 1, H1]
    w_own = w1[torch.arange(m, device=w1.device)[:, None], own_rows]  # [M, A, H1]
    chunk, group = _sample_chunks(own_actions.device, m, r, s, layers, members_per_seed)
    parts = []
    for lo in range(0, m, group):
        hi = min(m, lo + group)
        g_rest = [(w[lo:hi], b[lo:hi]) for w, b in rest]
        q = []
        for start in range(0, s, chunk):
            own = own_actions[lo:hi, :, start : start + chunk]
            c = own.shape[2]
            h_own = bmm(own.reshape(hi - lo, r * c, a), w_own[lo:hi])  # [G, R*c, H1]
            h = h_own.view(hi - lo, r, c, -1)
            if hi - lo > 1:  # in place on the fresh matmul output (same ops, no copies)
                h = torch.relu_(h.add_(h_context[lo:hi]))
            else:
                h = torch.relu(h + h_context[lo:hi])
            q.append(mlp_forward(g_rest, h.view(hi - lo, r * c, -1)).view(hi - lo, r, c))
        parts.append(q[0] if len(q) == 1 else torch.cat(q, dim=2))
    return parts[0] if len(parts) == 1 else torch.cat(parts)


def copy_as_target(net: StackedMLP) -> StackedMLP:
    """A frozen deep copy (target network)."""
    target = copy.deepcopy(net)
    target.requires_grad_(False)
    return target


@torch.no_grad()
def polyak_update(
    target: Sequence[torch.Tensor],
    online: Sequence[torch.Tensor],
    tau: float,
    member_mask: torch.Tensor | None = None,
) -> None:
    """target <- target + tau * (online - target), in place (SD3 a.4, TD3 b).

    ``member_mask`` [M] bool (optional): only those members move; the others stay bit-for-bit.
    """
    target, online = list(target), list(online)
    if member_mask is None:
        torch._foreach_lerp_(target, online, tau)
        return
    moved = torch._foreach_lerp(target, online, tau)
    for t, new in zip(target, moved, strict=True):
        t.copy_(torch.where(member_mask.view(-1, *([1] * (t.dim() - 1))), new, t))


def stack_members(nets: Sequence[StackedMLP], roles: int) -> StackedMLP:
    """One stacked net from per-seed nets of ``roles * N`` members each (members r*N + k):
    members of the result are ordered (role, seed, agent): r*S*N + s*N + k."""
    first = nets[0]
    seeds, n = len(nets), first.members // roles
    out = copy.deepcopy(first)
    out.members = seeds * first.members
    with torch.no_grad():
        for layer in range(len(first.weights)):
            for kind in ("weights", "biases"):
                parts = [getattr(net, kind)[layer].detach() for net in nets]
                rest = parts[0].shape[1:]
                stacked = torch.stack([p.view(roles, n, *rest) for p in parts], dim=1)
                param = nn.Parameter(stacked.reshape(roles * seeds * n, *rest).clone())
                getattr(out, kind)[layer] = param
    return out
