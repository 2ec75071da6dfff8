"""Proxy codec: pinned decodings and C2-C5 for arbitrary inputs (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from uavsearch.config import ScenarioConfig
from uavsearch.env import codec
from uavsearch.errors import UserInputError

CFG = ScenarioConfig()
STRAIGHT = 20 / 15
DIAGONAL = 20 * np.sqrt(2) / 15


def _decode(proxy, cells, alt, cfg=CFG, codec_name="landed"):
    proxy = np.asarray(proxy, dtype=float).reshape(1, -1, 7)
    return codec.decode(
        proxy,
        np.asarray(cells).reshape(1, -1, 2),
        np.asarray(alt, float).reshape(1, -1),
        cfg,
        codec=codec_name,
    )


@pytest.mark.parametrize(("u", "gbs"), [(-1.0, 0), (-0.01, 0), (0.0, 1), (0.5, 1), (1.0, 1)])
def test_association_two_gbs(u, gbs):
    assert codec.association(np.array(u), 2) == gbs


def test_association_three_gbs_and_encode_roundtrip():
    assert codec.association(np.array([-1.0, -0.4, 0.0, 0.4, 1.0]), 3).tolist() == [0, 0, 1, 2, 2]
    for m in (1, 2, 3, 5):
        q = np.arange(m)
        assert codec.association(codec.encode_association(q, m), m).tolist() == q.tolist()


def test_offload_is_affine():
    d = _decode([[0, 0, -1, 0.5, 0, 1, 0]], [[4, 4]], [75])
    assert d.offload_uav[0, 0] == 0.0
    assert d.offload_gv[0, 0] == 0.75


def test_direction_pinned_cases():
    # interior, heading north -> N straight
    d = _decode([[0, 0, 0, 0, 0.0, 1.0, 0]], [[4, 4]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "N"
    assert d.move_s[0, 0] == pytest.approx(STRAIGHT)
    assert d.next_cells[0, 0].tolist() == [4, 5]
    # heading between N and NE, closer to NE
    d = _decode([[0, 0, 0, 0, 0.6, 1.0, 0]], [[4, 4]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "NE"
    assert d.move_s[0, 0] == pytest.approx(DIAGONAL)
    # top edge, heading north: N, NE, NW masked; E and W tie -> first in order (E)
    d = _decode([[0, 0, 0, 0, 0.0, 1.0, 0]], [[4, 9]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "E"
    # corner (0, 0), heading south: nearest valid by angle is E
    d = _decode([[0, 0, 0, 0, 0.0, -1.0, 0]], [[0, 0]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "E"
    # zero heading -> first valid direction in order, deterministic
    d = _decode([[0, 0, 0, 0, 0.0, 0.0, 0]], [[4, 4]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "N"
    d = _decode([[0, 0, 0, 0, 0.0, 0.0, 0]], [[9, 9]], [75])
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "S"


def test_direction_encode_roundtrip_in_interior():
    for i in range(8):
        h = codec.encode_direction(np.array([i]))
        proxy = np.concatenate([[0, 0, 0, 0], h[0], [0]])
        assert _decode([proxy], [[5, 5]], [75]).direction[0, 0] == i


def test_altitude_relative_coding_and_clip():
    d = _decode([[0, 0, 0, 0, 0, 1, 1.0]], [[4, 4]], [60])
    assert d.next_altitude_m[0, 0] == pytest.approx(60 + 10 * STRAIGHT)
    d = _decode([[0, 0, 0, 0, 1, 1, -0.5]], [[4, 4]], [60])
    assert d.next_altitude_m[0, 0] == pytest.approx(60 - 0.5 * 10 * DIAGONAL)
    d = _decode([[0, 0, 0, 0, 0, 1, 1.0]], [[4, 4]], [95])
    assert d.next_altitude_m[0, 0] == 100.0
    d = _decode([[0, 0, 0, 0, 0, 1, -1.0]], [[4, 4]], [52])
    assert d.next_altitude_m[0, 0] == 50.0
    u_z = codec.encode_altitude(np.array(70.0), np.array(60.0), np.array(STRAIGHT), CFG)
    assert u_z == pytest.approx(0.75)


def test_nan_and_out_of_range_inputs_are_sanitised():
    d = _decode([[np.nan, 5.0, -9.0, np.inf, np.nan, np.nan, 7.0]], [[4, 4]], [99])
    assert d.gbs_uav[0, 0] == 1 and d.gbs_gv[0, 0] == 1  # NaN -> 0 -> upper bin
    assert d.offload_uav[0, 0] == 0.0 and d.offload_gv[0, 0] == 1.0
    assert d.next_altitude_m[0, 0] == 100.0


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=150, deadline=None)
@given(
    proxy=arrays(np.float64, (3, 4, 7), elements=finite_or_not),
    cells=arrays(np.int64, (3, 4, 2), elements=st.integers(0, 9)),
    alt=arrays(np.float64, (3, 4), elements=st.floats(50, 100)),
    gbs_count=st.integers(1, 4),
    name=st.sampled_from(codec.CODECS),
)
def test_decoded_actions_are_always_feasible(proxy, cells, alt, gbs_count, name):
    gbs = tuple((20.0 * q + 10, 10.0) for q in range(gbs_count))
    cfg = CFG.model_copy(update={"gbs_positions_m": gbs})
    d = codec.decode(proxy, cells, alt, cfg, codec=name)
    # C2: moves stay in the grid and are one of the 8 compass moves
    assert ((d.next_cells >= 0) & (d.next_cells <= 9)).all()
    step = np.abs(d.next_cells - cells)
    assert (step.max(-1) == 1).all()
    # C3: one GBS per device
    for assoc in (d.gbs_uav, d.gbs_gv):
        assert ((assoc >= 0) & (assoc < gbs_count)).all()
    # C4, C5
    assert ((d.next_altitude_m >= 50) & (d.next_altitude_m <= 100)).all()
    assert (np.abs(d.next_altitude_m - alt) <= 10 * d.move_s + 1e-9).all()
    for lam in (d.offload_uav, d.offload_gv):
        assert ((lam >= 0) & (lam <= 1)).all()
    np.testing.assert_allclose(d.move_s, np.where(step.sum(-1) == 2, DIAGONAL, STRAIGHT))


# --- the "unbiased" codec -------------------------------------------------------------------
UNBIASED = codec.get_codec("unbiased")


def test_unbiased_direction_shares_are_equal_under_uniform_input():
    rng = np.random.default_rng(0)
    heading = rng.uniform(-1, 1, (1, 400_000, 2))
    valid = np.ones((1, 400_000, 8), dtype=bool)
    share = np.bincount(UNBIASED.direction(heading, valid).ravel(), minlength=8) / 400_000
    np.testing.assert_allclose(share, 0.125, atol=0.002)  # binomial sd 0.0005
    landed = np.bincount(codec.get_codec("landed").direction(heading, valid).ravel()) / 400_000
    np.testing.assert_allclose(landed[1::2], 0.146, atol=0.002)  # the bias it removes
    np.testing.assert_allclose(landed[0::2], 0.104, atol=0.002)


@pytest.mark.parametrize(
    ("heading", "name"),
    [
        ((0.0, 1.0), "N"),
        ((0.49, 1.0), "N"),  # the top edge's middle half is north
        ((0.51, 1.0), "NE"),
        ((1.0, 0.51), "NE"),  # the corner arcs straddle the corner
        ((1.0, 0.49), "E"),
        ((0.2, 0.1), "NE"),  # radial projection: (1, 0.5) -> boundary of NE and E
        ((0.2, 0.09), "E"),
        ((-0.3, -0.3), "SW"),
        ((-1.0, 0.2), "W"),
        ((0.1, -1.0), "S"),
        ((0.0, 0.0), "N"),  # zero heading counts as north
    ],
)
def test_unbiased_direction_pinned_cases(heading, name):
    d = _decode([[0, 0, 0, 0, *heading, 0]], [[4, 4]], [75], codec_name="unbiased")
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == name


def test_unbiased_direction_masking_takes_the_nearest_arc():
    # top edge: heading N is invalid; NE/NW are too; E and W are two arcs away -> E (first)
    d = _decode([[0, 0, 0, 0, 0.0, 1.0, 0]], [[4, 9]], [75], codec_name="unbiased")
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "E"
    # heading just west of north at the top edge -> W (nearer along the perimeter than E)
    d = _decode([[0, 0, 0, 0, -0.2, 1.0, 0]], [[4, 9]], [75], codec_name="unbiased")
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "W"
    # corner (0, 0), heading SW (t = 5): valid N, NE, E are 3, 4 and 3 arcs away -> N (first)
    d = _decode([[0, 0, 0, 0, -1.0, -1.0, 0]], [[0, 0]], [75], codec_name="unbiased")
    assert codec.DIRECTION_NAMES[d.direction[0, 0]] == "N"


def test_unbiased_offloading_dead_zones():
    u = np.array([-1.0, -0.9, -5 / 6, -0.5, 0.0, 0.5, 5 / 6, 0.9, 1.0])
    lam = UNBIASED.offload(u)
    assert (lam[:3] == 0.0).all() and (lam[-3:] == 1.0).all()
    np.testing.assert_allclose(lam[3:6], [0.2, 0.5, 0.8], rtol=1e-12)
    # the dead zones are 1/12 of the proxy range each: uniform input is local 8.3 % of the time
    grid = np.linspace(-1, 1, 120_001)
    assert np.mean(UNBIASED.offload(grid) == 0.0) == pytest.approx(1 / 12, abs=1e-4)
    assert np.mean(UNBIASED.offload(grid) == 1.0) == pytest.approx(1 / 12, abs=1e-4)
    # landed: only the edge point itself is local
    assert np.mean(codec.get_codec("landed").offload(grid) == 0.0) < 1e-4


@pytest.mark.parametrize("name", codec.CODECS)
def test_encoders_invert_the_decoder(name):
    c = codec.get_codec(name)
    lam = np.array([0.0, 1e-4, 0.2, 0.5, 0.77, 1.0])
    np.testing.assert_allclose(c.offload(c.encode_offload(lam)), lam, rtol=1e-12, atol=1e-15)
    assert c.offload(c.encode_offload(np.array(0.0))) == 0.0
    for i in range(8):
        h = c.encode_direction(np.array([[i]]))
        assert c.direction(h, np.ones((1, 1, 8), bool))[0, 0] == i
    if name == "unbiased":  # 0 and 1 sit deep inside the dead zones
        assert c.encode_offload(np.array(0.0)) == -1.0 and c.encode_offload(np.array(1.0)) == 1.0


# --- the "ranked" codec ---------------------------------------------------------------------
def test_ranked_association_picks_gbss_by_distance_rank():
    cfg = ScenarioConfig()  # GBSs at (90, 10) and (110, 190)
    table = codec.rank_table(cfg)
    assert table.shape == (10, 10, 2)
    assert list(table[0, 0]) == [0, 1] and list(table[9, 9]) == [1, 0]
    # the first bin (u < 0) is the nearest GBS from the cell moved to, the second the other
    near = _decode([[-0.5, -0.5, 0, 0, 1.0, 0.0, 0]], [[7, 8]], [75], cfg, "ranked")  # E -> (8, 8)
    assert (near.gbs_uav[0, 0], near.gbs_gv[0, 0]) == (1, 1)
    far = _decode([[0.5, -0.5, 0, 0, -1.0, 0.0, 0]], [[1, 1]], [75], cfg, "ranked")  # W -> (0, 1)
    assert (far.gbs_uav[0, 0], far.gbs_gv[0, 0]) == (1, 0)
    # offloading and direction are the unbiased ones
    same = _decode([[0.3, 0.3, 0.2, -0.9, 0.4, 0.7, 0.1]], [[4, 4]], [75], cfg, "unbiased")
    ranked = _decode([[0.3, 0.3, 0.2, -0.9, 0.4, 0.7, 0.1]], [[4, 4]], [75], cfg, "ranked")
    for field in ("offload_uav", "offload_gv", "direction", "next_cells", "next_altitude_m"):
        np.testing.assert_array_equal(getattr(same, field), getattr(ranked, field))


@pytest.mark.parametrize("name", codec.CODECS)
def test_gbs_encoder_inverts_the_decoder_everywhere(name):
    c = codec.get_codec(name)
    cfg = ScenarioConfig(gbs_positions_m=((90.0, 10.0), (110.0, 190.0), (10.0, 100.0)))
    n, m = cfg.cells_per_side, cfg.gbs_count
    cells = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(1, -1, 2)
    for gbs in range(m):
        target = np.full(cells.shape[:2], gbs)
        assert np.all(c.gbs(c.encode_gbs(target, cells, cfg), cells, cfg) == target)


def test_unknown_codec():
    with pytest.raises(UserInputError, match="codec"):
        codec.get_codec("biased")
