"""Tests of gneva_model.nn.layers: MLP shape, masked max-pool, polyline subgraph, attention."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from gneva_model.nn.layers import (
    MLP,
    AttentionStack,
    PolylineSubgraph,
    ResidualSelfAttention,
    masked_max,
)


def test_mlp_is_linear_layernorm_relu_linear() -> None:
    mlp = MLP(7, 5, 11)
    kinds = [type(m) for m in mlp.net]
    assert kinds == [nn.Linear, nn.LayerNorm, nn.ReLU, nn.Linear]
    assert mlp.net[0].in_features == 7 and mlp.net[0].out_features == 11
    assert mlp(torch.zeros(3, 4, 7)).shape == (3, 4, 5)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 5), v=st.integers(1, 6))
def test_masked_max_matches_numpy(seed: int, n: int, v: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, v, 3)).astype(np.float32)
    mask = rng.random((n, v)) > 0.4
    got = masked_max(torch.from_numpy(x), torch.from_numpy(mask), dim=-2).numpy()
    for i in range(n):
        expected = x[i][mask[i]].max(axis=0) if mask[i].any() else np.zeros(3, np.float32)
        np.testing.assert_array_equal(got[i], expected)


def _vectors(rng: np.random.Generator, n: int, v: int, f: int) -> tuple[torch.Tensor, torch.Tensor]:
    x = torch.from_numpy(rng.normal(size=(n, v, f)).astype(np.float32))
    mask = torch.from_numpy(rng.random((n, v)) > 0.3)
    mask[:, 0] = True
    return x, mask


def test_subgraph_ignores_masked_vectors_and_order() -> None:
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    net = PolylineSubgraph(6, 16, 3)
    x, mask = _vectors(rng, 4, 7, 6)
    base = net(x, mask)
    assert base.shape == (4, 16)
    garbage = x.clone()
    garbage[~mask] = 1e3 * torch.randn(int((~mask).sum()), 6)
    torch.testing.assert_close(net(garbage, mask), base)
    perm = torch.randperm(7)
    torch.testing.assert_close(net(x[:, perm], mask[:, perm]), base, rtol=1e-5, atol=1e-6)
    padded = torch.cat([x, torch.randn(4, 3, 6)], dim=1)
    pmask = torch.cat([mask, torch.zeros(4, 3, dtype=torch.bool)], dim=1)
    torch.testing.assert_close(net(padded, pmask), base)


def test_subgraph_empty_polyline_encodes_to_zero() -> None:
    net = PolylineSubgraph(6, 16, 3)
    x = torch.randn(2, 5, 6)
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[1, :2] = True
    out = net(x, mask)
    assert torch.all(out[0] == 0)
    assert torch.any(out[1] != 0)


@pytest.mark.parametrize("layers", [pytest.param(1, id="one-layer"), pytest.param(3, id="three")])
def test_attention_padding_does_not_change_valid_rows(layers: int) -> None:
    torch.manual_seed(0)
    att = AttentionStack(16, 4, layers).eval()
    x = torch.randn(2, 5, 16)
    valid = torch.tensor([[1, 1, 1, 0, 0], [1, 0, 1, 1, 1]], dtype=torch.bool)
    base = att(x, valid)
    noisy = x.clone()
    noisy[~valid] = 50 * torch.randn(int((~valid).sum()), 16)
    out = att(noisy, valid)
    torch.testing.assert_close(out[valid], base[valid], rtol=1e-5, atol=1e-5)
    assert torch.all(out[~valid] == 0)


def test_residual_attention_is_layernormed() -> None:
    layer = ResidualSelfAttention(16, 4)
    out = layer(torch.randn(3, 4, 16) * 10, torch.ones(3, 4, dtype=torch.bool))
    # LayerNorm with its initial affine (1, 0): every row has mean 0 and unit variance.
    torch.testing.assert_close(out.mean(-1), torch.zeros(3, 4), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.var(-1, unbiased=False), torch.ones(3, 4), atol=1e-3, rtol=0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_packed_subgraph_equals_padded(seed: int) -> None:
    """forward_packed on the valid vectors gives what forward gives on the padded tensor."""
    g = torch.Generator().manual_seed(seed)
    net = PolylineSubgraph(6, 16, 3)
    n, v = 7, 9
    vectors = torch.randn(n, v, 6, generator=g)
    mask = torch.rand(n, v, generator=g) > 0.4
    mask[:, 0] = True
    padded = net(vectors, mask)
    packed = net.forward_packed(vectors[mask], mask.sum(-1))
    torch.testing.assert_close(packed, padded, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("token", [0, 3])
def test_forward_token_equals_the_row_of_the_full_stack(token: int) -> None:
    torch.manual_seed(0)
    stack = AttentionStack(16, 4, 3)
    x = torch.randn(2, 6, 16)
    valid = torch.ones(2, 6, dtype=torch.bool)
    valid[1, 4:] = False
    full = stack(x, valid)[:, token]
    torch.testing.assert_close(stack.forward_token(x, valid, token), full, rtol=1e-5, atol=1e-6)


def test_fused_attention_equals_nn_multiheadattention() -> None:
    """The fused SDPA path computes what nn.MultiheadAttention computes with the same weights."""
    torch.manual_seed(1)
    layer = ResidualSelfAttention(16, 4)
    x = torch.randn(3, 7, 16)
    valid = torch.rand(3, 7) > 0.3
    valid[:, 0] = True
    attended, _ = layer.attn(x, x, x, key_padding_mask=~valid, need_weights=False)
    expected = layer.norm(x + torch.relu(attended))
    torch.testing.assert_close(layer(x, valid), expected, rtol=1e-5, atol=1e-6)
