"""The GNeVA network and its point-estimate comparator.

Encoders, context / interaction attention, Normal-Wishart heads, prior, z-proxy and trajectory
network (docs/design.md "Encoders", "Goal heads").

Inputs follow the batch layout of :mod:`gneva_data.batch` (target frame, metres). D = 2.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gneva_data.batch import BatchLike
from gneva_data.types import MapElementType
from gneva_model.config import GnevaConfig
from gneva_model.heads import HeadSpec, get_head
from gneva_model.nn.layers import MLP, AttentionStack, PolylineSubgraph

D = 2
#: A stage-1 loss: (goal (B, 2), model output, prior or None, valid (B,)) → (loss, logs); the
#: output and prior are the head's own (``HeadSpec.loss`` in gneva_model/heads.py).
SpatialLossFn = Callable[[Tensor, Any, Any, Tensor], tuple[Tensor, dict[str, float]]]

#: Per-step agent vector features besides the type embedding: start xy (2), end xy (2),
#: velocity (2), sin / cos heading (2), "previous step observed" flag (1), step time (1).
AGENT_VECTOR_DIM = 10
#: Per-segment map vector features besides type embedding and attributes: start xy, end xy.
MAP_VECTOR_DIM = 4
#: Scale of the step-index feature: step offset from the last history step / 10.
STEP_SCALE = 10.0
#: Step of the unified sample (s): every dataset is 10 Hz (datasets.md; the CV baselines assume it too).
SAMPLE_STEP_S = 0.1
#: ``goal_anchor = "acceleration"``: κ, the share of the observed change of speed carried over
#: the horizon, and the bound on that change (m/s²). Chosen on ``proto_train_fit`` rows (the
#: anchor's median distance to the truth, docs/results.md "The acceleration anchor").
ACCEL_ANCHOR_DAMPING = 0.5
ACCEL_ANCHOR_CLIP_MPS2 = 3.0
#: ``goal_means = "lanes"``: a component mean may lie at most this far (per axis) from its
#: point on the lanes (half a lane width: the offset cannot undo the snap).
ANCHOR_OFFSET_SCALE_M = 2.0
#: ``goal_means = "lanes"``: softness of the snap onto the nearest lane segment, metres.
ANCHOR_SNAP_SCALE_M = 1.0
#: Map codes whose points can anchor a component mean (lane centerlines of every kind).
_ANCHOR_MAP_CODES = (
    MapElementType.LANE_CENTERLINE.code,
    MapElementType.BIKE_LANE_CENTERLINE.code,
    MapElementType.BUS_LANE_CENTERLINE.code,
)


def cholesky_2x2(diag_raw: Tensor, off: Tensor, eps: float) -> Tensor:
    """Lower-triangular 2×2 Cholesky factors from unconstrained parameters.

    Args:
        diag_raw: (..., 2) diagonal before ``softplus``.
        off: (...) free off-diagonal entry L[1, 0].
        eps: Added to the softplus diagonal.

    Returns:
        (..., 2, 2) ``[[softplus(d0) + eps, 0], [off, softplus(d1) + eps]]``.
    """
    diag = F.softplus(diag_raw) + eps
    zero = torch.zeros_like(off)
    row0 = torch.stack([diag[..., 0], zero], dim=-1)
    row1 = torch.stack([off, diag[..., 1]], dim=-1)
    return torch.stack([row0, row1], dim=-2)


def _encode_rows(
    encoder: PolylineSubgraph, feats: Tensor, valid: Tensor, rows: Tensor, width: int
) -> Tensor:
    """Run ``encoder`` only on the polylines selected by ``rows`` (skipping padding).

    Args:
        encoder: The polyline subgraph to run.
        feats: (B, N, V, in) vector features.
        valid: (B, N, V) bool, valid vectors.
        rows: (B, N) bool, the polylines to encode.
        width: F, the encoder's output width.

    Returns:
        (B, N, width) encodings, zeros where ``rows`` is False.
    """
    out = feats.new_zeros(*rows.shape, width)
    if bool(rows.any()):
        out[rows] = encoder(feats[rows], valid[rows])
    elif feats.numel():
        # Keep every parameter in the graph (zero gradient): DistributedDataParallel requires
        # all parameters to take part in every step, also for a batch without any map.
        one = feats.reshape(-1, feats.shape[-1])[:1].unsqueeze(0)
        out = (
            out + 0.0 * encoder(one, torch.ones(1, 1, dtype=torch.bool, device=feats.device)).sum()
        )
    return out


@dataclass
class SpatialOutput:
    """Per-sample posterior parameters of the goal model (C components, target frame).

    Attributes:
        eta: (B, C, 2) posterior mean parameter η_c, metres.
        beta: (B, C) β_c > 0.
        V_tril: (B, C, 2, 2) lower Cholesky factor L_c of the Wishart scale V_c = L Lᵀ.
        nu: (B, C) ν_c > D − 1.
        z_logits: (B, C) z-proxy logits p̃(z | x, s).
        context: (B, F) context feature (context branch + interaction branch).
        anchor: (B, 2) the point the means were measured from (``GnevaConfig.goal_anchor``),
            added to the prior mean η0 in the KL; None: the origin (the paper).
    """

    eta: Tensor
    beta: Tensor
    V_tril: Tensor
    nu: Tensor
    z_logits: Tensor
    context: Tensor
    anchor: Tensor | None = None


class NormalWishartPrior(nn.Module):
    """Learned shared prior p(μ_c, Λ_c) = N(μ_c | η0, (β0 Λ_c)⁻¹) W(Λ_c | V0, ν0), p(z) = Cat(π).

    Note: for one observed goal g the ELBO is maximised by the conjugate posterior,
    η_c = (β0 η0 + g) / (β0 + 1) and β_c = β0 + 1, so the posterior means (and the predictive
    modes) are shrunk towards η0 by β0 / (β0 + 1). With β0 initialised at 0.1 (softplus
    parameter) this was measured on 32 overfitted INTERACTION samples as |η − g| ≈ 1.5 m for
    |g − η0| ≈ 15 m. β0 is therefore parameterised in the log domain (its gradient does not
    vanish at small values) and starts small (``GnevaConfig.prior_beta0_init``, default 1e-3:
    a weak prior on the means, shrinkage ≈ 0.1 %); it is still learned.

    Args:
        num_components: C.
        eps: Positivity margin after softplus.
        beta0_init: Initial β0.
    """

    def __init__(self, num_components: int, eps: float = 1e-4, beta0_init: float = 1e-3) -> None:
        super().__init__()
        self.eps = eps
        self.eta0_param = nn.Parameter(torch.zeros(D))
        self.log_beta0 = nn.Parameter(torch.tensor(math.log(beta0_init)))
        self.V0_diag_raw = nn.Parameter(torch.zeros(D))
        self.V0_off = nn.Parameter(torch.zeros(()))
        self.nu0_raw = nn.Parameter(torch.zeros(()))
        self.pi_logits = nn.Parameter(torch.zeros(num_components))

    @property
    def eta0(self) -> Tensor:
        """(2,) prior mean, metres."""
        return self.eta0_param

    @property
    def beta0(self) -> Tensor:
        """() β0 > 0."""
        return torch.exp(self.log_beta0)

    @property
    def V0_tril(self) -> Tensor:
        """(2, 2) Cholesky factor of the prior Wishart scale V0."""
        return cholesky_2x2(self.V0_diag_raw, self.V0_off, self.eps)

    @property
    def nu0(self) -> Tensor:
        """() ν0 > D − 1."""
        return (D - 1) + F.softplus(self.nu0_raw) + self.eps

    @property
    def log_pi(self) -> Tensor:
        """(C,) log mixture weights (``log_softmax`` of the learned logits)."""
        return torch.log_softmax(self.pi_logits, dim=-1)


class TrajectoryNetwork(nn.Module):
    """MLP([context feature; goal]) → T×2 offsets; the last step is exactly the goal.

    The network predicts ``o_1..o_T`` and returns ``(t/T)·goal + o_t − (t/T)·o_T``: a
    straight constant-speed line from the target's position at step H to the goal plus a
    learned deviation that is zero at the goal. The final step equals the given goal and an
    untrained network already gives a sensible path.

    Args:
        context_dim: F.
        future_steps: T.
        hidden_dim: Hidden width of the MLP.
    """

    def __init__(self, context_dim: int, future_steps: int, hidden_dim: int) -> None:
        super().__init__()
        self.future_steps = future_steps
        self.mlp = MLP(context_dim + D, future_steps * D, hidden_dim)

    def forward(self, context: Tensor, goals: Tensor) -> Tensor:
        """(B, F) context, (B, K, 2) goals (target frame) → (B, K, T, 2) trajectories."""
        b, k, _ = goals.shape
        ctx = context.unsqueeze(1).expand(b, k, context.shape[-1])
        out = self.mlp(torch.cat([ctx, goals], dim=-1)).view(b, k, self.future_steps, D)
        # straight line from the origin (the target at step H) to the goal, plus a learned
        # deviation that vanishes at the goal: the last step is exactly the goal
        frac = torch.arange(1, self.future_steps + 1, device=goals.device, dtype=goals.dtype)
        frac = (frac / self.future_steps)[None, None, :, None]
        return frac * goals.unsqueeze(2) + out - frac * out[:, :, -1:, :]


class GoalEncoder(nn.Module):
    """The encoders shared by every goal head (docs/design.md "Encoders").

    Agent / map polyline subgraphs, type and role embeddings, context attention over
    [map; target; others] and interaction attention over [target; others at step H].

    Subclasses add the goal head (:class:`GNeVA`: Normal-Wishart posterior; :class:`GoalRegressor`:
    K regressed goals with confidences) and share the trajectory network.

    Args:
        config: Network sizes.
    """

    head_name = ""
    trajectory_net: TrajectoryNetwork

    def __init__(self, config: GnevaConfig | None = None) -> None:
        super().__init__()
        cfg = (config or GnevaConfig()).validate()
        self.config = cfg
        f, e = cfg.hidden_size, cfg.type_embedding_dim
        self.agent_type_embedding = nn.Embedding(cfg.num_agent_types, e)
        self.map_type_embedding = nn.Embedding(cfg.num_map_types, e)
        self.agent_encoder = PolylineSubgraph(AGENT_VECTOR_DIM + e, f, cfg.subgraph_layers)
        self.map_encoder = PolylineSubgraph(
            MAP_VECTOR_DIM + e + cfg.map_attr_dim, f, cfg.subgraph_layers
        )
        # Token roles: 0 map, 1 target, 2 other agent.
        self.context_role = nn.Embedding(3, f)
        self.interaction_role = nn.Embedding(3, f)
        self.context_attention = AttentionStack(f, cfg.num_heads, cfg.context_layers)
        self.interaction_attention = AttentionStack(f, cfg.num_heads, cfg.interaction_layers)

    # ------------------------------------------------------------------ parameters
    def trajectory_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of the trajectory network (trained in stage 2)."""
        return self.trajectory_net.parameters()

    def spatial_parameters(self) -> Iterator[nn.Parameter]:
        """All parameters except the trajectory network's (trained in stage 1)."""
        traj = {id(p) for p in self.trajectory_net.parameters()}
        return (p for p in self.parameters() if id(p) not in traj)

    def num_parameters(self, trainable_only: bool = False) -> int:
        """Number of scalar parameters (optionally only those with ``requires_grad``)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    # ------------------------------------------------------------------ encoders
    def encode_agents(self, batch: BatchLike) -> tuple[Tensor, Tensor]:
        """Agent histories → (B, A, F) features and (B, A) bool "has an observed step".

        Only the observed steps are encoded (packed, :meth:`PolylineSubgraph.forward_packed`);
        padding costs nothing.
        """
        xy: Tensor = batch["agent_xy"]
        valid: Tensor = batch["agent_valid"] & batch["agent_mask"].unsqueeze(-1)
        b, a, h, _ = xy.shape
        f = self.config.hidden_size
        seen = valid.any(dim=-1)
        if not bool(seen.any()):
            return _encode_rows(
                self.agent_encoder, self._agent_features(batch), valid, seen, f
            ), seen
        prev_valid = torch.cat([torch.zeros_like(valid[..., :1]), valid[..., :-1]], dim=-1)
        prev_xy = torch.cat([xy[..., :1, :], xy[..., :-1, :]], dim=-2)
        start = torch.where(prev_valid.unsqueeze(-1), prev_xy, xy)[valid]
        heading = batch["agent_heading"][valid]
        step = torch.arange(h, device=xy.device, dtype=xy.dtype) - (h - 1)
        step = (step / STEP_SCALE).expand(b, a, h)[valid]
        lengths = valid.sum(dim=-1)[seen]
        type_emb = self.agent_type_embedding(batch["agent_type"][seen])
        poly = torch.repeat_interleave(torch.arange(lengths.numel(), device=xy.device), lengths)
        feats = torch.cat(
            [
                start,
                xy[valid],
                batch["agent_vel"][valid],
                torch.sin(heading).unsqueeze(-1),
                torch.cos(heading).unsqueeze(-1),
                prev_valid[valid].unsqueeze(-1).to(xy.dtype),
                step.unsqueeze(-1),
                type_emb[poly],
            ],
            dim=-1,
        )
        enc = xy.new_zeros(b, a, f)
        enc[seen] = self.agent_encoder.forward_packed(feats, lengths)
        return enc, seen

    def _agent_features(self, batch: BatchLike) -> Tensor:
        """(B, A, H, in) padded agent vector features (used only for a batch without agents)."""
        xy: Tensor = batch["agent_xy"]
        b, a, h, _ = xy.shape
        e = self.config.type_embedding_dim
        return xy.new_zeros(b, a, h, AGENT_VECTOR_DIM + e)

    def encode_map(self, batch: BatchLike) -> tuple[Tensor, Tensor]:
        """Map polyline pieces → (B, P, F) features and (B, P) bool "has a valid segment".

        Only the valid segments are encoded (packed); padded points and pieces cost nothing.
        """
        pts: Tensor = batch["map_points"]
        b, p, length, _ = pts.shape
        f = self.config.hidden_size
        if length < 2:  # no segments at all (collate always gives L >= 2)
            touch = sum(q.sum() for q in self.map_encoder.parameters())
            touch = touch + self.map_type_embedding.weight.sum()
            zeros = pts.new_zeros(b, p, f) + 0.0 * touch
            return zeros, torch.zeros(b, p, dtype=torch.bool, device=pts.device)
        pv: Tensor = batch["map_point_valid"] & batch["map_mask"].unsqueeze(-1)
        seg_valid = pv[..., :-1] & pv[..., 1:]
        has_segment = seg_valid.any(dim=-1)
        if not bool(has_segment.any()):
            v = length - 1
            type_emb = self.map_type_embedding(batch["map_type"]).unsqueeze(2).expand(b, p, v, -1)
            attrs = batch["map_attrs"].to(pts.dtype).unsqueeze(2).expand(b, p, v, -1)
            feats = torch.cat([pts[..., :-1, :], pts[..., 1:, :], type_emb, attrs], dim=-1)
            return _encode_rows(self.map_encoder, feats, seg_valid, has_segment, f), has_segment
        lengths = seg_valid.sum(dim=-1)[has_segment]
        poly = torch.repeat_interleave(torch.arange(lengths.numel(), device=pts.device), lengths)
        per_poly = torch.cat(
            [
                self.map_type_embedding(batch["map_type"][has_segment]),
                batch["map_attrs"][has_segment].to(pts.dtype),
            ],
            dim=-1,
        )
        feats = torch.cat(
            [pts[..., :-1, :][seg_valid], pts[..., 1:, :][seg_valid], per_poly[poly]], dim=-1
        )
        enc = pts.new_zeros(b, p, f)
        enc[has_segment] = self.map_encoder.forward_packed(feats, lengths)
        return enc, has_segment

    # ------------------------------------------------------------------ encoding
    def encode(self, batch: BatchLike) -> tuple[Tensor, Tensor]:
        """The two branch features of the target token.

        Args:
            batch: :mod:`gneva_data.batch` layout (tensors on this module's device).

        Returns:
            ctx (B, F): context attention over [map; target; others], target row;
            inter (B, F): interaction attention over [target; others observed at step H],
            target row.
        """
        agents, agent_seen = self.encode_agents(batch)
        map_feat, map_valid = self.encode_map(batch)
        b, a, _ = agents.shape
        p = map_feat.shape[1]
        is_target = torch.zeros(b, a, dtype=torch.bool, device=agents.device)
        is_target[:, 0] = True
        role = torch.where(is_target, 1, 2)

        # Context attention over [map; target; others].
        agent_tok_valid = agent_seen | is_target
        tokens = torch.cat(
            [map_feat + self.context_role.weight[0], agents + self.context_role(role)], dim=1
        )
        valid = torch.cat([map_valid, agent_tok_valid], dim=1)
        ctx = self.context_attention.forward_token(tokens * valid.unsqueeze(-1), valid, p)

        # Interaction attention over [target; others observed at the last history step].
        at_h = batch["agent_valid"][:, :, -1] & batch["agent_mask"]
        inter_valid = at_h | is_target
        inter_tokens = (agents + self.interaction_role(role)) * inter_valid.unsqueeze(-1)
        inter = self.interaction_attention.forward_token(inter_tokens, inter_valid, 0)
        return ctx, inter

    def goal_anchor(self, batch: BatchLike) -> Tensor | None:
        """(B, 2) the point the goal head's outputs are added to, target frame, metres.

        ``GnevaConfig.goal_anchor``: None for ``origin`` (the paper); for ``velocity`` the
        constant-velocity goal x_H + v_H · t of the target's last step (zero velocity where
        that step is not observed), t = ``future_steps`` · dt, dt = :data:`SAMPLE_STEP_S`; for
        ``acceleration`` the point x_H + u · max(s·t + ½·κ·a·t², 0) along the last heading
        u = v_H / s, s = |v_H|, a = (s − |v_f|) / ((H − 1 − f)·dt) the change of speed since
        the first observed step f, clipped to ±:data:`ACCEL_ANCHOR_CLIP_MPS2`, κ =
        :data:`ACCEL_ANCHOR_DAMPING` (a = 0 with one observed step; the anchor never goes
        backwards along u).
        """
        if self.config.goal_anchor == "origin":
            return None
        valid = batch["agent_valid"][:, 0]
        seen = valid[:, -1].unsqueeze(-1)
        xy = batch["agent_xy"][:, 0, -1]
        vel = torch.where(seen, batch["agent_vel"][:, 0, -1], torch.zeros_like(xy))
        t = self.config.future_steps * SAMPLE_STEP_S
        if self.config.goal_anchor == "velocity":
            return xy + vel * t
        return acceleration_anchor(batch["agent_xy"][:, 0], batch["agent_vel"][:, 0], valid, t)

    def trajectory(self, context: Tensor, goals: Tensor) -> Tensor:
        """Trajectories to the goals: (B, F) context, (B, K, 2) goals → (B, K, T, 2).

        Target frame, metres; each trajectory ends at its goal.
        """
        out: Tensor = self.trajectory_net(context, goals)
        return out


def acceleration_anchor(
    xy: Tensor,
    vel: Tensor,
    valid: Tensor,
    horizon_s: float,
    damping: float = ACCEL_ANCHOR_DAMPING,
    clip_mps2: float = ACCEL_ANCHOR_CLIP_MPS2,
) -> Tensor:
    """The ``acceleration`` goal anchor (docs/design.md "Density options"), target frame, metres.

    Args:
        xy: (B, H, 2) the targets' observed positions.
        vel: (B, H, 2) their velocities (m/s).
        valid: (B, H) which history steps are observed.
        horizon_s: t, the prediction horizon (s).
        damping: κ, the share of the observed change of speed carried over the horizon.
        clip_mps2: the bound on that change (m/s²).

    Returns:
        (B, 2) x_H + u · max(s·t + ½·κ·a·t², 0), u = v_H / s, s = |v_H|, a the change of speed
        since the first observed step per second, clipped; x_H where step H is unobserved.
    """
    seen = valid[:, -1]
    last_xy = xy[:, -1]
    v_last = torch.where(seen.unsqueeze(-1), vel[:, -1], torch.zeros_like(last_xy))
    first = valid.to(torch.int64).argmax(dim=1, keepdim=True)  # first observed step
    span_s = (valid.shape[1] - 1 - first.squeeze(1)).to(last_xy.dtype) * SAMPLE_STEP_S
    speed = v_last.norm(dim=-1)
    change = speed - vel.norm(dim=-1).gather(1, first).squeeze(1)
    accel = torch.where((span_s > 0) & seen, change / span_s.clamp_min(SAMPLE_STEP_S), 0.0).clamp(
        -clip_mps2, clip_mps2
    )
    dist = (speed * horizon_s + 0.5 * damping * accel * horizon_s**2).clamp_min(0.0)
    heading = v_last / speed.clamp_min(1e-6).unsqueeze(-1)
    return last_xy + heading * dist.unsqueeze(-1)


def snap_to_lanes(
    mu: Tensor, seg_start: Tensor, seg_end: Tensor, seg_valid: Tensor, scale_m: Tensor
) -> tuple[Tensor, Tensor]:
    """Soft projection of points onto the nearest lane segments.

    Each point μ_c is projected onto every segment [p0, p1] (the closest point of the segment);
    the anchor is the average of these projections weighted by
    ``softmax_s(−d_s² / (2 scale²))`` over the valid segments, d_s = |μ_c − proj_s(μ_c)|.
    It moves continuously with μ along a lane (derivative 1 along the segment) and not across
    it, and is a convex combination of segment points (it lies in the convex hull of the
    lanes). With no valid segment the anchor is 0 and the weights are 0.

    Args:
        mu: (B, C, 2) points (target frame, metres).
        seg_start: (B, S, 2) first end point of each segment.
        seg_end: (B, S, 2) second end point.
        seg_valid: (B, S) bool, segments that take part.
        scale_m: () softness of the nearest-segment choice, metres.

    Returns:
        anchors (B, C, 2); weights (B, C, S) (each row sums to 1 over the valid segments).
    """
    d = seg_end - seg_start  # (B, S, 2)
    len2 = (d * d).sum(-1).clamp_min(1e-9)  # (B, S)
    rel = mu.unsqueeze(2) - seg_start.unsqueeze(1)  # (B, C, S, 2)
    t = ((rel * d.unsqueeze(1)).sum(-1) / len2.unsqueeze(1)).clamp(0.0, 1.0)  # (B, C, S)
    proj = seg_start.unsqueeze(1) + t.unsqueeze(-1) * d.unsqueeze(1)  # (B, C, S, 2)
    dist2 = (mu.unsqueeze(2) - proj).pow(2).sum(-1)
    # a finite fill (not −inf): a scene without segments must not give NaN
    logits = (-dist2 / (2 * scale_m**2)).masked_fill(~seg_valid.unsqueeze(1), -1e9)
    has = seg_valid.any(dim=1).to(mu.dtype)[:, None, None]
    weights = torch.softmax(logits, dim=-1) * has
    anchors = (weights.unsqueeze(-1) * proj).sum(dim=2)
    return anchors, weights


class LaneAnchors(nn.Module):
    """Component means snapped onto the map crop's lanes (``GnevaConfig.goal_means = "lanes"``).

    The paper's head gives μ_c = goal_scale_m · MLP(context)_c; the mean is its soft projection
    onto the lane-centerline segments of the crop (:func:`snap_to_lanes`; all map segments
    where the crop has no centerline) plus a bounded offset,
    ``η_c = snap(μ_c) + ANCHOR_OFFSET_SCALE_M · tanh(MLP(context)_c)`` (docs/design.md
    "Density options"), with softness ``ANCHOR_SNAP_SCALE_M``. The snap is straight-through:
    its value is the point on the lane, its gradient the identity, so μ_c learns as in the
    paper's head (a projection's gradient slides μ along its lane, never across to another).

    Args:
        hidden_dim: F, the context feature width.
        num_components: C.
    """

    def __init__(self, hidden_dim: int, num_components: int) -> None:
        super().__init__()
        self.num_components = num_components
        self.offset_head = MLP(hidden_dim, num_components * D, hidden_dim)

    def forward(self, mu: Tensor, context: Tensor, batch: BatchLike) -> tuple[Tensor, Tensor]:
        """Lane-anchored means.

        Args:
            mu: (B, C, 2) the context head's means (target frame, metres).
            context: (B, F) context feature (for the offset).
            batch: Batch with ``map_points`` (B, P, L, 2), ``map_point_valid``, ``map_mask``,
                ``map_type``.

        Returns:
            eta (B, C, 2) the component means; anchors (B, C, 2) their points on the lanes.
        """
        pts: Tensor = batch["map_points"]
        b = pts.shape[0]
        valid = batch["map_point_valid"] & batch["map_mask"].unsqueeze(-1)
        seg = valid[..., :-1] & valid[..., 1:]  # (B, P, L - 1)
        codes = torch.tensor(_ANCHOR_MAP_CODES, device=pts.device)
        lane = seg & torch.isin(batch["map_type"], codes).unsqueeze(-1)
        has_lane = lane.flatten(1).any(dim=1)
        use = torch.where(has_lane[:, None, None], lane, seg).flatten(1)  # (B, S)
        xy = torch.where(valid.unsqueeze(-1), pts, torch.zeros_like(pts))
        start, end = xy[:, :, :-1].flatten(1, 2), xy[:, :, 1:].flatten(1, 2)
        # keep the used segments only (most of the padded (P, L - 1) grid is not a lane)
        keep = max(int(use.sum(dim=1).max()), 1)
        order = torch.argsort((~use).to(torch.int8), dim=1, stable=True)[:, :keep]
        take = order.unsqueeze(-1).expand(-1, -1, D)
        snapped, _ = snap_to_lanes(
            mu,
            torch.gather(start, 1, take),
            torch.gather(end, 1, take),
            torch.gather(use, 1, order),
            torch.tensor(ANCHOR_SNAP_SCALE_M, dtype=mu.dtype, device=mu.device),
        )
        # straight-through: the value is the snapped point, the gradient reaches μ as in the
        # paper's head (a pure projection would let μ slide along its lane but never across)
        anchors = mu + (snapped - mu).detach()
        offset = torch.tanh(self.offset_head(context).view(b, self.num_components, D))
        return anchors + ANCHOR_OFFSET_SCALE_M * offset, anchors


class GNeVA(GoalEncoder):
    """Goal-based Neural Variational Agent (spatial goal model + trajectory network).

    Args:
        config: Network sizes.
    """

    head_name = "gneva"

    def __init__(self, config: GnevaConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        f, c = cfg.hidden_size, cfg.num_components
        self.eta_head = MLP(f, c * D, f)
        self.beta_head = MLP(f, c, f)
        self.V_head = MLP(f, c * 3, f)
        self.nu_head = MLP(f, c, f)
        self.z_head = MLP(f, c, f)
        self.prior = NormalWishartPrior(c, cfg.eps, cfg.prior_beta0_init)
        self.trajectory_net = TrajectoryNetwork(f, cfg.future_steps, 2 * f)
        self.lane_anchors = LaneAnchors(f, c) if cfg.goal_means == "lanes" else None

    def forward(self, batch: BatchLike) -> SpatialOutput:
        """Posterior goal-distribution parameters and context feature for a batch.

        Args:
            batch: :mod:`gneva_data.batch` layout (tensors on this module's device).

        Returns:
            :class:`SpatialOutput` for the B target agents.
        """
        cfg = self.config
        c, eps = cfg.num_components, cfg.eps
        ctx, inter = self.encode(batch)
        b = ctx.shape[0]
        anchor = self.goal_anchor(batch)
        eta = cfg.goal_scale_m * self.eta_head(ctx).view(b, c, D)
        if anchor is not None:
            eta = eta + anchor.unsqueeze(1)
        if self.lane_anchors is not None:
            eta, _ = self.lane_anchors(eta, ctx, batch)
        beta = F.softplus(self.beta_head(ctx)) + eps
        v_raw = self.V_head(inter).view(b, c, 3)
        v_tril = cholesky_2x2(v_raw[..., :2], v_raw[..., 2], eps)
        nu = (D - 1) + F.softplus(self.nu_head(inter)) + eps
        context = ctx + inter
        return SpatialOutput(
            eta=eta,
            beta=beta,
            V_tril=v_tril,
            nu=nu,
            z_logits=self.z_head(context),
            context=context,
            anchor=anchor,
        )


@dataclass
class RegressionOutput:
    """K regressed goals per sample (target frame) of :class:`GoalRegressor`.

    Attributes:
        goals: (B, K, 2) goal positions, metres.
        logits: (B, K) confidence logits (softmax over K gives the confidences).
        context: (B, F) context feature (context branch + interaction branch).
    """

    goals: Tensor
    logits: Tensor
    context: Tensor


class GoalRegressor(GoalEncoder):
    """The point-estimate comparator: GNeVA's encoders with a deterministic goal head.

    GNeVA's encoders and trajectory network with a deterministic multi-modal goal head
    (K = ``num_components`` goals and confidence logits from the context feature, as the
    regression heads of HiVT / MultiPath-style models), trained by winner-takes-all
    regression + confidence cross-entropy (:func:`regression_loss`; docs/design.md "The
    point-estimate comparator").

    Args:
        config: Network sizes (``head = "regression"``).
    """

    head_name = "regression"

    def __init__(self, config: GnevaConfig | None = None) -> None:
        super().__init__(config)
        cfg = self.config
        f, k = cfg.hidden_size, cfg.num_components
        self.goal_head = MLP(f, k * D, f)
        self.confidence_head = MLP(f, k, f)
        self.trajectory_net = TrajectoryNetwork(f, cfg.future_steps, 2 * f)

    def forward(self, batch: BatchLike) -> RegressionOutput:
        """K goals, their confidence logits and the context feature for a batch."""
        ctx, inter = self.encode(batch)
        context = ctx + inter
        b = context.shape[0]
        goals = self.config.goal_scale_m * self.goal_head(context).view(b, -1, D)
        anchor = self.goal_anchor(batch)
        if anchor is not None:
            goals = goals + anchor.unsqueeze(1)
        return RegressionOutput(goals=goals, logits=self.confidence_head(context), context=context)


def regression_loss(
    goal: Tensor, out: RegressionOutput, valid: Tensor | None = None
) -> tuple[Tensor, dict[str, float]]:
    """Winner-takes-all goal regression + confidence cross-entropy, mean over valid samples.

    For each sample the goal closest to the ground truth (k*) is regressed with a smooth-L1
    (Huber, δ = 1 m) loss summed over x, y, and the confidences are trained towards k* by
    cross-entropy. :func:`regression_objective` adapts it to the training loop's loss
    signature.

    Returns:
        (scalar loss, floats for logging: loss, reg, ce, min_fde_m).
    """
    b = goal.shape[0]
    if valid is None:
        valid = torch.ones(b, dtype=torch.bool, device=goal.device)
    goal = torch.where(valid.unsqueeze(-1), goal, torch.zeros_like(goal))
    dist = (out.goals - goal.unsqueeze(1)).norm(dim=-1)  # (B, K)
    best = dist.argmin(dim=-1)
    chosen = out.goals[torch.arange(b, device=goal.device), best]
    reg = F.smooth_l1_loss(chosen, goal, reduction="none", beta=1.0).sum(-1)
    ce = F.cross_entropy(out.logits, best, reduction="none")
    w = valid.to(reg.dtype)
    n = w.sum().clamp_min(1.0)
    loss = ((reg + ce) * w).sum() / n
    logs = {
        "loss": float(loss.detach()),
        "reg": float((reg * w).sum().detach() / n),
        "ce": float((ce * w).sum().detach() / n),
        "min_fde_m": float((dist.detach().amin(-1) * w).sum() / n),
    }
    return loss, logs


def gneva_objective(config: GnevaConfig) -> SpatialLossFn:
    """GNeVA's stage-1 loss (``HeadSpec.loss``): −ELBO + CE with the config's density options.

    :func:`gneva_model.nn.distributions.spatial_loss` itself for the paper's options
    (``kl_weight = 1``, ``assignment = "elbo"``), else bound to ``config``'s.
    """
    from gneva_model.nn.distributions import spatial_loss

    if config.kl_weight == 1.0 and config.assignment == "elbo":
        return spatial_loss
    return functools.partial(spatial_loss, kl_weight=config.kl_weight, assignment=config.assignment)


def regression_objective(config: GnevaConfig) -> SpatialLossFn:
    """The comparator's stage-1 loss (``HeadSpec.loss``): :func:`regression_loss` (no prior)."""

    def loss(
        goal: Tensor, out: RegressionOutput, prior: object, valid: Tensor
    ) -> tuple[Tensor, dict[str, float]]:
        return regression_loss(goal, out, valid)

    return loss


def head_loss(spec: HeadSpec, config: GnevaConfig) -> SpatialLossFn:
    """The stage-1 loss of head ``spec`` for a model built from ``config`` (``HeadSpec.loss``)."""
    return cast(SpatialLossFn, spec.loss_for(config))


def build_model(config: GnevaConfig | None = None) -> GNeVA | GoalRegressor:
    """The model that ``config.head`` names (its class from the head registry)."""
    cfg = (config or GnevaConfig()).validate()
    model = get_head(cfg.head).model_class()(cfg)
    assert isinstance(model, GNeVA | GoalRegressor)
    return model
