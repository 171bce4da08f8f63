"""Requests on a character's own skeleton: mapped onto the model's, answered, and retargeted back.

A :class:`CharacterInbetweener` answers ``betweener.request/1`` requests that name the
character's bones (contracts.md, "Characters"): keyframes hold its local rotations (the
root's in the Y-up world, formats/character.py), constraints sit on its bones, positions are
Y-up meters. The request goes to the model's skeleton (core/retarget.py: rotations by the
rest-pose differences, positions over the hip-height ratio), the network answers, and the
motion comes back on the character, where

- mapped bones turn as their model joints do;
- bones the mapping leaves out (fingers, twist bones, extra spine or neck bones) follow their
  nearest mapped parent with the local rotation the keyframes give them, slerped from one
  keyframe to the next (their rest rotation where nothing else says);
- the keyframe frames are the requested keyframes bit for bit;
- planted feet are held by two-bone IK on the character's own legs (its proportions differ,
  so the model's planted feet would slide a little on it);
- with ``options.exact`` the exact post-pass (core/exact.py) runs on the character's
  skeleton: every position and rotation constraint is met on its own bones, also on bones
  the model lacks. Without it, a constraint on such a bone is refused: the network cannot
  see it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from betweener.core.exact import SPREAD, meet_constraints
from betweener.core.footlock import lock_feet_quaternions
from betweener.core.kinematics import forward_kinematics
from betweener.core.kinematics_np import ancestry
from betweener.core.mapping import ROLES, MappingError, find_roles
from betweener.core.retarget import Retarget, build_retarget, character_to_model, model_to_character, place_root
from betweener.core.rotations import matrix_to_quaternion, quaternion_normalize, quaternion_slerp, quaternion_to_matrix
from betweener.core.skeleton import Skeleton
from betweener.formats.bvh import format_bvh
from betweener.formats.character import (
    Character,
    character_bvh,
    mapping_dict,
    mapping_from_dict,
    read_character_take,
    read_character_text,
    write_character_bvh,
)
from betweener.formats.motion import Motion
from betweener.models.masks import Masks, keyframe_masks
from betweener.rig.inference import answer_file, post_pass_rows
from betweener.rig.request import MAX_NAME, CharacterFile, RequestArrays, RequestError, parse_request, validated

# the model joints a mapping must give: the root, and what tells facing and the floor
REQUIRED = ("hips", "upper_leg.L", "upper_leg.R")
# network passes after the first, each taking the position targets' offsets from the last pass's motion
# (6 windows of 3 sample takes, hands and feet constrained on 3 frames, exact, on 3 characters: motion
# L2P over the model's on the same requests +10.4-13.1% with none, +8.0-8.4% with one, +8.3-9.4% with two;
# since the response is smoothed before the post-pass (response.py), which lowered the model's own L2P
# there by 10% and the characters' by 8-9%: +8.3-10.1% with one, +8.4-9.95% with two)
REFINE = 2
# how stiff the character's trunk (the bones from the hips up to each upper arm: spine bones and
# clavicles) turns in its exact post-pass, against its limbs' 1: a hand's correction, shared among
# all of them, moved the character's shoulders away from the retargeted motion (its upper arm's
# error rose through the pass, 5.99 -> 6.38 cm, where the model's fell); on issue 19's six windows
# a character's motion L2P fell 2.0% at 3 and 3.5% at 10 (docs/characters.md). The model's own pass keeps
# 1: there the same trunk at 3 raised OOD jerk (validation, + exact, 6.54x -> 7.02x)
TRUNK_STIFFNESS = 3.0


def neutral_rotations(pose: dict | None, skeleton: Skeleton) -> torch.Tensor:
    """The model's neutral pose (M, 3, 3) local rotations (Inbetweener.neutral_pose)."""
    if pose is None:
        raise ValueError("the model has no neutral pose (checkpoint field neutral_pose): it is what a "
                         "character's rest pose is matched against")
    q = torch.as_tensor(pose["rotations"], dtype=torch.float64).reshape(skeleton.num_joints, 4)
    return quaternion_to_matrix(quaternion_normalize(q))


def _rest_positions(local: torch.Tensor, root: torch.Tensor, skeleton: Skeleton) -> tuple[torch.Tensor, torch.Tensor]:
    return forward_kinematics(local, root, torch.as_tensor(skeleton.offsets, dtype=torch.float64), skeleton.parents)


def character_roles(character: Character) -> dict[str, int | None]:
    """Each role's bone of the character (core/mapping.py), in its rest pose."""
    g, p = _rest_positions(quaternion_to_matrix(torch.from_numpy(character.rest_rotations)),
                           torch.from_numpy(character.rest_root), character.skeleton)
    ends = {j: (g[j] @ torch.from_numpy(e)).numpy() for j, e in character.end_sites.items()}
    sk = character.skeleton
    return find_roles(sk.joints, sk.parents, p.numpy(), ends, up=[0.0, 1.0, 0.0])[0]


def model_roles(skeleton: Skeleton, neutral: torch.Tensor) -> dict[str, int | None]:
    """Each role's joint of the model, from its names in its neutral pose."""
    _, p = _rest_positions(neutral, torch.zeros(3, dtype=torch.float64), skeleton)
    return find_roles(skeleton.joints, skeleton.parents, p.numpy(), up=[0.0, 1.0, 0.0])[0]


def find_mapping(character: Character, skeleton: Skeleton, neutral: torch.Tensor,
                 allow_missing: bool = False) -> dict[str, str | None]:
    """{model joint: the character's bone that plays it, or None}, found from names and shape.

    Raises:
        MappingError: naming the model joints no bone was found for (unless ``allow_missing``).
    """
    ours, theirs = model_roles(skeleton, neutral), character_roles(character)
    mapping = {}
    for role in ROLES:
        if ours[role] is not None:
            bone = theirs[role]
            mapping[skeleton.joints[ours[role]]] = None if bone is None else character.skeleton.joints[bone]
    missing = [f"{m} ({role})" for role in ROLES if ours[role] is not None
               for m in [skeleton.joints[ours[role]]] if mapping[m] is None]
    if missing and not allow_missing:
        raise MappingError(f"{character.source}: found no bone for the model's {', '.join(missing)}; write a mapping "
                           "file (betweener character map CHAR --allow-missing -o MAP.json), name the bones there, "
                           "or leave null where the character has none")
    return {m: mapping.get(m) for m in skeleton.joints}


def _check_mapping(mapping: dict[str, str | None], character: Character, skeleton: Skeleton,
                   roles: dict[str, int | None]) -> list[tuple[int, int]]:
    """The (model joint, character joint) pairs of a mapping; ValueError where it cannot drive the
    character (a required joint left out, or two bones in the other order than their joints)."""
    pairs = [(skeleton.index(m), character.skeleton.index(b)) for m, b in mapping.items() if b is not None]
    given = dict(pairs)
    for role in REQUIRED:
        if roles[role] is not None and roles[role] not in given:
            raise ValueError(f"mapping: {skeleton.joints[roles[role]]} must be mapped (it places and turns the body)")
    ground = [roles[f"{part}.{s}"] for s in "LR" for part in ("foot", "toes")]
    if not any(j in given for j in ground):
        raise ValueError("mapping: no foot or toe is mapped: nothing tells how high the hips stand")
    c_parents = character.skeleton.parents
    for m, c in pairs:
        above = skeleton.parents[m]
        while above >= 0 and above not in given:
            above = skeleton.parents[above]
        if above >= 0:
            a = given[above]
            chain = [c]
            while chain[-1] >= 0 and chain[-1] != a:
                chain.append(c_parents[chain[-1]])
            if chain[-1] != a:
                raise ValueError(f"mapping: {skeleton.joints[m]} -> '{character.skeleton.joints[c]}' is not below "
                                 f"{skeleton.joints[above]} -> '{character.skeleton.joints[a]}'")
    return pairs


def retarget_for(character: Character, skeleton: Skeleton, neutral: torch.Tensor,
                 mapping: dict[str, str | None]) -> Retarget:
    """The model <-> character retarget of a mapping (core/retarget.py)."""
    roles = model_roles(skeleton, neutral)
    pairs = _check_mapping(mapping, character, skeleton, roles)
    given = dict(pairs)
    legs = (roles["upper_leg.L"], roles["upper_leg.R"], given[roles["upper_leg.L"]], given[roles["upper_leg.R"]])
    ground = [(m, given[m]) for s in "LR" for part in ("foot", "toes") for m in [roles[f"{part}.{s}"]] if m in given]
    sk = character.skeleton
    return build_retarget(neutral, torch.as_tensor(skeleton.offsets), skeleton.parents,
                          quaternion_to_matrix(torch.from_numpy(character.rest_rotations)),
                          torch.from_numpy(character.rest_root), torch.as_tensor(sk.offsets), sk.parents,
                          character.end_sites, pairs, legs, ground, (roles["hips"], given[roles["hips"]]))


def motion_to_character(motion: Motion, character: Character, rt: Retarget) -> Motion:
    """A motion on the model's skeleton retargeted onto the character (its contacts kept)."""
    local, root = model_to_character(quaternion_to_matrix(torch.from_numpy(motion.local_rotations)),
                                     torch.from_numpy(motion.root_positions), rt)
    return Motion(character.skeleton, matrix_to_quaternion(local).numpy(), root.numpy(), motion.fps,
                  motion.contacts if len(character.skeleton.feet) == len(motion.skeleton.feet) else None)


def motion_to_model(motion: Motion, skeleton: Skeleton, rt: Retarget) -> Motion:
    """A motion on the character's skeleton retargeted onto the model's (its contacts kept)."""
    local, root = character_to_model(quaternion_to_matrix(torch.from_numpy(motion.local_rotations)),
                                     torch.from_numpy(motion.root_positions), rt)
    return Motion(skeleton, matrix_to_quaternion(local).numpy(), root.numpy(), motion.fps,
                  motion.contacts if len(skeleton.feet) == len(motion.skeleton.feet) else None)


class CharacterInbetweener:
    """An Inbetweener answering requests on a character's skeleton (module docstring).

    ``mapping`` {model joint: character bone or None} defaults to :func:`find_mapping`'s.
    """

    def __init__(self, inbetweener, character: Character, mapping: dict[str, str | None] | None = None,
                 gltf: str | None = None):
        self.inbetweener = inbetweener
        self.gltf = gltf  # the kept glTF file the character was read from (request.CharacterFile.gltf)
        sk = inbetweener.skeleton
        neutral = neutral_rotations(inbetweener.neutral_pose, sk)
        self.mapping = mapping if mapping is not None else find_mapping(character, sk, neutral)
        feet = tuple(character.skeleton.index(self.mapping[sk.joints[f]]) for f in sk.feet
                     if self.mapping.get(sk.joints[f]) is not None)
        self.character = character.with_feet(feet) if len(feet) == len(sk.feet) else character.with_feet(())
        self.retarget = retarget_for(self.character, sk, neutral, self.mapping)
        roles = model_roles(sk, neutral)
        arms = [self.mapping.get(sk.joints[roles[f"upper_arm.{side}"]]) for side in ("L", "R")]
        self.stiffness = _trunk_stiffness(self.character.skeleton,
                                          [self.character.skeleton.index(a) for a in arms if a is not None])

    # what a Rig and the server ask of the model they answer with (inference.Inbetweener's names):
    # no editing model (SKEL-Betweener*) on a character
    editing = False
    editing_model = None

    @property
    def skeleton(self) -> Skeleton:
        return self.character.skeleton

    @property
    def fps(self) -> float:
        return self.inbetweener.fps

    @property
    def neutral_pose(self) -> dict | None:
        """The model's neutral pose (Inbetweener.neutral_pose) on the character: what a new shot
        starts from (session.Rig.new)."""
        pose = self.inbetweener.neutral_pose
        if pose is None:
            return None
        local = neutral_rotations(pose, self.inbetweener.skeleton)                     # (M, 3, 3)
        hips = torch.as_tensor(pose["root_position"], dtype=torch.float64)
        local_c, _ = model_to_character(local, hips, self.retarget)                    # (C, 3, 3)
        root = place_root(local_c, self.retarget.scale * hips, self.retarget)
        return {"rotations": matrix_to_quaternion(local_c).tolist(), "root_position": root.tolist()}

    def info(self) -> dict:
        """The character's skeleton as the editor draws it (Inbetweener.info's fields, offsets in Y-up
        meters), with the model's config and the character's file: source, unit, up axis."""
        sk, c = self.skeleton, self.character
        info = self.inbetweener.info()
        info.update(joints=list(sk.joints), parents=list(sk.parents), offsets=sk.offsets.tolist(),
                    feet=[sk.joints[f] for f in sk.feet],
                    character={"source": c.source, "unit": c.unit, "up": c.up, "gltf": self.gltf,
                               "mapping": {m: b for m, b in self.mapping.items() if b is not None},
                               # the rest pose, as a keyframe pose (the Blender add-on's rest_json)
                               "rest": {"rotations": dict(zip(sk.joints, c.rest_rotations.tolist())),
                                        "root_position": c.rest_root.tolist()}})
        return info

    def file_entry(self, text: bool = True) -> dict:
        """The character as a project keeps it (request.CharacterFile; without its file's text
        unless ``text``): character_from_file reads it back to this same character and mapping."""
        c = self.character
        name = Path(c.source).name[:MAX_NAME]
        entry = {"source": name, "unit": c.unit, "up": c.up, "rest": c.rest,
                 "mapping": mapping_dict(self.mapping, self.inbetweener.skeleton.joints, name),
                 **({"gltf": self.gltf} if self.gltf else {})}
        return {**entry, "bvh": c.text} if text else entry

    def read_take(self, text: str, source: str, unit: str | float | None = None) -> Motion:
        """A BVH take of the character (its text, in the file's own axes and, by default, unit)."""
        return read_character_take(self.character, text, source, unit)

    def bvh_text(self, motion: Motion) -> str:
        """A motion of the character as BVH text in the file's own axes, channel layout and unit."""
        return format_bvh(character_bvh(self.character, motion.local_rotations, motion.root_positions, motion.fps),
                          unit=self.character.unit)

    def __call__(self, request: dict) -> dict:
        """One request on the character -> one ``betweener.motion/1`` on the character."""
        return self.run(parse_request(request, self.skeleton)).to_json_dict()

    @torch.no_grad()
    def run(self, r: RequestArrays) -> Motion:
        """The character's motion for a request validated on its skeleton."""
        pinned = r.pinned()
        r = r.without_pins()  # channel constraints are met on the character's bones by the post-pass alone
        model_motion = self.inbetweener.run(self.model_request(r))
        for _ in range(REFINE if r.masks.constrained().position.any() else 0):   # targets from the last motion
            model_motion = self.inbetweener.run(self.model_request(r, self._pass_positions(model_motion)))
        model_root = torch.from_numpy(model_motion.root_positions)
        local, _ = model_to_character(quaternion_to_matrix(torch.from_numpy(model_motion.local_rotations)),
                                      model_root, self.retarget)
        q = _unmapped_between_keyframes(matrix_to_quaternion(local), r, self.retarget)
        root = place_root(quaternion_to_matrix(q), self.retarget.scale * model_root, self.retarget)
        q[r.keyframe_frames], root[r.keyframe_frames] = r.keyframe_rotations, r.keyframe_roots
        contacts = self._contacts(model_motion, r.frames)
        q, root = self._hold_feet(r, q, root, contacts, r.masks)
        if r.exact or r.pins:
            q, root = self._exact(r, pinned, q, root, contacts)
        feet = list(self.skeleton.feet)
        return Motion(self.skeleton, q.numpy(), root.numpy(), model_motion.fps,
                      contacts[:, feet].numpy() if feet else None)

    def _contacts(self, model_motion: Motion, frames: int) -> torch.Tensor:
        """The model's foot contacts on the character's feet, (T, C)."""
        out = torch.zeros(frames, self.skeleton.num_joints, dtype=torch.float64)
        if self.skeleton.feet and model_motion.contacts is not None:
            out[:, list(self.skeleton.feet)] = torch.from_numpy(model_motion.contacts)
        return out

    def _pass_positions(self, model_motion: Motion) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint positions (T, C, 3) of a model motion retargeted onto the character, and (T, M, 3) its own."""
        local = quaternion_to_matrix(torch.from_numpy(model_motion.local_rotations))
        root = torch.from_numpy(model_motion.root_positions)
        local_c, root_c = model_to_character(local, root, self.retarget)
        sk_c, sk_m = self.skeleton, self.inbetweener.skeleton
        _, p_c = forward_kinematics(local_c, root_c, torch.as_tensor(sk_c.offsets, dtype=torch.float64), sk_c.parents)
        _, p_m = forward_kinematics(local, root, torch.as_tensor(sk_m.offsets, dtype=torch.float64), sk_m.parents)
        return p_c, p_m

    def model_request(self, r: RequestArrays, around: tuple[torch.Tensor, torch.Tensor] | None = None) -> RequestArrays:
        """A request on the character as one on the model's skeleton (exact off: the character's
        own post-pass meets the constraints, ``post_pass_after`` when it will); a constraint on an
        unmapped bone needs options.exact."""
        rt, sk = self.retarget, self.inbetweener.skeleton
        t, nm = r.frames, sk.num_joints
        key_local, key_root = character_to_model(quaternion_to_matrix(r.keyframe_rotations), r.keyframe_roots, rt)
        masks = keyframe_masks(1, t, nm, keyframes=r.keyframe_frames)
        positions = torch.zeros(1, t, nm, 3, dtype=torch.float64)
        rotations = torch.eye(3, dtype=torch.float64).expand(1, t, nm, 3, 3).clone()
        contacts = torch.zeros(1, t, nm, dtype=torch.float64)
        given = torch.zeros(1, t, nm, dtype=torch.bool)
        radius = torch.full((1, t, nm, 3), float("inf"), dtype=torch.float64)
        falloff = torch.zeros((1, t, nm, 3), dtype=r.falloff.dtype)
        c = r.masks.constrained()
        seen = rt.character_to_model_index
        unseen = [j for j in range(self.skeleton.num_joints) if j not in seen
                  and bool((c.position[0, :, j] | c.rotation[0, :, j] | c.contact[0, :, j]).any())]
        if unseen and not r.exact:
            raise RequestError(f"constraints: {', '.join(self.skeleton.joints[j] for j in unseen)}: not mapped onto "
                               "the model's skeleton, so the network cannot see them; set options.exact to have "
                               "the post-pass meet them on the character")
        p_c, p_m = self._interpolated_positions(r) if around is None else around
        for j, m in seen.items():
            masks.position[0, :, m] |= c.position[0, :, j]
            masks.rotation[0, :, m] |= c.rotation[0, :, j]
            masks.contact[0, :, m] |= c.contact[0, :, j]
            positions[0, :, m] = p_m[:, m] + (r.positions[0, :, j] - p_c[:, j]) / rt.scale
            rotations[0, :, m] = r.rotations[0, :, j] @ rt.difference[m].T
            contacts[0, :, m], given[0, :, m] = r.contacts[0, :, j], r.given_contacts[0, :, j]
            radius[0, :, m], falloff[0, :, m] = r.radius[0, :, j], r.falloff[0, :, j]
        base = None
        if r.base_motion is not None:
            base = motion_to_model(r.base_motion, sk, rt).with_contacts()
        return RequestArrays(t, r.keyframe_frames, matrix_to_quaternion(key_local), key_root, masks, positions,
                             rotations, contacts, given, radius, falloff, False, base, post_pass_after=r.exact)

    def _interpolated_positions(self, r: RequestArrays) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint positions (T, C, 3) of the character's keyframes interpolated (slerp, lerp) and
        (T, M, 3) of the same poses on the model's skeleton. A position constraint goes to the model
        as its offset from the interpolated pose, over ``scale``, added to the model's: the two
        bodies' proportions differ (arms, torso), so the target itself over ``scale`` would ask
        the model for another pose than the character's."""
        rt = self.retarget
        keys = torch.tensor(r.keyframe_frames)
        t = torch.arange(r.frames)
        after = torch.searchsorted(keys, t).clamp(1, len(keys) - 1)
        k0, k1 = keys[after - 1], keys[after]
        w = ((t - k0) / (k1 - k0).clamp(min=1)).clamp(0, 1).to(torch.float64)
        q = quaternion_slerp(r.keyframe_rotations[after - 1], r.keyframe_rotations[after], w[:, None, None])
        root = torch.lerp(r.keyframe_roots[after - 1], r.keyframe_roots[after], w[:, None])
        local = quaternion_to_matrix(q)
        sk_c, sk_m = self.skeleton, self.inbetweener.skeleton
        _, p_c = forward_kinematics(local, root, torch.as_tensor(sk_c.offsets, dtype=torch.float64), sk_c.parents)
        local_m, root_m = character_to_model(local, root, rt)
        _, p_m = forward_kinematics(local_m, root_m, torch.as_tensor(sk_m.offsets, dtype=torch.float64), sk_m.parents)
        return p_c, p_m

    def _hold_feet(self, r: RequestArrays, q: torch.Tensor, root: torch.Tensor, contacts: torch.Tensor,
                   masks: Masks) -> tuple[torch.Tensor, torch.Tensor]:
        """Planted feet held on their spans' pins by two-bone IK on the character's legs (footlock.py),
        where its feet hang from its mapped lower and upper legs; untouched entries keep their bits."""
        sk, given = self.skeleton, self.retarget.character_to_model_index
        if not sk.feet or any(sk.parents[f] not in given or sk.parents[sk.parents[f]] not in given for f in sk.feet):
            return q, root
        return lock_feet_quaternions(q, root, sk.offsets, sk.parents, sk.feet, contacts, masks, r.positions)

    def _exact(self, r: RequestArrays, pinned: torch.Tensor, q: torch.Tensor, root: torch.Tensor,
               contacts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The exact post-pass on the character's skeleton (as Inbetweener.run does on the model's)."""
        sk = self.skeleton
        position, rotations, rotation = post_pass_rows(r, pinned, q, sk.parents)
        planted = torch.where(r.given_contacts[0], r.contacts[0] > 0.5, contacts > 0.5)
        limits = r.radius[0, :, :, :2].amin((1, 2))
        q, root = meet_constraints(q, root, torch.as_tensor(sk.offsets, dtype=torch.float64), sk.parents,
                                   r.positions[0], position, rotations, rotation,
                                   keyframes=r.keyframe_frames, planted=planted, limits=limits,
                                   spread=SPREAD, apart=bool(r.exact), stiffness=self.stiffness)
        if r.exact and r.given_contacts.any():  # the post-pass's plant rows are soft; marks are hard
            marks = torch.where(r.given_contacts[0], r.contacts[0], torch.zeros_like(contacts))
            q, root = self._hold_feet(r, q, root, marks, r.masks)
        return q, root


def _trunk_stiffness(skeleton: Skeleton, upper_arms: list[int]) -> np.ndarray:
    """(C,): TRUNK_STIFFNESS on the bones strictly between the root and each upper arm, 1 elsewhere."""
    above = ancestry(tuple(skeleton.parents))[upper_arms].any(0)                  # (C,) an upper arm or above
    above[upper_arms] = False
    above[0] = False
    return np.where(above, TRUNK_STIFFNESS, 1.0)


def model_of(inbetweener):
    """The model itself: ``inbetweener``, or the model a CharacterInbetweener answers with."""
    return inbetweener.inbetweener if isinstance(inbetweener, CharacterInbetweener) else inbetweener


def character_from_file(inbetweener, entry: Any) -> CharacterInbetweener:
    """The model answering on a character given as a request.CharacterFile object (a session's or
    a project's); RequestError names what is wrong with it."""
    f = validated(CharacterFile, entry, "character")
    try:
        character = read_character_text(f.bvh, f.source, f.unit, f.up, f.rest)
        mapping = (None if f.mapping is None else
                   mapping_from_dict(f.mapping, character, inbetweener.skeleton.joints, "character.mapping"))
        return CharacterInbetweener(inbetweener, character, mapping, f.gltf)
    except (MappingError, ValueError) as e:
        raise RequestError(f"character: {e}") from None


def _unmapped_between_keyframes(q: torch.Tensor, r: RequestArrays, rt: Retarget) -> torch.Tensor:
    """Local quaternions (T, C, 4) with each unmapped bone's slerped from one keyframe's to the next."""
    unmapped = [j for j in range(q.shape[1]) if j not in rt.character_to_model_index]
    if not unmapped:
        return q
    keys = torch.tensor(r.keyframe_frames)
    t = torch.arange(q.shape[0])
    after = torch.searchsorted(keys, t).clamp(1, len(keys) - 1)                    # (T,) the next keyframe's index
    k0, k1 = keys[after - 1], keys[after]
    w = ((t - k0) / (k1 - k0).clamp(min=1)).clamp(0, 1).to(q.dtype)[:, None, None]
    kq = r.keyframe_rotations[:, unmapped]                                          # (K, U, 4)
    q = q.clone()
    q[:, unmapped] = quaternion_slerp(kq[after - 1], kq[after], w)
    return q


def run_character_file(character_inbetweener: CharacterInbetweener, src: str | Path, dst: str | Path,
                       bvh: str | Path | None = None) -> int:
    """inference.answer_file on a character; ``bvh`` writes the motion in the character's own unit,
    axes and channel layout. Returns the count."""
    motions = []

    def answer(request: dict) -> dict:
        motions.append(character_inbetweener.run(parse_request(request, character_inbetweener.skeleton)))
        return motions[-1].to_json_dict()

    results = answer_file(src, dst, answer, single=bvh is not None)
    if bvh is not None:
        m = motions[0]
        write_character_bvh(character_inbetweener.character, bvh, m.local_rotations, m.root_positions, m.fps)
    return len(results)
