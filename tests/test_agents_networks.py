"""Stacked networks: member m equals a plain nn.Linear stack; the split first layer is exact."""

from __future__ import annotations

import pytest
import torch
from reference_learners import plain_mlp

from uavsearch.agents import networks
from uavsearch.agents.networks import (
    StackedMLP,
    critic_forward,
    critic_forward_samples,
    mlp_forward,
    polyak_update,
)


def _net(members=3, in_dim=9, hidden=(6, 5), out=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    return StackedMLP(members, in_dim, hidden, out, generator=g, dtype=torch.float64)


def test_member_equals_plain_linear_stack():
    net = _net(members=3, in_dim=9, hidden=(6, 5, 4), out=2)
    x = torch.randn(3, 11, 9, dtype=torch.float64)
    out = net(x)
    assert out.shape == (3, 11, 2)
    for m in range(3):
        torch.testing.assert_close(out[m], plain_mlp(net, m)(x[m]), atol=1e-12, rtol=0)


def test_init_is_pytorch_linear_default_and_seeded():
    net = _net(members=4, in_dim=16, hidden=(8,), out=3)
    assert net.weights[0].abs().max() <= 1 / 16**0.5 and net.biases[1].abs().max() <= 1 / 8**0.5
    assert net.weights[0].std() > 0.5 / 16**0.5 / 3**0.5  # U(-b, b) has std b / sqrt(3)
    assert torch.equal(_net(seed=1).weights[0], _net(seed=1).weights[0])
    assert not torch.equal(_net(seed=1).weights[0], _net(seed=2).weights[0])
    assert not torch.equal(net.weights[0][0], net.weights[0][1])  # members differ


@pytest.mark.parametrize("chunk_elements", [1 << 20, 1])  # one chunk; one sample per chunk
def test_split_first_layer_equals_full_forward(monkeypatch, chunk_elements):
    monkeypatch.setattr(networks, "CHUNK_ELEMENTS", chunk_elements)
    m, r, s, ds, n, a = 4, 5, 6, 3, 2, 3  # members = 2 agents x 2 heads
    net = _net(members=m, in_dim=ds + n * a, hidden=(7, 4))
    state = torch.randn(m, r, ds, dtype=torch.float64)
    joint = torch.randn(m, r, n, a, dtype=torch.float64)
    own = torch.randn(m, r, s, a, dtype=torch.float64)
    agent = torch.tensor([0, 1, 0, 1])
    own_rows = ds + agent[:, None] * a + torch.arange(a)
    masked = joint.clone()
    masked[torch.arange(m), :, agent] = 0.0
    q = critic_forward_samples(
        net.layers(), torch.cat((state, masked.flatten(2)), -1), own, own_rows
    )
    assert q.shape == (m, r, s)
    for j in range(s):
        full = joint.clone()
        full[torch.arange(m), :, agent] = own[:, :, j]
        torch.testing.assert_close(
            q[:, :, j], critic_forward(net.layers(), state, full.flatten(2)), atol=1e-12, rtol=0
        )


def test_sample_chunks_only_on_a_cpu():
    """Paper sizes (K = 50, Bm = 100, 256 wide, 10 seeds x 4 agents x 2 heads): a CPU splits
    the samples and members into cache-sized pieces, any other device (a GPU) takes one pass."""
    layers = _net(members=80, in_dim=16, hidden=(256, 256, 128)).layers()
    cpu = networks._sample_chunks(torch.device("cpu"), 80, 100, 50, layers, 8)
    assert cpu[0] < 50 and cpu[1] < 80
    assert networks._sample_chunks(torch.device("meta"), 80, 100, 50, layers, 8) == (50, 80)
    own = torch.empty(80, 100, 50, 3, device="meta", dtype=torch.float64)
    meta_layers = [(w.to("meta"), b.to("meta")) for w, b in layers]
    context = torch.empty(80, 100, 16, device="meta", dtype=torch.float64)
    rows = torch.arange(3).repeat(80, 1).to("meta")
    q = critic_forward_samples(meta_layers, context, own, rows, 8)
    assert q.shape == (80, 100, 50) and q.device.type == "meta"


@pytest.mark.parametrize("members", [5, 6])
def test_member_groups_give_the_bits_of_one_pass(monkeypatch, members: int):
    """A large stack runs in groups of members (cache-sized activations): float32 bits equal to
    one pass over all members, also when the last group is a lone (padded) member."""
    g = torch.Generator().manual_seed(4)
    net = StackedMLP(members, 9, (32, 32), 7, generator=g)
    x = torch.randn(members, 40, 9, generator=g)
    passes: list[int] = []
    plain = networks._mlp_forward
    monkeypatch.setattr(
        networks, "_mlp_forward", lambda layers, x: passes.append(x.shape[0]) or plain(layers, x)
    )
    with torch.no_grad():  # groups are for passes without autograd
        whole = mlp_forward(net.layers(), x)
        assert passes == [members]  # default sizes: one pass
        monkeypatch.setattr(networks, "GROUP_ELEMENTS", 2 * 40 * 32)
        monkeypatch.setattr(networks, "MIN_GROUP", 2)
        grouped = mlp_forward(net.layers(), x)
    assert passes[1:] == [2] * (members // 2) + [1] * (members % 2)
    assert torch.equal(grouped, whole)


def test_polyak_update_is_the_lerp_formula():
    target = [torch.tensor([0.0, 10.0]), torch.tensor([4.0])]
    online = [torch.tensor([1.0, 0.0]), torch.tensor([0.0])]
    polyak_update(target, online, 0.25)  # target + 0.25 (online - target)
    torch.testing.assert_close(target[0], torch.tensor([0.25, 7.5]))
    torch.testing.assert_close(target[1], torch.tensor([3.0]))


def test_detached_layers_give_no_parameter_gradient():
    net = _net()
    x = torch.randn(3, 4, 9, dtype=torch.float64, requires_grad=True)
    mlp_forward(net.layers(detach=True), x).sum().backward()
    assert x.grad is not None and all(p.grad is None for p in net.parameters())


@pytest.mark.parametrize("members", [1, 4])
def test_joined_nets_give_the_bits_of_one_stack_of_their_members(members: int):
    """networks.Joined (e.g. SD3's two critics) == the concatenated weights as one stack, bit for
    bit in float32, for the plain forward and the split first layer (parts of one member take
    the concatenated weights: a lone member would be padded)."""
    g = torch.Generator().manual_seed(3)
    a, b = (StackedMLP(members, 9, (16, 16), 1, generator=g) for _ in range(2))
    one = [
        (torch.cat((wa, wb)), torch.cat((ba, bb)))
        for (wa, ba), (wb, bb) in zip(a.layers(), b.layers(), strict=True)
    ]
    joined = networks.Joined(a.layers(), b.layers())
    assert joined.sizes == [members, members] and joined.split_pays() == (members > 1)
    x = torch.randn(2 * members, 5, 9, generator=g)
    assert torch.equal(mlp_forward(joined, x), mlp_forward(one, x))
    context = torch.randn(2 * members, 5, 9, generator=g)
    own = torch.rand(2 * members, 5, 3, 2, generator=g)
    rows = torch.tensor([[6, 7], [7, 8]] * members)
    assert torch.equal(
        critic_forward_samples(joined, context, own, rows, 4),
        critic_forward_samples(one, context, own, rows, 4),
    )
