"""Forward kinematics and the global <-> local orientation conversions.

Rotations here are matrices (..., J, 3, 3) acting on column vectors; see
``rotations.py`` for the conventions. ``parents`` is in topological order
(``parents[i] < i``), so one pass from the root outwards suffices.
``kinematics_np.py`` is the float64 NumPy twin of these functions and of the
rotation conversions (for the exact post-pass, ``exact.py``).
"""

from __future__ import annotations

import functools
from typing import Sequence

import torch


def _check(rot: torch.Tensor, parents: Sequence[int]) -> None:
    if rot.shape[-2:] != (3, 3) or rot.dim() < 3 or rot.shape[-3] != len(parents):
        raise ValueError(f"rotations: expected (..., {len(parents)}, 3, 3), got {tuple(rot.shape)}")


def forward_kinematics(
    local_rotations: torch.Tensor,
    root_positions: torch.Tensor,
    offsets: torch.Tensor,
    parents: Sequence[int],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Local rotations and root position -> global orientations and positions.

    Args:
        local_rotations: (..., J, 3, 3) each joint's rotation in its parent's frame.
        root_positions: (..., 3) global position of the root joint.
        offsets: (J, 3) or (..., J, 3) rest offsets of each joint from its parent.
        parents: J parent indices, -1 for the root.

    Returns:
        global_rotations (..., J, 3, 3) and global_positions (..., J, 3).
    """
    _check(local_rotations, parents)
    offsets = offsets.to(local_rotations)
    grot: list[torch.Tensor] = []
    gpos: list[torch.Tensor] = []
    for j, p in enumerate(parents):
        if p < 0:
            grot.append(local_rotations[..., j, :, :])
            gpos.append(root_positions)
        else:
            grot.append(grot[p] @ local_rotations[..., j, :, :])
            gpos.append(gpos[p] + (grot[p] @ offsets[..., j, :, None])[..., 0])
    return torch.stack(grot, dim=-3), torch.stack(gpos, dim=-2)


def global_positions(
    global_rotations: torch.Tensor,
    root_positions: torch.Tensor,
    offsets: torch.Tensor,
    parents: Sequence[int],
) -> torch.Tensor:
    """Global orientations and root position -> global positions (..., J, 3).

    Each joint sits at its parent plus the parent's global orientation applied
    to its offset, so with global orientations at hand the positions are one
    batched product per bone and one sum along each chain, not a walk down
    the hierarchy. Equals the positions of ``forward_kinematics`` of the
    corresponding local rotations.
    """
    _check(global_rotations, parents)
    offsets = offsets.to(global_rotations)
    index = torch.tensor([max(p, 0) for p in parents], device=global_rotations.device)
    bones = (global_rotations.index_select(-3, index) @ offsets[..., None])[..., 0]  # (..., J, 3)
    chain = _chains(tuple(parents)).to(global_rotations)                               # (J, J)
    return root_positions[..., None, :] + chain @ bones


@functools.lru_cache(maxsize=16)
def _chains(parents: tuple[int, ...]) -> torch.Tensor:
    """(J, J): entry (j, k) is 1 when bone k (joint k below its parent) lies on the chain from the root to j."""
    chain = torch.zeros(len(parents), len(parents))
    for j, p in enumerate(parents):
        if p >= 0:
            chain[j] = chain[p]
            chain[j, j] = 1.0
    return chain


def global_to_local(global_rotations: torch.Tensor, parents: Sequence[int]) -> torch.Tensor:
    """Global orientations (..., J, 3, 3) -> local rotations (..., J, 3, 3).

    The local rotation of joint j is ``R_parent^T @ R_j`` (the root keeps its
    global orientation). Global matrices must be orthonormal, as those from
    ``rotation_6d_to_matrix`` are, so the transpose is the inverse.
    """
    _check(global_rotations, parents)
    device = global_rotations.device
    index = torch.tensor([max(p, 0) for p in parents], device=device)
    is_root = torch.tensor([p < 0 for p in parents], device=device)[:, None, None]
    eye = torch.eye(3, dtype=global_rotations.dtype, device=device)
    parent_rot = torch.where(is_root, eye, global_rotations.index_select(-3, index))
    return parent_rot.transpose(-1, -2) @ global_rotations


def local_to_global(local_rotations: torch.Tensor, parents: Sequence[int]) -> torch.Tensor:
    """Local rotations (..., J, 3, 3) -> global orientations (..., J, 3, 3), without positions."""
    _check(local_rotations, parents)
    grot: list[torch.Tensor] = []
    for j, p in enumerate(parents):
        grot.append(local_rotations[..., j, :, :] if p < 0 else grot[p] @ local_rotations[..., j, :, :])
    return torch.stack(grot, dim=-3)
