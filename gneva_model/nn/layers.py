"""Building blocks of GNeVA: MLPs, VectorNet polyline subgraphs, residual self-attention."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MLP(nn.Module):
    """``Linear → LayerNorm → ReLU → Linear`` (the one MLP shape used everywhere in GNeVA).

    Args:
        in_dim: Input width.
        out_dim: Output width.
        hidden_dim: Width of the hidden layer (``out_dim`` when None).
    """

    def __init__(self, in_dim: int, out_dim: int, hidden_dim: int | None = None) -> None:
        super().__init__()
        hidden = out_dim if hidden_dim is None else hidden_dim
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden), nn.LayerNorm(hidden), nn.ReLU(), nn.Linear(hidden, out_dim)
        )

    def forward(self, x: Tensor) -> Tensor:
        """(..., in_dim) → (..., out_dim)."""
        out: Tensor = self.net(x)
        return out


def masked_max(x: Tensor, mask: Tensor, dim: int) -> Tensor:
    """Max over ``dim`` of the entries where ``mask`` is True; 0 where no entry is valid.

    Args:
        x: (..., V, F) features.
        mask: (..., V) bool, same leading shape as ``x`` without the feature axis.
        dim: The axis of ``x`` to reduce (the V axis; negative counts from the end of ``x``).
    """
    filled = x.masked_fill(~mask.unsqueeze(-1), float("-inf"))
    pooled = filled.amax(dim=dim)
    any_valid = mask.any(dim=dim if dim >= 0 else dim + 1).unsqueeze(-1)
    return torch.where(any_valid, pooled, torch.zeros_like(pooled))


class PolylineSubgraph(nn.Module):
    """VectorNet polyline subgraph: encodes each polyline's vectors into one feature.

    Per-vector MLP, max-pool over the polyline, concatenate the pooled feature back to every
    vector; ``num_layers`` times, then a final max-pool.

    Masked vectors never influence valid ones or the pooled output, and a polyline without any
    valid vector encodes to zeros.

    Args:
        in_dim: Width of one input vector's features.
        hidden_size: F, width of the output (each layer's MLP outputs F / 2, concatenated with
            its pooled copy back to F).
        num_layers: Subgraph layers (paper: 3).
    """

    def __init__(self, in_dim: int, hidden_size: int, num_layers: int) -> None:
        super().__init__()
        half = hidden_size // 2
        dims = [in_dim] + [hidden_size] * (num_layers - 1)
        self.layers = nn.ModuleList(MLP(d, half, hidden_size) for d in dims)
        self.hidden_size = hidden_size

    def forward(self, vectors: Tensor, mask: Tensor) -> Tensor:
        """Encode polylines.

        Args:
            vectors: (N, V, in_dim) vector features of N polylines with V vectors each.
            mask: (N, V) bool, True for real vectors.

        Returns:
            (N, F) polyline features (zeros for polylines with no valid vector).
        """
        x = vectors
        m = mask.unsqueeze(-1)
        for layer in self.layers:
            h = layer(x) * m
            pooled = masked_max(h, mask, dim=-2)
            x = torch.cat([h, pooled.unsqueeze(-2).expand_as(h)], dim=-1) * m
        return masked_max(x, mask, dim=-2)

    def forward_packed(self, vectors: Tensor, lengths: Tensor) -> Tensor:
        """Encode polylines given as one flat run of vectors (no padding).

        The same maths as :meth:`forward` on the valid vectors: per-vector MLP, max-pool per
        polyline, concatenate the pooled copy back; the final max-pool of ``[h, pooled]`` is
        ``[pooled, pooled]`` of the last layer, so it is not recomputed, and the next layer's
        first Linear on ``[h, pooled[index]]`` is split into its two halves, the pooled half
        computed once per polyline.

        Args:
            vectors: (N, in_dim) vectors, polyline after polyline (contiguous).
            lengths: (M,) int64 vectors per polyline, every entry >= 1, summing to N.

        Returns:
            (M, F) polyline features.
        """
        index = torch.repeat_interleave(
            torch.arange(lengths.numel(), device=lengths.device), lengths
        )
        h = vectors
        pooled: Tensor | None = None
        for layer in self.layers:
            lin1, norm, act, lin2 = layer.net  # type: ignore[misc]
            if pooled is None:
                y = lin1(h)
            else:
                # Linear([h, pooled[index]]) = h Waᵀ + b + (pooled Wbᵀ)[index]: the pooled half
                # is multiplied once per polyline, not once per vector (same maths, no concat)
                half = h.shape[-1]
                w = lin1.weight
                wa, wb = w[:, :half].contiguous(), w[:, half:].contiguous()
                y = F.linear(h, wa, lin1.bias) + F.linear(pooled, wb)[index]
            h = lin2(act(norm(y)))
            pooled = torch.segment_reduce(h, "max", lengths=lengths)
        assert pooled is not None
        return torch.cat([pooled, pooled], dim=-1)


class ResidualSelfAttention(nn.Module):
    """``X = LayerNorm(X + ReLU(MHA(X, X, X)))`` with a key padding mask.

    The projections are those of an ``nn.MultiheadAttention`` (its parameters, so checkpoints
    keep their layout); the attention itself is one fused
    ``F.scaled_dot_product_attention`` call with a broadcast boolean key mask (no (B, N, N)
    float mask is built). ``query`` restricts the output to one token (the same values as
    that row of the full output, at a fraction of the cost).

    Args:
        hidden_size: F.
        num_heads: Attention heads.
    """

    def __init__(self, hidden_size: int, num_heads: int) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(hidden_size, num_heads, batch_first=True)
        self.norm = nn.LayerNorm(hidden_size)

    def forward(self, x: Tensor, valid: Tensor, query: int | None = None) -> Tensor:
        """Apply ``LayerNorm(x + ReLU(MHA(x, x, x)))``, attending to the valid tokens only.

        Args:
            x: (B, N, F) tokens.
            valid: (B, N) bool, at least one True per row; invalid tokens are not attended to.
            query: Compute only the output of this token.

        Returns:
            (B, N, F), or (B, 1, F) for token ``query`` only.
        """
        attn = self.attn
        b, n, f = x.shape
        heads = attn.num_heads
        w, bias = attn.in_proj_weight, attn.in_proj_bias
        xq = x if query is None else x[:, query : query + 1]
        nq = xq.shape[1]
        q = F.linear(xq, w[:f], bias[:f]).view(b, nq, heads, f // heads).transpose(1, 2)
        kv = F.linear(x, w[f:], bias[f:]).view(b, n, 2, heads, f // heads)
        k, v = kv[:, :, 0].transpose(1, 2), kv[:, :, 1].transpose(1, 2)
        mask = valid[:, None, None, :]
        o = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        o = attn.out_proj(o.transpose(1, 2).reshape(b, nq, f))
        out: Tensor = self.norm(xq + torch.relu(o))
        return out


class AttentionStack(nn.Module):
    """``num_layers`` :class:`ResidualSelfAttention` layers; padded rows are zeroed after each."""

    def __init__(self, hidden_size: int, num_heads: int, num_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(
            ResidualSelfAttention(hidden_size, num_heads) for _ in range(num_layers)
        )

    def forward(self, x: Tensor, valid: Tensor) -> Tensor:
        """(B, N, F), (B, N) bool → (B, N, F)."""
        for layer in self.layers:
            x = layer(x, valid) * valid.unsqueeze(-1)
        return x

    def forward_token(self, x: Tensor, valid: Tensor, token: int) -> Tensor:
        """Row ``token`` of :meth:`forward` ((B, F)); the last layer computes only that row."""
        if not self.layers:
            return x[:, token]
        for layer in self.layers[:-1]:
            x = layer(x, valid) * valid.unsqueeze(-1)
        out = self.layers[-1](x, valid, query=token)[:, 0]
        return out * valid[:, token].unsqueeze(-1)
