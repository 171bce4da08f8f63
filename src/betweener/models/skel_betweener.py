"""SKEL-Betweener (Agrawal et al. 2024, section 3): joint encoder, skeletal
transformer and joint decoder.

Every node (t, j) of a window carries two vectors of width h: ``emb`` (who
and where: the joint, the frame, which of its values are known) and
``state`` (what: position, orientation, contact). A skeletal transformer
layer lets each node attend to its spatial neighbours at the same frame
(itself, its parent, its children) and to the same joint at nearby frames,
with queries and keys from ``emb`` and values from ``state`` (eq. 4), then
applies a feed-forward network with a residual (eq. 5).

The neighbourhood is fixed, so the attention is computed per frame as a
masked J x J block (J is the small, fixed joint count) plus one score per
temporal offset: the cost is linear in T * J and no (T * J)^2 matrix is
ever formed.

Constrained nodes (a position or orientation given) have their encoded
state re-injected at the input of every layer, so a constraint acts at
every depth; the last layer's output is decoded as is, so their own
orientation still gets refined from context.

Beyond the paper (docs/model.md, "Beyond the paper"), each measured:

- **Whole-pose context** (``pose_context``): every layer adds to each node a
  summary of all nodes of its frame, so a joint sees the whole pose, not
  only its skeletal neighbours (``pose_pool_first``: a map of the frame's
  mean node rather than a mean of every node's map, a J-th of the work).
- **Smooth corrections** (``smooth_output``): the decoder's position and
  orientation corrections pass through a least-acceleration smoother over
  frames that is zero at both ends of the window (exactly diagonal in the
  sine basis), so jitter cannot be made frame by frame.
- **Stride** (``stride_input``): a window may hold every s-th frame of a
  shot (coarse-to-fine generation of long shots, inference.py); the frame
  encoding reads real time (frame index x s) and the state sees log2 s.

An editing model (``ModelConfig.editing``, SKEL-Betweener* of section 4)
starts from a base motion instead: its given values where the masks are
set, the base motion everywhere else.

The decoder predicts corrections to the interpolated initial guess (its
last layer starts at zero, so the untrained model returns the guess):
global positions, global 6D orientations and foot contacts. Orientations
become local rotations through the hierarchy, and the output motion is
the root position plus local rotations through forward kinematics, so
bone lengths are exact. Keyframe frames are returned exactly as given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from betweener.core.kinematics import forward_kinematics, global_positions, global_to_local
from betweener.core.rotations import (
    matrix_geodesic_distance,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rotation_6d_to_matrix,
)
from betweener.models.features import FEATURES, base_guess, features, initial_guess
from betweener.models.masks import Masks


@dataclass
class ModelConfig:
    """Architecture of SKEL-Betweener; the defaults are the CPU preset.

    The CPU preset is sized by measurement (docs/model.md): 8 layers with a
    temporal radius of 2 reach 16 frames, more than half the longest window,
    at several times the training throughput of 16 layers of radius 1.
    """

    width: int = 64             # h, the width of Node_emb and Node_state
    layers: int = 8             # N skeletal transformer layers (paper: 18)
    heads: int = 2
    ffn_mult: int = 2           # hidden width of the feed-forward network, in units of h
    time_encoding: int = 16     # channels of the sinusoidal frame encoding inside Node_emb
    temporal_radius: int = 2    # attend to the same joint at t-r .. t+r (paper: 1)
    # SKEL-Betweener* (section 4, models/base_motion.py): node states start from a base motion
    # (Inputs.base) instead of the interpolated guess; the architecture is the same
    editing: bool = False
    # beyond the paper (module docstring); a checkpoint without these fields had none of them
    pose_context: bool = True   # a per-frame summary of all nodes added to each node in every layer
    pose_pool_first: bool = True  # the summary maps the frame's mean node (T h^2 per layer, not T J h^2)
    smooth_output: float = 2.0  # lambda of the corrections' smoother over frames (0: none)
    reach_spread: float = 64.0  # lambda of the smoother whose columns spread a constrained node's reach
    stride_input: bool = True   # windows may hold every s-th frame; s is an input

    def __post_init__(self):
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be a multiple of heads {self.heads}")
        if self.width <= self.time_encoding + 3:
            raise ValueError("width must exceed time_encoding + 3 (the masks)")


# The decoder's outputs are corrections in these units (m, 6D components): an
# optimizer step moves a weight by about the learning rate, and in meters that
# would be far coarser than the centimetres the guess is off by.
POSITION_SCALE = 0.05
ROTATION_SCALE = 0.1

# what a checkpoint written before these options existed was built with
LEGACY = {"pose_context": False, "pose_pool_first": False, "smooth_output": 0.0, "stride_input": False}


PRESETS = {
    "cpu": ModelConfig(),
    "cpu-paper": ModelConfig(**LEGACY),  # the paper's design at the CPU size: Table 1's ablation row
    "paper": ModelConfig(width=128, layers=18, heads=8, ffn_mult=4, time_encoding=32, temporal_radius=1),
}


def spatial_neighbours(parents: Sequence[int]) -> torch.Tensor:
    """(J, J) bool: node j attends to node k at the same frame (self, parent, children)."""
    j = len(parents)
    adj = torch.eye(j, dtype=torch.bool)
    for child, parent in enumerate(parents):
        if parent >= 0:
            adj[child, parent] = adj[parent, child] = True
    return adj


def frame_encoding(frames: int, channels: int, stride: torch.Tensor) -> torch.Tensor:
    """Sinusoidal encoding (B, T, C) of each sample's time in frames, index x ``stride`` (B,)
    (Vaswani et al. 2017): a coarse window's samples are encoded where they are in the shot."""
    t = torch.arange(frames, dtype=torch.float32, device=stride.device)[None, :, None] * stride.float()[:, None, None]
    freq = torch.exp(torch.arange(0, channels, 2, dtype=torch.float32, device=stride.device)
                     * (-math.log(1e4) / channels))
    return torch.stack([torch.sin(t * freq), torch.cos(t * freq)], dim=-1).flatten(-2)  # (B, T, C) sin/cos pairs


def dirichlet_smoother(frames: int, strength: float, device=None) -> torch.Tensor:
    """(T, T) least-acceleration smoother of a signal that is zero at frames 0 and T-1.

    ``S @ x`` minimises ``|y - x|^2 + strength * |D2 y|^2`` over y with y = 0 at
    both ends (D2 the second difference). The sine basis sin(pi k n / (T-1))
    diagonalises D2 under those ends, so S is that basis with gains
    ``1 / (1 + strength * e_k^2)``, e_k = 4 sin^2(pi k / (2 (T-1))): plain
    tensor products, which trace and export like the rest of the model.
    Half the amplitude passes at about ``strength^(-1/4)`` radians per frame.
    """
    n = max(frames - 1, 1)
    k = torch.arange(1, n, dtype=torch.float32, device=device)                        # (T-2,)
    basis = torch.sin(math.pi * k[:, None] * k[None, :] / n)                         # (T-2, T-2) frame x mode
    gain = 1.0 / (1.0 + strength * (4 * torch.sin(math.pi * k / (2 * n)) ** 2) ** 2)
    inner = (basis * gain) @ basis.T * (2.0 / n)
    return nn.functional.pad(inner, (1, 1, 1, 1))                                     # (T, T), zero rows at the ends


@dataclass
class NodeEmbedding:
    """Node_emb = [W_emb 1_A(j), PE(t), masks] (eq. 3), kept as its three parts.

    A linear map of the concatenation is the sum of linear maps of the parts,
    and two parts depend on j or t alone: every layer's queries and keys then
    cost a few broadcast additions instead of a matrix product over all nodes.
    """

    joint: torch.Tensor   # (J, hj) learned joint embedding
    time: torch.Tensor    # (B, T, te) sinusoidal frame encoding
    masks: torch.Tensor   # (B, T, J, 3) position / orientation / contact given

    def project(self, linear: nn.Linear) -> torch.Tensor:
        """``linear`` applied to Node_emb, (B, T, J, out)."""
        hj, te = self.joint.shape[-1], self.time.shape[-1]
        w = linear.weight                                             # (out, hj + te + 3)
        joint = self.joint @ w[:, :hj].T                               # (J, out)
        time = self.time @ w[:, hj:hj + te].T + linear.bias            # (B, T, out)
        return self.masks @ w[:, -3:].T + (time[:, :, None] + joint)  # (B, T, J, out)

    def full(self) -> torch.Tensor:
        """The concatenated Node_emb (B, T, J, h), as eq. 3 writes it."""
        b, t, j, _ = self.masks.shape
        return torch.cat([self.joint.expand(b, t, j, -1), self.time[:, :, None].expand(b, t, j, -1),
                          self.masks], dim=-1)


class JointEncoder(nn.Module):
    """Features and masks of each node -> Node_emb and Node_state (both h wide)."""

    def __init__(self, cfg: ModelConfig, joints: int):
        super().__init__()
        self.cfg = cfg
        self.joint = nn.Embedding(joints, cfg.width - cfg.time_encoding - 3)  # W_emb 1_A(j), eq. 1
        inputs = FEATURES + 3 + 3 + int(cfg.stride_input)
        self.state = nn.Sequential(nn.Linear(inputs, cfg.width), nn.GELU(), nn.Linear(cfg.width, cfg.width))

    def forward(self, x: torch.Tensor, reach: torch.Tensor, known: torch.Tensor,
                stride: torch.Tensor) -> tuple[NodeEmbedding, torch.Tensor]:
        """x (B, T, J, 10) features, reach (B, T, J, 3), known (B, T, J, 3) masks, stride (B,)
        -> Node_emb, Node_state (B, T, J, h)."""
        emb = NodeEmbedding(self.joint.weight, frame_encoding(x.shape[1], self.cfg.time_encoding, stride), known)
        parts = [x, reach, known]
        if self.cfg.stride_input:
            parts.append(torch.log2(stride.to(x.dtype))[:, None, None, None].expand(*x.shape[:3], 1))
        # fp32 even under bfloat16 autocast: 8 bits of mantissa would round a 3 m position to 1.6 cm
        with torch.autocast(x.device.type, enabled=False):
            return emb, self.state(torch.cat(parts, dim=-1).float())


def _frames_apart(x: torch.Tensor, y: torch.Tensor, offset: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The frames of x (B, T, ...) that have a frame ``offset`` later in y, paired with those."""
    t = x.shape[1]
    return (x[:, :t - offset], y[:, offset:]) if offset > 0 else (x[:, -offset:], y[:, :t + offset])


def _pad_frames(x: torch.Tensor, offset: int, frames: int, fill: float) -> torch.Tensor:
    """Inverse of the slicing in _frames_apart: put x back on all ``frames``, ``fill`` elsewhere."""
    pad = x.new_full((x.shape[0], abs(offset)) + x.shape[2:], fill)
    return torch.cat([x, pad] if offset > 0 else [pad, x], dim=1)


class SkeletalAttention(nn.Module):
    """Multi-head attention over each node's skeletal and temporal neighbours (eq. 4).

    Spatial neighbours are a masked J x J block per frame (one batched matrix
    product); each temporal offset adds one score per node, computed on
    aligned frame slices, and all of a node's scores share one softmax.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        h = cfg.width
        self.heads, self.radius = cfg.heads, cfg.temporal_radius
        self.qk = nn.Linear(h, 2 * h)
        self.value = nn.Linear(h, h)
        self.out = nn.Linear(h, h)

    def forward(self, emb: NodeEmbedding, state: torch.Tensor, spatial_bias: torch.Tensor) -> torch.Tensor:
        """state (B, T, J, h); spatial_bias (J, J): 0 between neighbours, -inf elsewhere -> update (B, T, J, h)."""
        b, t, j, h = state.shape
        nh, d = self.heads, h // self.heads
        qk = emb.project(self.qk).view(b, t, j, 2, nh, d).permute(3, 0, 1, 4, 2, 5).contiguous()  # (2, B, T, H, J, d)
        q, k = qk[0] * d ** -0.5, qk[1]
        v = self.value(state).view(b, t, j, nh, d).transpose(2, 3).contiguous()                  # (B, T, H, J, d)
        scores = [q @ k.transpose(-1, -2) + spatial_bias]                                        # (B, T, H, J, J)
        offsets = [o for o in range(-self.radius, self.radius + 1) if o != 0]
        for o in offsets:  # the same joint o frames away; none beyond the window's ends
            qs, ks = _frames_apart(q, k, o)
            scores.append(_pad_frames((qs * ks).sum(-1), o, t, float("-inf"))[..., None])    # (B, T, H, J, 1)
        attn = torch.cat(scores, dim=-1).softmax(dim=-1).to(v.dtype)                            # (B, T, H, J, J + 2r)
        out = attn[..., :j] @ v                                                                  # (B, T, H, J, d)
        for i, o in enumerate(offsets):
            a, vs = _frames_apart(attn[..., j + i, None], v, o)
            out = out + _pad_frames(a * vs, o, t, 0.0)
        return self.out(out.transpose(2, 3).reshape(b, t, j, h))


class PoseContext(nn.Module):
    """Each node gets a summary of every node of its frame (the whole pose).

    Skeletal attention only reaches a joint's parent and children, so the
    pose as a whole (TwoStage's token per frame) takes many layers to see.
    The summary is a mean over joints of per-node features (a set function,
    so it needs no joint order), mapped back to the width and added to every
    node; that map starts at zero, so a layer begins as it was without it.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        h = cfg.width
        self.pool_first = cfg.pose_pool_first
        self.norm = nn.LayerNorm(h)
        self.gather = nn.Linear(h, h)
        self.spread = nn.Linear(h, h)
        nn.init.zeros_(self.spread.weight)
        nn.init.zeros_(self.spread.bias)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        """(B, T, J, h) -> the per-frame update (B, T, 1, h), added to every joint."""
        if self.pool_first:  # a J-th of the work, on the drag step's network pass (cost measured: docs/model.md)
            pooled = nn.functional.gelu(self.gather(self.norm(state.mean(dim=2, keepdim=True))))  # (B, T, 1, h)
        else:
            pooled = nn.functional.gelu(self.gather(self.norm(state))).mean(dim=2, keepdim=True)  # (B, T, 1, h)
        return self.spread(pooled)


class SkeletalLayer(nn.Module):
    """state' = MHA(Q = K = emb, V = state) (+ the pose context); state = FCN(state') + state (eq. 5)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        h = cfg.width
        self.norm = nn.LayerNorm(h)
        self.attention = SkeletalAttention(cfg)
        self.pose = PoseContext(cfg) if cfg.pose_context else None
        self.ffn = nn.Sequential(nn.LayerNorm(h), nn.Linear(h, cfg.ffn_mult * h), nn.GELU(),
                                 nn.Linear(cfg.ffn_mult * h, h))

    def forward(self, emb: NodeEmbedding, state: torch.Tensor, spatial_bias: torch.Tensor) -> torch.Tensor:
        mixed = state + self.attention(emb, self.norm(state), spatial_bias)
        if self.pose is not None:
            mixed = mixed + self.pose(mixed)
        return state + self.ffn(mixed)


class JointDecoder(nn.Module):
    """Node states -> corrections to the initial guess: position (3), 6D (6), contact logit (1),
    and with ``smooth_output`` a reach (position 3, 6D 6) used at frames that hold a constraint, which the
    model spreads over its neighbouring frames as one smooth bump (SkelBetweener.forward)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        h = cfg.width
        self.net = nn.Sequential(nn.LayerNorm(h), nn.Linear(h, h), nn.GELU(), nn.Linear(h, FEATURES))
        self.reach = nn.Linear(h, 9) if cfg.smooth_output > 0 else None
        for layer in (self.net[-1], self.reach):  # the untrained model returns the interpolated guess
            if layer is not None:
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, T, J, h) -> corrections (B, T, J, 10) and reaches (B, T, J, 9) (None without a smoother)."""
        # fp32 even under bfloat16 autocast: these are centimetre-scale corrections
        with torch.autocast(state.device.type, enabled=False):
            hidden = self.net[:-1](state.float())
            return self.net[-1](hidden), None if self.reach is None else self.reach(hidden)


@dataclass
class Inputs:
    """What the model is given, for a batch of windows of T frames.

    Attributes:
        positions: (B, T, J, 3) global positions, read where ``masks.position`` is set.
        rotations: (B, T, J, 4) global orientations (quaternions), read where ``masks.rotation`` is set.
        contacts: (B, T, J) contact labels, read where ``masks.contact`` is set.
        local_rotations: (B, T, J, 4) local rotations, read on keyframe frames.
        root_positions: (B, T, 3) root positions, read on keyframe frames.
        offsets: (B, J, 3) bone offsets, meters.
        masks: which entries are given; keyframe frames are set in every mask.
        base: for an editing model, the base motion to keep: global positions
            (B, T, J, 3), global orientations (B, T, J, 4) and contacts (B, T, J).
        stride: (B,) frames of the shot between two samples of the window
            (default 1: every frame).
    """

    positions: torch.Tensor
    rotations: torch.Tensor
    contacts: torch.Tensor
    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    offsets: torch.Tensor
    masks: Masks
    base: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None
    stride: torch.Tensor | None = None

    def strides(self) -> torch.Tensor:
        """(B,) the stride of every window (ones when none is given)."""
        if self.stride is None:
            return torch.ones(self.positions.shape[0], device=self.positions.device)
        return self.stride


@dataclass
class Outputs:
    """The model's motion for a batch (rotations as matrices).

    ``positions``/``rotations`` are the decoder's global predictions (used for
    supervision); ``local_rotations``, ``root_positions``, ``fk_positions``
    and ``fk_rotations`` are the motion itself, through forward kinematics.
    """

    positions: torch.Tensor       # (B, T, J, 3) decoder global positions
    rotations: torch.Tensor       # (B, T, J, 3, 3) decoder global orientations
    contacts: torch.Tensor        # (B, T, J) in [0, 1] on feet, 0 elsewhere
    local_rotations: torch.Tensor  # (B, T, J, 3, 3)
    root_positions: torch.Tensor  # (B, T, 3)
    fk_positions: torch.Tensor    # (B, T, J, 3)
    fk_rotations: torch.Tensor    # (B, T, J, 3, 3)


class SkelBetweener(nn.Module):
    """The whole model on one skeleton (its hierarchy and feet)."""

    def __init__(self, cfg: ModelConfig, parents: Sequence[int], feet: Sequence[int]):
        super().__init__()
        self.cfg = cfg
        self.parents, self.feet = tuple(int(p) for p in parents), tuple(int(f) for f in feet)
        bias = torch.zeros(len(self.parents), len(self.parents))
        self.register_buffer("spatial_bias", bias.masked_fill(~spatial_neighbours(self.parents), float("-inf")),
                             persistent=False)
        is_foot = torch.zeros(len(self.parents), dtype=torch.bool)
        is_foot[list(self.feet)] = True
        self.register_buffer("is_foot", is_foot, persistent=False)
        self.encoder = JointEncoder(cfg, len(self.parents))
        self.layers = nn.ModuleList(SkeletalLayer(cfg) for _ in range(cfg.layers))
        self.decoder = JointDecoder(cfg)

    def forward(self, inputs: Inputs) -> Outputs:
        m = inputs.masks
        if self.cfg.editing:
            if inputs.base is None:
                raise ValueError("an editing model (SKEL-Betweener*) needs a base motion (Inputs.base)")
            pos0, rot0, con0 = base_guess(inputs.positions, inputs.rotations, inputs.contacts, m, *inputs.base,
                                          self.feet)
        else:
            pos0, rot0, con0 = initial_guess(inputs.positions, inputs.rotations, inputs.contacts, m, self.feet)
        x = features(pos0, rot0, con0)                                                # (B, T, J, 10)
        known = torch.stack([m.position, m.rotation, m.contact], dim=-1).to(x.dtype)  # (B, T, J, 3)
        emb, state0 = self.encoder(x, self._reach(pos0, rot0, inputs.offsets), known, inputs.strides())
        constrained = (m.position | m.rotation)[..., None]                            # (B, T, J, 1)
        state = state0
        for layer in self.layers:
            state = layer(emb, torch.where(constrained, state0, state), self.spatial_bias)
        delta, reach = self.decoder(state)                                             # (B, T, J, 10), (B, T, J, 9)
        motion = delta[..., :9]
        if reach is not None:
            # free corrections are smoothed over frames; at a frame that holds a constraint every
            # node also has a reach, spread over the neighbouring frames as one bump (a wider
            # smoother's column, 1 at its own frame): every node, since a hand is reached by
            # turning the arm, whose nodes are not the constrained one
            smoother = dirichlet_smoother(x.shape[1], self.cfg.smooth_output, x.device)  # (T, T)
            spread = dirichlet_smoother(x.shape[1], self.cfg.reach_spread, x.device)
            bumps = spread / spread.diagonal().clamp(min=1e-6)[None, :]                  # (T, T), column t: bump at t
            interior = constrained.any(dim=2, keepdim=True) & ~m.keyframes[..., None, None]  # (B, T, 1, 1)
            motion = (torch.einsum("st,btjc->bsjc", smoother, motion)
                      + torch.einsum("st,btjc->bsjc", bumps, reach * interior))
        positions = x[..., :3] + POSITION_SCALE * motion[..., :3]
        rotations = rotation_6d_to_matrix(x[..., 3:9] + ROTATION_SCALE * motion[..., 3:9])
        contacts = torch.where(m.contact, inputs.contacts, torch.sigmoid(delta[..., 9]))
        contacts = contacts * self.is_foot
        with torch.autocast(x.device.type, enabled=False):  # kinematics in fp32: errors compound down the chain
            return self._motion(positions, rotations, contacts, inputs)

    def _reach(self, pos0: torch.Tensor, rot0: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
        """(B, T, J, 3): how far each joint of the guess is from where the guessed orientations put it.

        The guess interpolates positions and orientations separately, so a
        position constraint on a hand is met by the hand's position but not by
        the arm's orientations; this vector shows each node that gap (an IK
        error to close), which the model would otherwise have to infer by
        running the kinematics itself.
        """
        with torch.autocast(pos0.device.type, enabled=False):
            fk = global_positions(quaternion_to_matrix(rot0.float()), pos0[..., 0, :].float(),
                                  offsets[:, None].float(), self.parents)
            return pos0.float() - fk

    def _motion(self, positions, rotations, contacts, inputs: Inputs) -> Outputs:
        """Decoder outputs -> the motion: local rotations and root through FK, keyframes exact."""
        key = inputs.masks.keyframes                                                   # (B, T)
        local = global_to_local(rotations, self.parents)
        local = torch.where(key[..., None, None, None], quaternion_to_matrix(inputs.local_rotations), local)
        root = torch.where(key[..., None], inputs.root_positions, positions[..., 0, :])
        fk_rot, fk_pos = forward_kinematics(local, root, inputs.offsets[:, None], self.parents)
        return Outputs(positions, rotations, contacts, local, root, fk_pos, fk_rot)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def inputs_from_windows(w, masks: Masks) -> Inputs:
    """Training inputs from canonical windows (data.Windows): every value is the truth."""
    return Inputs(w.positions, w.rotations, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks,
                  stride=w.strides())


# ---- losses (section 3.5, eqs. 6-13) ---------------------------------------

@dataclass
class LossWeights:
    """Loss weights; positions (m) weigh 4x rotations (rad), which puts a typical
    3 cm position error on a par with the 0.13 rad orientation error of the guess."""

    position: float = 4.0        # w_pos, eq. 9 (decoder global positions)
    rotation: float = 1.0        # w_rot, eq. 9 (local + global geodesic)
    fk_position: float = 4.0     # beyond the paper: the same L2 on the FK positions users see
    ik: float = 10.0             # w_IK, eq. 12, on the FK positions (see losses())
    fk: float = 1.0              # w_FK, eq. 12
    contact: float = 0.5         # eq. 13, contact L2
    foot_velocity: float = 0.5   # eq. 13, contact x foot velocity
    # beyond the paper: the FK positions' accelerations against the truth's; without it the
    # motion's mean acceleration was 2.5x the truth's at step 5,500 (jitter users see at once)
    smoothness: float = 4.0
    # beyond the paper: the FK positions' velocities against the truth's (a sliding foot, a
    # drifting hand between samples); 0 in checkpoints that predate it (train.TrainConfig.from_dict)
    velocity: float = 2.0


def _velocity(positions: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3) -> (B, T-1, J, 3) first differences over frames."""
    return positions[:, 1:] - positions[:, :-1]


def _acceleration(positions: torch.Tensor) -> torch.Tensor:
    """(B, T, J, 3) -> (B, T-2, J, 3) second differences over frames."""
    return positions[:, 2:] - 2 * positions[:, 1:-1] + positions[:, :-2]


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.to(x.dtype)
    return (x * mask).sum() / mask.sum().clamp(min=1.0)


def losses(out: Outputs, w, masks: Masks, feet: Sequence[int], weights: LossWeights,
           targets: tuple[torch.Tensor, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """The paper's loss terms and their weighted sum ``total``.

    Windows ``w`` hold the truth; ``targets`` (positions (B, T, J, 3), global
    rotations (B, T, J, 3, 3)) are the constraint values the handle terms aim
    at where they differ from the truth (default: the truth).
    """
    true_rot = quaternion_to_matrix(w.rotations)
    target_pos, target_rot = (w.positions, true_rot) if targets is None else targets
    true_local = quaternion_to_matrix(w.local_rotations)
    pos_err = (out.positions - w.positions).norm(dim=-1)            # (B, T, J)
    fk_err = (out.fk_positions - w.positions).norm(dim=-1)
    rot_err = matrix_geodesic_distance(out.fk_rotations, true_rot)
    terms = {
        "pos": pos_err.mean(),                                       # eq. 7
        "rot": matrix_geodesic_distance(out.local_rotations, true_local).mean() + rot_err.mean(),  # eq. 8
        "fk_pos": fk_err.mean(),
        # eq. 10 on the FK positions: the decoder's own positions equal the
        # constraints from the start (the guess holds them), so on those the
        # term would vanish untrained and never ask the motion to reach them
        "ik": _masked_mean((out.fk_positions - target_pos).norm(dim=-1), masks.constrained().position),
        "fk": _masked_mean(matrix_geodesic_distance(out.fk_rotations, target_rot),
                           masks.constrained().rotation),  # eq. 11
    }
    feet = list(feet)
    if feet:
        pred_c, true_c = out.contacts[..., feet], w.contacts[..., feet]     # (B, T, F)
        vel = (out.fk_positions[:, 1:, feet] - out.fk_positions[:, :-1, feet]).norm(dim=-1)  # (B, T-1, F)
        terms["contact"] = (pred_c - true_c).abs().mean()                  # eq. 13, first term
        terms["foot_vel"] = (pred_c[:, 1:] * vel).mean()                    # eq. 13, second term
    else:
        terms["contact"] = terms["foot_vel"] = pos_err.new_zeros(())
    terms["smooth"] = (_acceleration(out.fk_positions) - _acceleration(w.positions)).norm(dim=-1).mean()
    terms["vel"] = (_velocity(out.fk_positions) - _velocity(w.positions)).norm(dim=-1).mean()
    terms["total"] = (weights.position * terms["pos"] + weights.rotation * terms["rot"]
                      + weights.fk_position * terms["fk_pos"] + weights.ik * terms["ik"] + weights.fk * terms["fk"]
                      + weights.contact * terms["contact"] + weights.foot_velocity * terms["foot_vel"]
                      + weights.smoothness * terms["smooth"] + weights.velocity * terms["vel"])
    return terms


def constrained_inputs(w, masks: Masks, positions: torch.Tensor, rotations: torch.Tensor) -> Inputs:
    """Inputs from windows whose sparse constraints hold ``positions`` (B, T, J, 3) and global
    ``rotations`` (B, T, J, 3, 3) instead of the truth (keyframes keep the truth)."""
    sparse = masks.constrained()
    quats = torch.where(sparse.rotation[..., None], matrix_to_quaternion(rotations), w.rotations)
    positions = torch.where(sparse.position[..., None], positions, w.positions)
    return Inputs(positions, quats, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks,
                  stride=w.strides())
