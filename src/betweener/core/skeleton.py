"""The skeleton: joint names, hierarchy, rest offsets, feet and left/right pairs.

Joints are in topological order (``parents[i] < i``, the root's parent is -1);
offsets are in meters, each one the child's rest position in its parent's
frame. The feet are the joints that carry a contact label, left first.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

# Name pairs that mark a left/right joint, tried in order. Each entry is a
# pattern with one group for the side letter/word and the swap table.
_SIDE_PATTERNS = (
    (re.compile(r"^(.*[_.\-\s])([LR])$"), {"L": "R", "R": "L"}),
    (re.compile(r"^(.*[_.\-\s])([lr])$"), {"l": "r", "r": "l"}),
    (re.compile(r"^()(Left|Right)(.*)$"), {"Left": "Right", "Right": "Left"}),
    (re.compile(r"^(.*)(Left|Right)(.*)$"), {"Left": "Right", "Right": "Left"}),
    (re.compile(r"^()(left|right)(.*)$"), {"left": "right", "right": "left"}),
    (re.compile(r"^()([LR])([A-Z_].*)$"), {"L": "R", "R": "L"}),
)
_FOOT_WORDS = ("foot", "ankle")


def children_of(parents) -> list[list[int]]:
    """Every joint's children, in order, from a parents list (-1 for a root): one pass."""
    kids: list[list[int]] = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _mirror_name(name: str) -> tuple[str, str] | None:
    """(other side's name, 'L' or 'R') for a sided joint name, else None."""
    for pattern, swap in _SIDE_PATTERNS:
        m = pattern.match(name)
        if m:
            groups = m.groups()
            side = groups[1]
            rest = groups[2] if len(groups) > 2 else ""
            other = groups[0] + swap[side] + rest
            return other, "L" if side.lower().startswith("l") else "R"
    return None


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A fixed skeleton.

    Attributes:
        joints: joint names, (J,).
        parents: parent index of each joint, (J,), -1 for the root.
        offsets: rest offset of each joint from its parent, (J, 3) meters.
        feet: indices of the foot joints (left, right) that carry contacts.
        mirror: index of each joint's left/right counterpart (itself for
            joints on the midline), (J,).
    """

    joints: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    feet: tuple[int, ...] = ()
    mirror: tuple[int, ...] = field(default=())

    def __post_init__(self):
        j = len(self.joints)
        offsets = np.asarray(self.offsets, dtype=np.float64)
        if offsets.shape != (j, 3):
            raise ValueError(f"offsets: expected shape ({j}, 3), got {offsets.shape}")
        object.__setattr__(self, "offsets", offsets)
        if len(self.parents) != j:
            raise ValueError(f"parents: expected {j} entries, got {len(self.parents)}")
        if len(set(self.joints)) != j:
            raise ValueError("joints: names must be unique")
        for i, p in enumerate(self.parents):
            if (i == 0) != (p == -1) or p >= i:
                raise ValueError(
                    f"parents: joints must be in topological order with a single root "
                    f"(joint {i} '{self.joints[i]}' has parent {p})"
                )
        mirror = tuple(self.mirror) or tuple(range(j))
        if sorted(mirror) != list(range(j)) or any(mirror[mirror[i]] != i for i in range(j)):
            raise ValueError("mirror: must be a permutation that is its own inverse")
        object.__setattr__(self, "mirror", mirror)
        if any(not 0 <= f < j for f in self.feet):
            raise ValueError(f"feet: indices must be in [0, {j})")

    @classmethod
    def from_hierarchy(cls, joints, parents, offsets) -> "Skeleton":
        """Build a skeleton, finding the feet and left/right pairs by name.

        Sided names follow the usual conventions (``Hand_L``, ``LeftHand``,
        ``l_hand``, ``LHand``). The feet are the sided joints whose name
        contains "foot" or "ankle" (left first); if none match, ``feet`` is
        empty and the skeleton carries no contact labels.
        """
        joints = tuple(joints)
        index = {n: i for i, n in enumerate(joints)}
        mirror = list(range(len(joints)))
        side = {}
        for i, name in enumerate(joints):
            m = _mirror_name(name)
            if m and m[0] in index:
                mirror[i] = index[m[0]]
                side[i] = m[1]
        if any(mirror[mirror[i]] != i for i in range(len(joints))):
            mirror = list(range(len(joints)))
        feet_l = [i for i, s in side.items() if s == "L" and any(w in joints[i].lower() for w in _FOOT_WORDS)]
        feet = ()
        if feet_l:
            left = min(feet_l)
            feet = (left, mirror[left])
        return cls(joints, tuple(int(p) for p in parents), np.asarray(offsets), feet, tuple(mirror))

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def index(self, name: str) -> int:
        """The index of a joint by name; KeyError lists the valid names."""
        try:
            return self.joints.index(name)
        except ValueError:
            raise KeyError(f"unknown joint '{name}'; joints are: {', '.join(self.joints)}") from None

    def children(self, j: int) -> list[int]:
        return [i for i, p in enumerate(self.parents) if p == j]

    def subtree(self, j: int) -> list[int]:
        """Joint j and every joint below it (topological order makes one pass enough)."""
        out = [j]
        for i in range(j + 1, self.num_joints):
            if self.parents[i] in out:
                out.append(i)
        return out

    def to_dict(self) -> dict:
        return {
            "joints": list(self.joints),
            "parents": list(self.parents),
            "offsets": self.offsets.tolist(),
            "feet": list(self.feet),
            "mirror": list(self.mirror),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Skeleton":
        return cls(tuple(d["joints"]), tuple(int(p) for p in d["parents"]), np.asarray(d["offsets"]),
                   tuple(int(f) for f in d.get("feet", ())), tuple(int(m) for m in d.get("mirror", ())))

    def same_topology(self, other: "Skeleton") -> bool:
        return self.joints == other.joints and self.parents == other.parents
