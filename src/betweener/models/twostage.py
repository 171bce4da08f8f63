"""TwoStage (Qin et al. 2022), adapted as SKEL-Betweener's section 5 adapts it.

The original in-betweens from dense past context and a target frame; the
paper's adaptation, used here, gives it what SKEL-Betweener gets: world-space
inputs (canonical global positions and orientations), only the two boundary
frames, and the sparse joint-level constraints through masks. What stays is
its design: one token per *frame* (the whole pose, all joints entangled in
one embedding), a learned keyframe embedding, self-attention over all frames
with learned relative position embeddings, and two stages:

- the **Context Transformer** turns the known values into a complete but
  coarse motion;
- the **Detail Transformer** reads that motion back, with the known values
  put in again, and refines it (plus foot contacts).

A constraint therefore enters once, at the input of each stage, unlike in
SKEL-Betweener, where constrained nodes are re-injected at every layer.

Choices where the adaptation is open (docs/results.md): gaps in the input
are filled with the same interpolated guess SKEL-Betweener starts from, and
both stages predict corrections to their input motion, with zero-initialised
output layers, so the untrained model returns the guess; the two models
then differ in their architecture and losses only. Each stage outputs local
rotations (6D) and the root position; the motion goes through forward
kinematics, and keyframe frames are returned exactly as given.

Losses, Qin et al.'s: L1 on local rotations (6D) and on FK global positions
for each stage, plus, for the Detail stage, L1 on foot contacts and foot
sliding (foot velocity times the predicted contact). No term singles out the
constrained entries.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import nn

from betweener.core.kinematics import forward_kinematics, global_to_local
from betweener.core.rotations import matrix_to_rotation_6d, quaternion_to_matrix, rotation_6d_to_matrix
from betweener.models.features import features, initial_guess
from betweener.models.skel_betweener import POSITION_SCALE, ROTATION_SCALE, Inputs, Outputs

KEYFRAME, CONSTRAINED, FREE = 0, 1, 2  # a frame's kind, for the keyframe embedding


@dataclass
class TwoStageConfig:
    """Both stages' size. The defaults (2.6 M parameters, against 0.28 M for SKEL-Betweener's
    CPU preset) train about 4x more windows per second than that preset on this CPU: one
    token per frame makes its attention cheap, so an equal wall-clock budget gives it more
    steps, not fewer."""

    width: int = 192           # d_model
    layers: int = 4            # per stage
    heads: int = 4
    ffn_mult: int = 2
    max_distance: int = 32     # relative positions are clipped to +-max_distance frames

    def __post_init__(self):
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be a multiple of heads {self.heads}")


@dataclass
class TwoStageLossWeights:
    rotation: float = 1.0       # L1 on local 6D
    position: float = 1.0       # L1 on FK global positions (m)
    contact: float = 0.5
    foot_sliding: float = 0.5


class RelativeAttention(nn.Module):
    """Self-attention over frames with a learned embedding of each pair's distance
    added to the keys (Shaw et al. 2018), as the TwoStage transformers use."""

    def __init__(self, cfg: TwoStageConfig):
        super().__init__()
        self.heads, self.max_distance = cfg.heads, cfg.max_distance
        self.qkv = nn.Linear(cfg.width, 3 * cfg.width)
        self.relative = nn.Embedding(2 * cfg.max_distance + 1, cfg.width // cfg.heads)
        self.out = nn.Linear(cfg.width, cfg.width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, d = x.shape
        nh, dh = self.heads, d // self.heads
        q, k, v = self.qkv(x).view(b, t, 3, nh, dh).permute(2, 0, 3, 1, 4)              # each (B, H, T, dh)
        frames = torch.arange(t, device=x.device)
        distance = (frames[None, :] - frames[:, None]).clamp(-self.max_distance, self.max_distance)
        rel = self.relative(distance + self.max_distance).to(q.dtype)                     # (T, T, dh)
        scores = q @ k.transpose(-1, -2) + torch.einsum("bhid,ijd->bhij", q, rel)        # (B, H, T, T)
        attn = (scores * dh ** -0.5).softmax(dim=-1)
        return self.out((attn @ v).transpose(1, 2).reshape(b, t, d))


class Block(nn.Module):
    """Pre-norm transformer encoder block."""

    def __init__(self, cfg: TwoStageConfig):
        super().__init__()
        d = cfg.width
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)
        self.attention = RelativeAttention(cfg)
        self.ffn = nn.Sequential(nn.Linear(d, cfg.ffn_mult * d), nn.GELU(), nn.Linear(cfg.ffn_mult * d, d))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attention(self.norm1(x))
        return x + self.ffn(self.norm2(x))


class Stage(nn.Module):
    """Frame tokens (B, T, in) + the frame kinds (B, T) -> per-frame outputs (B, T, out)."""

    def __init__(self, cfg: TwoStageConfig, inputs: int, outputs: int):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(inputs, cfg.width), nn.GELU(), nn.Linear(cfg.width, cfg.width))
        self.kind = nn.Embedding(3, cfg.width)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.layers))
        self.head = nn.Sequential(nn.LayerNorm(cfg.width), nn.Linear(cfg.width, outputs))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def forward(self, tokens: torch.Tensor, kinds: torch.Tensor) -> torch.Tensor:
        with torch.autocast(tokens.device.type, enabled=False):  # meters in, fp32 as SKEL-Betweener's encoder
            x = self.embed(tokens.float())
        x = x + self.kind(kinds)
        for block in self.blocks:
            x = block(x)
        with torch.autocast(x.device.type, enabled=False):
            return self.head(x.float())


@dataclass
class StageMotion:
    """One stage's motion: local rotations (B, T, J, 3, 3), root (B, T, 3), FK results, contacts (B, T, J)."""

    local_rotations: torch.Tensor
    root_positions: torch.Tensor
    fk_positions: torch.Tensor
    fk_rotations: torch.Tensor
    contacts: torch.Tensor


class TwoStage(nn.Module):
    """The adapted TwoStage model on one skeleton; ``forward`` takes and returns what SkelBetweener does."""

    def __init__(self, cfg: TwoStageConfig, parents: Sequence[int], feet: Sequence[int]):
        super().__init__()
        self.cfg = cfg
        self.parents, self.feet = tuple(int(p) for p in parents), tuple(int(f) for f in feet)
        j = len(self.parents)
        tokens = j * (10 + 3)     # per joint: position, 6D, contact and the three masks
        motion = j * 6 + 3        # local 6D per joint and the root position
        self.context = Stage(cfg, tokens, motion)
        self.detail = Stage(cfg, tokens, motion + len(self.feet))

    def forward(self, inputs: Inputs, with_context: bool = False):
        """The final (Detail) outputs; with ``with_context``, (Context stage motion, outputs)
        for the losses (through forward, so that DDP sees the call)."""
        ctx, out = self._stages(inputs)
        return (ctx, out) if with_context else out

    def _stages(self, inputs: Inputs) -> tuple[StageMotion, Outputs]:
        m = inputs.masks
        b, t, j = m.position.shape
        pos0, rot0, con0 = initial_guess(inputs.positions, inputs.rotations, inputs.contacts, m, self.feet)
        known = torch.stack([m.position, m.rotation, m.contact], dim=-1).to(pos0.dtype)      # (B, T, J, 3)
        kinds = torch.full((b, t), FREE, dtype=torch.long, device=pos0.device)
        kinds = torch.where((m.position | m.rotation).any(dim=-1), CONSTRAINED, kinds)
        kinds = torch.where(m.keyframes, KEYFRAME, kinds)
        guess_local = global_to_local(quaternion_to_matrix(rot0.float()), self.parents)       # (B, T, J, 3, 3)
        tokens = torch.cat([features(pos0, rot0, con0), known], dim=-1).view(b, t, j * 13)
        ctx = self._motion(self.context(tokens, kinds), guess_local, pos0[..., 0, :].float(), con0, inputs)
        # the Detail stage reads the coarse motion with every known value put back in
        pos1 = torch.where(m.position[..., None], pos0.float(), ctx.fk_positions)
        rot1 = torch.where(m.rotation[..., None, None], quaternion_to_matrix(rot0.float()), ctx.fk_rotations)
        x1 = torch.cat([pos1, matrix_to_rotation_6d(rot1), con0[..., None].float()], dim=-1)   # (B, T, J, 10)
        tokens1 = torch.cat([x1, known.float()], dim=-1).view(b, t, j * 13)
        out = self.detail(tokens1, kinds)
        logits = out[..., j * 6 + 3:]                                                          # (B, T, F)
        fin = self._motion(out[..., :j * 6 + 3], ctx.local_rotations, ctx.root_positions, con0, inputs, logits)
        return ctx, Outputs(fin.fk_positions, fin.fk_rotations, fin.contacts, fin.local_rotations,
                            fin.root_positions, fin.fk_positions, fin.fk_rotations)

    def _motion(self, delta: torch.Tensor, local: torch.Tensor, root: torch.Tensor, con0: torch.Tensor,
                inputs: Inputs, contact_logits: torch.Tensor | None = None) -> StageMotion:
        """A stage's corrections (B, T, J*6 + 3) on a motion -> the corrected motion, keyframes exact."""
        b, t, j = con0.shape
        with torch.autocast(delta.device.type, enabled=False):
            d6 = matrix_to_rotation_6d(local) + ROTATION_SCALE * delta[..., :j * 6].view(b, t, j, 6)
            local = rotation_6d_to_matrix(d6)
            root = root + POSITION_SCALE * delta[..., j * 6:j * 6 + 3]
            key = inputs.masks.keyframes
            local = torch.where(key[..., None, None, None], quaternion_to_matrix(inputs.local_rotations), local)
            root = torch.where(key[..., None], inputs.root_positions, root)
            fk_rot, fk_pos = forward_kinematics(local, root, inputs.offsets[:, None], self.parents)
            contacts = torch.zeros_like(con0, dtype=fk_pos.dtype)
            if contact_logits is not None and self.feet:
                feet = list(self.feet)
                given = inputs.masks.contact[..., feet]
                contacts[..., feet] = torch.where(given, inputs.contacts[..., feet], torch.sigmoid(contact_logits))
        return StageMotion(local, root, fk_pos, fk_rot, contacts)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def twostage_losses(stages: tuple[StageMotion, Outputs], w, feet: Sequence[int],
                    weights: TwoStageLossWeights) -> dict[str, torch.Tensor]:
    """Qin et al.'s losses of both stages (``model(inputs, with_context=True)``) and their
    sum ``total`` (windows ``w`` hold the truth)."""
    ctx, out = stages
    true_local6 = matrix_to_rotation_6d(quaternion_to_matrix(w.local_rotations))
    terms = {}
    for name, local, pos in (("context", ctx.local_rotations, ctx.fk_positions),
                             ("detail", out.local_rotations, out.fk_positions)):
        terms[f"{name}_rot"] = (matrix_to_rotation_6d(local) - true_local6).abs().mean()
        terms[f"{name}_pos"] = (pos - w.positions).abs().mean()
    feet = list(feet)
    pred_c = out.contacts[..., feet]
    vel = (out.fk_positions[:, 1:, feet] - out.fk_positions[:, :-1, feet]).norm(dim=-1)      # (B, T-1, F)
    terms["contact"] = (pred_c - w.contacts[..., feet]).abs().mean()
    terms["foot_sliding"] = (pred_c[:, 1:] * vel).mean()
    terms["total"] = (weights.rotation * (terms["context_rot"] + terms["detail_rot"])
                      + weights.position * (terms["context_pos"] + terms["detail_pos"])
                      + weights.contact * terms["contact"] + weights.foot_sliding * terms["foot_sliding"])
    return terms
