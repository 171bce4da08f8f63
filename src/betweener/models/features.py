"""The model's node features and the initial guess.

Features follow the paper (section 3.1): per node (t, j) the global position
(3), the global orientation in 6D (6) and the contact label (1, feet only;
0 elsewhere). The initial guess interpolates each joint's known values over
time: lerp of positions, slerp of orientations, and contact 0.5 where
unknown on a foot. An editing model starts from a base motion instead
(:func:`base_guess`).
"""

from __future__ import annotations

import torch

from betweener.core.rotations import quaternion_slerp, quaternion_to_rotation_6d
from betweener.models.masks import Masks

FEATURES = 10  # position 3 + 6D orientation 6 + contact 1


def features(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor) -> torch.Tensor:
    """Positions (B, T, J, 3), global orientations as quaternions (B, T, J, 4)
    and contacts (B, T, J) -> node features (B, T, J, 10)."""
    out = positions.new_empty(*positions.shape[:-1], FEATURES)  # filling in place beats cat here
    out[..., :3] = positions
    out[..., 3:9] = quaternion_to_rotation_6d(rotations)
    out[..., 9] = contacts
    return out


def _known_neighbours(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For a (B, T, J) mask whose first and last frames are set: the previous and
    next known frame of every entry (B, T, J) and the blend weight towards the next."""
    t = mask.shape[1]
    frames = torch.arange(t, device=mask.device).view(1, t, 1).expand(mask.shape)  # (B, T, J)
    known = mask.long()
    # a table of each joint's known frames, in order, read at the rank of every
    # entry: linear in T like a running maximum, and unlike cummax it exports to ONNX
    rank = known.cumsum(dim=1) - 1                      # known frames up to t, minus one; >= 0 as frame 0 is known
    table = torch.zeros_like(known).scatter_add(1, rank, frames * known)  # (B, T, J): the k-th known frame at k
    prev = table.gather(1, rank)
    nxt = table.gather(1, rank + 1 - known)             # an unknown entry's next known frame exists: T-1 is known
    weight = (frames - prev).to(torch.float32) / (nxt - prev).clamp(min=1).to(torch.float32)
    return prev, nxt, weight


def interpolate_positions(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Lerp each joint's known positions over time.

    Args:
        values: (B, T, J, C) with the known values at ``mask``; other entries are ignored.
        mask: (B, T, J) bool, true on every joint of the first and last frame.
    """
    prev, nxt, w = _known_neighbours(mask)
    c = values.shape[-1]
    a = values.gather(1, prev[..., None].expand(*prev.shape, c))
    b = values.gather(1, nxt[..., None].expand(*nxt.shape, c))
    return a + (b - a) * w[..., None].to(values.dtype)


def interpolate_rotations(rotations: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Slerp each joint's known orientations (B, T, J, 4) over time; see interpolate_positions."""
    prev, nxt, w = _known_neighbours(mask)
    a = rotations.gather(1, prev[..., None].expand(*prev.shape, 4))
    b = rotations.gather(1, nxt[..., None].expand(*nxt.shape, 4))
    return quaternion_slerp(a, b, w[..., None].to(rotations.dtype))


def initial_guess(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor,
                  masks: Masks, feet: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The paper's initial motion: known values kept, the rest interpolated.

    Values at unmasked entries are ignored, so constraint values (perturbed or
    not) are passed in place of the truth at masked entries. Takes and
    returns positions (B, T, J, 3), global orientations as quaternions
    (B, T, J, 4) and contacts (B, T, J): known contacts kept, 0.5 where
    unknown on a foot, 0 on every other joint.
    """
    pos = interpolate_positions(positions, masks.position)
    rot = interpolate_rotations(rotations, masks.rotation)
    is_foot = torch.zeros(contacts.shape[-1], dtype=torch.bool, device=contacts.device)
    is_foot[list(feet)] = True
    contact = torch.where(masks.contact, contacts, torch.full_like(contacts, 0.5))
    contact = torch.where(is_foot, contact, torch.zeros_like(contact))
    return pos, rot, contact


def base_guess(positions: torch.Tensor, rotations: torch.Tensor, contacts: torch.Tensor, masks: Masks,
               base_positions: torch.Tensor, base_rotations: torch.Tensor, base_contacts: torch.Tensor,
               feet: tuple[int, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """SKEL-Betweener*'s initial motion: known values kept, the base motion elsewhere.

    Same shapes and conventions as initial_guess; the base motion is given as
    global positions (B, T, J, 3), orientations (B, T, J, 4) and contacts (B, T, J).
    """
    pos = torch.where(masks.position[..., None], positions, base_positions.to(positions.dtype))
    rot = torch.where(masks.rotation[..., None], rotations, base_rotations.to(rotations.dtype))
    is_foot = torch.zeros(contacts.shape[-1], dtype=torch.bool, device=contacts.device)
    is_foot[list(feet)] = True
    contact = torch.where(masks.contact, contacts, base_contacts.to(contacts.dtype))
    contact = torch.where(is_foot, contact, torch.zeros_like(contact))
    return pos, rot, contact
