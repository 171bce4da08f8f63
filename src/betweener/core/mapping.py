"""Which bones of a skeleton play the parts of a human body: found from names and from the hierarchy's shape.

A *role* is one of the 21 parts of the model's skeleton (``ROLES``: hips, spine, chest, neck,
head, and per side shoulder, upper arm, lower arm, hand, upper leg, lower leg, foot, toes).
:func:`find_roles` gives each role a joint of any skeleton, or None where it has none:

- **Names** first, for the ends and the limb segments: a name is split into words
  (``mixamorig:LeftUpLeg`` -> left, up, leg; ``DEF-thigh.L`` -> thigh, l; ``l_hip``;
  ``leftUpperLeg``; ``J_Bip_L_UpperLeg``), a side is read from a word (l, left, r, right),
  and the last words name the part (``PARTS``: the longest match wins, so ``ForeArm`` is a
  lower arm and not an arm). Words such as twist, end, ik, fk, mch, org, or a finger's name
  rule a bone out (a twist bone is not the upper arm).
- **The hierarchy** for the trunk, always: the hips are the joint where the legs and the
  spine meet (the lowest common ancestor of both feet and the chest), the chest the one
  where both arms meet, the spine the first bone above the hips (none if the chest is
  right above them), the neck the first bone above the chest; limb segments a name does not
  give are taken along the chain from trunk to hand or foot. With no usable names at all
  the ends are found by shape too: the hips are the first joint with two large subtrees,
  the spine the subtree with most joints, the chest its first joint with two large
  subtrees, an arm's hand the first joint with three children (fingers) or the chain's end,
  a foot the first joint of the leg below a quarter of the hip height, left being the side
  of ``cross(up, forward)`` (forward: heel to toe).

Positions are rest-pose global positions (J, 3) in any units and axes (only ratios and the
up axis matter: it is found as the axis nearest to hips -> head).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from betweener.core.kinematics_np import EYE, forward_kinematics
from betweener.core.skeleton import children_of

SIDES = ("L", "R")
TRUNK = ("hips", "spine", "chest", "neck", "head")
ARM = ("shoulder", "upper_arm", "lower_arm", "hand")
LEG = ("upper_leg", "lower_leg", "foot", "toes")
ROLES = TRUNK + tuple(f"{part}.{s}" for s in SIDES for part in ARM) + tuple(
    f"{part}.{s}" for s in SIDES for part in LEG)

# the words that name a part, as the part's last words joined: (words, part, priority: lower wins)
PARTS = {
    "shoulder": ("shoulder", "clavicle", "collar", "clav", "collarbone"),
    "upper_arm": ("upperarm", "uparm", "arm", "bicep"),
    "lower_arm": ("forearm", "lowerarm", "lowarm", "elbow"),
    "hand": ("hand", "wrist"),
    "upper_leg": ("upleg", "upperleg", "thigh", "femur", "hip"),
    "lower_leg": ("leg", "lowerleg", "lowleg", "shin", "calf", "knee", "crus"),
    "foot": ("foot", "ankle"),
    "toes": ("toe", "toes", "toebase", "ball"),
    "head": ("head",),
    "face": ("face",),
    "neck": ("neck",),
}
# words that rule a bone out of every part: helpers, controls, ends and the fingers
EXCLUDE = frozenset(["twist", "roll", "end", "tip", "nub", "top", "ik", "fk", "pole", "target", "mch", "org", "ctrl", "control", "helper", "socket", "jiggle", "corrective", "correct", "tweak", "parent", "dummy", "null", "ref", "thumb", "index", "middle", "ring", "pinky", "little", "finger", "palm", "heel", "metacarpal", "breast", "eye", "jaw"])
# words of no meaning for the part (rig prefixes)
NOISE = frozenset(["def", "bip", "bip01", "cc", "base", "j", "b", "jnt", "mixamorig"])
_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}


class MappingError(ValueError):
    """The roles that could not be found, each with what was looked for."""


def name_words(name: str) -> list[str]:
    """A bone name's words, lower case: separators, camelCase, letter/digit boundaries and a
    namespace (``mixamorig:``) split it."""
    name = name.rsplit(":", 1)[-1] if ":" in name else name
    words = []
    for chunk in re.split(r"[^A-Za-z0-9]+", name):
        words += re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|[0-9]+", chunk)
    return [w.lower() for w in words]


def name_part(name: str) -> tuple[str | None, str | None, int]:
    """(part, side, words matched) that a bone's name says, or (None, side, 0)."""
    words = [w for w in name_words(name) if w not in NOISE and not w.isdigit()]
    side = next((_SIDE_WORDS[w] for w in words if w in _SIDE_WORDS), None)
    core = [w for w in words if w not in _SIDE_WORDS]
    if not core or any(w in EXCLUDE for w in core):
        return None, side, 0
    best, length = None, 0
    for k in range(1, len(core) + 1):
        tail = "".join(core[-k:])
        for part, spellings in PARTS.items():
            if tail in spellings and len(tail) > length and (part != "upper_leg" or tail != "hip" or side):
                best, length = part, len(tail)
    return best, side, length


def ancestors(j: int, parents: Sequence[int]) -> list[int]:
    """j and its ancestors up to the root, j first."""
    out = [j]
    while parents[out[-1]] >= 0:
        out.append(parents[out[-1]])
    return out


def common_ancestor(joints: Sequence[int], parents: Sequence[int]) -> int:
    """The lowest joint that is an ancestor of (or one of) every joint in ``joints``."""
    common = ancestors(joints[0], parents)
    for j in joints[1:]:
        up = set(ancestors(j, parents))
        common = [a for a in common if a in up]
    return common[0]


def path_between(top: int, bottom: int, parents: Sequence[int]) -> list[int]:
    """The joints from ``top`` down to ``bottom`` (both included); ValueError if top is not above bottom."""
    up = ancestors(bottom, parents)
    if top not in up:
        raise ValueError(f"joint {top} is not an ancestor of joint {bottom}")
    return up[:up.index(top) + 1][::-1]


class _Shape:
    """The rest pose's geometry: children, subtree extents (J,) and the skeleton's size."""

    def __init__(self, parents: Sequence[int], positions: np.ndarray, end_sites: dict):
        self.parents, self.p = list(parents), np.asarray(positions, dtype=np.float64)
        self.kids = children_of(parents)
        self.end_sites = end_sites
        self.size = float(np.ptp(self.p, axis=0).max()) or 1.0
        extent = np.zeros(len(parents))
        reach = [[j] for j in range(len(parents))]                    # the joints below each joint
        for j in range(len(parents) - 1, 0, -1):
            reach[self.parents[j]] += reach[j]
        for j in range(len(parents)):
            extent[j] = np.linalg.norm(self.p[reach[j]] - self.p[j], axis=-1).max()
        self.extent, self.count = extent, [len(r) for r in reach]

    def large(self, j: int) -> list[int]:
        """j's children whose subtree reaches over a tenth of the skeleton's size."""
        return [k for k in self.kids[j] if self.extent[k] + np.linalg.norm(self.p[k] - self.p[j]) > 0.1 * self.size]

    def main_child(self, j: int) -> int | None:
        """The child reaching farthest (the chain goes on through it), or None at a leaf."""
        return max(self.kids[j], key=lambda k: self.extent[k] + np.linalg.norm(self.p[k] - self.p[j]), default=None)

    def below(self, j: int) -> set[int]:
        out, todo = set(), [j]
        while todo:
            k = todo.pop()
            out.add(k)
            todo += self.kids[k]
        return out


def _named(names: Sequence[str]) -> dict[tuple[str, str | None], list[int]]:
    """{(part, side): joints} from the names, best match first (then nearest the root)."""
    found: dict[tuple[str, str | None], list[tuple[int, int]]] = {}
    for j, n in enumerate(names):
        part, side, length = name_part(n)
        if part is not None:
            found.setdefault((part, side), []).append((-length, j))
    return {key: [j for _, j in sorted(v)] for key, v in found.items()}


def _pick(named: dict, part: str, side: str | None, allowed: set[int] | None = None) -> int | None:
    for j in named.get((part, side), []):
        if allowed is None or j in allowed:
            return j
    return None


def _either(a: int | None, b: int | None) -> int | None:
    return a if a is not None else b


def _backbone_by_shape(shape: _Shape) -> tuple[int, int, list[int], list[int], int | None]:
    """(hips, chest, leg roots, arm roots, neck root) from the shape alone."""
    j = 0
    while len(shape.large(j)) < 2:
        big = shape.large(j)
        if not big:
            raise MappingError("hips: no joint where two large subtrees (legs, spine) branch off")
        j = big[0]
    hips, big = j, shape.large(j)
    spine = max(big, key=lambda k: shape.count[k])
    legs = [k for k in big if k != spine]
    if len(legs) == 1 and len(shape.large(legs[0])) == 2:
        legs = shape.large(legs[0])
    if len(legs) != 2:
        raise MappingError(f"upper_leg: expected two legs below the hips, found {len(legs)} large subtrees")
    chest = spine
    while len(shape.large(chest)) < 2:
        if not shape.large(chest):
            raise MappingError("chest: no joint above the hips where the arms branch off")
        chest = shape.large(chest)[0]
    big = shape.large(chest)
    if len(big) == 2:
        arms, rest = big, [k for k in shape.kids[chest] if k not in big]
    else:
        pairs = [(abs(shape.extent[a] - shape.extent[b]), a, b) for i, a in enumerate(big) for b in big[i + 1:]]
        _, a, b = min(pairs)
        arms, rest = [a, b], [k for k in big if k not in (a, b)]
    neck = max(rest, key=lambda k: shape.extent[k], default=None)
    return hips, chest, legs, arms, neck


def _end_of_arm(shape: _Shape, j: int) -> int:
    """The hand: the first joint along the chain with three or more children (fingers), or its end."""
    while len(shape.kids[j]) < 3 and shape.main_child(j) is not None:
        j = shape.main_child(j)
    return j


def _end_of_neck(shape: _Shape, j: int) -> int:
    """The head: the first joint along the neck's chain that branches (jaw, eyes), else the
    chain's last joint, unless its bone is longer than the one below it: then it marks the
    head's top (Mixamo's HeadTop_End), and its parent is the head."""
    while len(shape.kids[j]) == 1:
        j = shape.kids[j][0]
    p = shape.parents[j]
    if shape.kids[j] or shape.parents[p] < 0:
        return j
    longer = np.linalg.norm(shape.p[j] - shape.p[p]) > np.linalg.norm(shape.p[p] - shape.p[shape.parents[p]])
    return p if longer else j


def snap_axis(v: np.ndarray) -> np.ndarray:
    """The signed coordinate axis (3,) nearest to a vector (3,)."""
    axis = np.zeros(3)
    k = int(np.argmax(np.abs(v)))
    axis[k] = np.sign(v[k]) or 1.0
    return axis


def _trunk(named: dict, shape: _Shape) -> tuple[dict[str, int | None], list[int] | None]:
    """hips, chest, the hands and feet by name, or by shape; and the legs' top joints when the
    feet are still to be found along them (they need the up axis)."""
    roles: dict[str, int | None] = {f"{part}.{s}": _pick(named, part, s) for part in ("hand", "foot") for s in SIDES}
    have_hands = roles["hand.L"] is not None and roles["hand.R"] is not None
    have_feet = roles["foot.L"] is not None and roles["foot.R"] is not None
    legs = None
    if not (have_hands and have_feet):
        _, _, leg_tops, arms, _ = _backbone_by_shape(shape)
        if not have_hands:
            roles["hand.L"], roles["hand.R"] = (_end_of_arm(shape, a) for a in arms)
        if not have_feet:
            legs = leg_tops
    roles["chest"] = common_ancestor([roles["hand.L"], roles["hand.R"]], shape.parents)
    legs_top = common_ancestor(legs or [roles["foot.L"], roles["foot.R"]], shape.parents)
    roles["hips"] = common_ancestor([legs_top, roles["chest"]], shape.parents)
    return roles, legs


def _head(named: dict, shape: _Shape, names: Sequence[str], roles: dict) -> int:
    """The head: a bone named so above the chest (not in an arm), else the last of a numbered
    chain that goes on from the spine (Rigify's spine.004 ... spine.006), else one named face,
    else the end of the neck's chain."""
    chest = roles["chest"]
    arms = set()
    for s in SIDES:
        arm_top = path_between(chest, roles[f"hand.{s}"], shape.parents)[1]
        arms |= shape.below(arm_top)
    above = shape.below(chest) - arms - {chest}
    head = _pick(named, "head", None, above)
    if head is not None:
        return head
    stem = re.sub(r"\.\d{3}$", "", names[chest])              # Blender's numbering: spine, spine.001, ...
    numbered = [j for j in sorted(above) if names[j] != stem and re.sub(r"\.\d{3}$", "", names[j]) == stem]
    chain = [j for j in numbered if all(a in numbered or a == chest for a in path_between(chest, j, shape.parents)[1:])]
    if chain:
        return max(chain, key=lambda j: len(ancestors(j, shape.parents)))
    face = _pick(named, "face", None, above)
    if face is not None:
        return face
    tops = [k for k in shape.kids[chest] if k in above]
    if not tops:
        raise MappingError("head: no bone above the chest besides the arms")
    return _end_of_neck(shape, max(tops, key=lambda k: shape.extent[k]))


def _foot_of_leg(shape: _Shape, top: int, up: np.ndarray) -> int:
    """The foot along a leg's chain from ``top``: its first joint below a quarter of the hip height."""
    chain = [top]
    while shape.main_child(chain[-1]) is not None:
        chain.append(shape.main_child(chain[-1]))
    height = shape.p[chain] @ up
    floor = height.min()
    low = [j for j, h in zip(chain, height) if h - floor < 0.25 * (height[0] - floor)]
    return low[0] if low else chain[-1]


def _arm_chain(roles: dict, named: dict, shape: _Shape, s: str) -> None:
    """shoulder, upper arm and lower arm of side ``s``: by name on the chain from the chest to the
    hand, the rest by shape (the clavicle first, the upper arm after it, the elbow half-way)."""
    end = roles[f"hand.{s}"]
    path = path_between(roles["chest"], end, shape.parents)[1:-1]
    on = set(path)
    found = {part: _either(_pick(named, part, s, on), _pick(named, part, None, on)) for part in ARM[:3]}
    if end not in named.get(("hand", s), ()) and end in named.get(("lower_arm", s), ()):
        found["lower_arm"], roles[f"hand.{s}"] = end, None      # an arm that ends at the forearm: no hand
    if found["upper_arm"] is None and path:
        after = path.index(found["shoulder"]) + 1 if found["shoulder"] is not None else (1 if len(path) >= 3 else 0)
        found["upper_arm"] = path[min(after, len(path) - 1)]
    upper = found["upper_arm"]
    if found["shoulder"] is None and path and path[0] != upper:
        found["shoulder"] = path[0]
    if found["lower_arm"] is None and upper is not None:
        rest = path[path.index(upper) + 1:]
        hand = shape.p[end]
        found["lower_arm"] = min(rest, default=None, key=lambda j: abs(
            np.linalg.norm(shape.p[j] - shape.p[upper]) - np.linalg.norm(hand - shape.p[j])))
    roles.update({f"{part}.{s}": j for part, j in found.items()})


def _leg_chain(roles: dict, named: dict, shape: _Shape, s: str, up: np.ndarray) -> None:
    """upper leg, lower leg and toes of side ``s``: by name, the rest by shape (the knee at half
    the leg's height, the upper leg the first joint of the chain out at the hip's side)."""
    foot = roles[f"foot.{s}"]
    path = path_between(roles["hips"], foot, shape.parents)[1:-1]
    on = set(path)
    found = {part: _either(_pick(named, part, s, on), _pick(named, part, None, on)) for part in LEG[:2]}
    height = shape.p @ up
    if found["lower_leg"] is None and len(path) >= 2:
        start = path.index(found["upper_leg"]) + 1 if found["upper_leg"] is not None else 1
        middle = 0.5 * (height[path[0]] + height[foot])
        found["lower_leg"] = min(path[start:], default=None, key=lambda j: abs(height[j] - middle))
    knee = found["lower_leg"]
    if found["upper_leg"] is None and path and path[0] != knee:
        before = path[:path.index(knee)] if knee is not None else path
        flat = shape.p - np.outer(height, up)
        out = [np.linalg.norm(flat[j] - flat[roles["hips"]]) for j in before]
        found["upper_leg"] = next(j for j, d in zip(before, out) if d >= 0.8 * max(out))
    below = shape.below(foot) - {foot}
    found["toes"] = _either(_pick(named, "toes", s, below), _pick(named, "toes", None, below))
    if found["toes"] is None and shape.kids[foot]:
        found["toes"] = shape.main_child(foot)
    roles.update({f"{part}.{s}": j for part, j in found.items()})


def _trunk_chain(roles: dict, named: dict, shape: _Shape) -> None:
    """spine: the first joint above the hips on the way to the chest; neck: one named so between
    the chest and the head, else the first joint above the chest."""
    spine = path_between(roles["hips"], roles["chest"], shape.parents)
    roles["spine"] = spine[1] if len(spine) >= 3 else None
    neck = path_between(roles["chest"], roles["head"], shape.parents)[1:-1]
    roles["neck"] = _either(_pick(named, "neck", None, set(neck)), neck[0] if neck else None)


def _forward(roles: dict, shape: _Shape, up: np.ndarray) -> np.ndarray | None:
    """The way the rest pose faces (3,): heel to toe, from the toes or the feet's end sites."""
    steps = []
    for s in SIDES:
        foot, toes = roles[f"foot.{s}"], roles.get(f"toes.{s}")
        if toes is not None:
            steps.append(shape.p[toes] - shape.p[foot])
        elif foot in shape.end_sites:
            steps.append(np.asarray(shape.end_sites[foot], dtype=np.float64))
    if not steps:
        return None
    step = np.mean(steps, axis=0)
    step = step - (step @ up) * up
    return step / np.linalg.norm(step) if np.linalg.norm(step) > 1e-9 else None


def _sides(roles: dict, shape: _Shape, up: np.ndarray, names: Sequence[str]) -> None:
    """Swap an arm's (or a leg's) roles when the one taken for the left is not: by the side its
    names say where they say one, else by the side it lies on, left being ``cross(up, forward)``."""
    forward = None
    for parts in (ARM, LEG):
        ends = {s: next(roles[f"{p}.{s}"] for p in reversed(parts) if roles[f"{p}.{s}"] is not None) for s in SIDES}
        said = name_part(names[ends["L"]])[1], name_part(names[ends["R"]])[1]
        if said == ("L", "R"):
            continue
        if said == ("R", "L"):
            swap = True
        else:
            forward = _forward(roles, shape, up) if forward is None else forward
            if forward is None:
                raise MappingError("sides: no names say left or right, and no toes or foot end sites say which "
                                   "way the character faces; name the sides in the mapping file")
            swap = (shape.p[ends["L"]] - shape.p[ends["R"]]) @ np.cross(up, forward) < 0
        if swap:
            for part in parts:
                roles[f"{part}.L"], roles[f"{part}.R"] = roles[f"{part}.R"], roles[f"{part}.L"]


def find_roles(names: Sequence[str], parents: Sequence[int], positions: np.ndarray, end_sites: dict | None = None,
               up: np.ndarray | None = None) -> tuple[dict[str, int | None], np.ndarray]:
    """Each role's joint (None: the skeleton has none) and the up axis (3,), from names and shape.

    Args:
        names: J joint names; parents: J parent indices (topological, root -1).
        positions: (J, 3) rest-pose global positions, any units and axes.
        end_sites: {joint: (3,) end-site offset in the joint's rest frame}, for leaf joints.
        up: (3,) the up axis, or None to take the axis nearest hips -> head.

    Raises:
        MappingError: when the trunk (hips, chest, head, both hands and both feet) cannot be told.
    """
    shape = _Shape(parents, positions, dict(end_sites or {}))
    named = _named(names)
    roles, legs = _trunk(named, shape)
    roles["head"] = _head(named, shape, names, roles)
    if up is None:
        up = snap_axis(shape.p[roles["head"]] - shape.p[roles["hips"]])
    up = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    if legs is not None:
        roles["foot.L"], roles["foot.R"] = (_foot_of_leg(shape, k, up) for k in legs)
    _trunk_chain(roles, named, shape)
    for s in SIDES:
        _arm_chain(roles, named, shape, s)
        _leg_chain(roles, named, shape, s, up)
    _sides(roles, shape, up, names)
    _check(roles, shape, names)
    return {role: roles.get(role) for role in ROLES}, up


def head_of(names: Sequence[str], parents: Sequence[int], offsets: np.ndarray) -> int | None:
    """The head's joint of a skeleton from its names and rest offsets (J, 3) (find_roles), or
    None where its trunk cannot be told."""
    rest = np.broadcast_to(EYE, (len(parents), 3, 3))
    positions = forward_kinematics(rest, np.zeros(3), np.asarray(offsets, dtype=np.float64), tuple(parents))[1]
    try:
        return find_roles(names, parents, positions)[0]["head"]
    except MappingError:
        return None


def _check(roles: dict, shape: _Shape, names: Sequence[str]) -> None:
    """The roles form a body: every chain in order from the hips, no bone in two roles."""
    taken = [j for j in roles.values() if isinstance(j, int)]
    if len(taken) != len(set(taken)):
        twice = sorted({names[j] for j in taken if taken.count(j) > 1})
        raise MappingError(f"bones in two roles: {', '.join(twice)}")
    for a, b in (("hips", "chest"), ("chest", "head"), ("chest", "hand.L"), ("chest", "hand.R"),
                 ("hips", "foot.L"), ("hips", "foot.R")):
        if roles[b] is None:
            continue
        if roles[a] not in ancestors(roles[b], shape.parents) or roles[a] == roles[b]:
            raise MappingError(f"{b}: '{names[roles[b]]}' is not below {a} '{names[roles[a]]}'")
    if roles["chest"] in ancestors(roles["foot.L"], shape.parents):
        raise MappingError(f"foot.L: '{names[roles['foot.L']]}' hangs below the chest '{names[roles['chest']]}'")
