"""glTF 2.0 characters: a skin's joints as a character's skeleton.

A glTF/GLB file with a skin (Khronos glTF 2.0: Y up, meters, quaternions as (x, y, z, w))
becomes a character (formats/character.py) through a BVH of its skeleton, read with the rest
pose of its first frame (``rest="first"``):

- one BVH joint per skin joint, depth first from the skin's root joint (the one joint whose
  parent is no joint), named as its node (whitespace made ``_``, repeats numbered);
- each joint's OFFSET is its node's translation, in meters (times the uniform scale of the
  nodes above it), and its first-frame rotation is its node's rotation, so the character's
  local rotations are the nodes' own: a motion of the character is the nodes' rotations
  (the editor drives and exports the file's skinned mesh with them);
- the root joint's first frame holds its world rotation and position, with the transforms
  of the nodes above it (an ``Armature`` node turned and scaled 0.01, as Mixamo's files come
  through Blender) folded in;
- a leaf gets an end site half its own bone's length on, along that bone.

Refused, with what is wrong: no skin, a skin of several root joints, a node between two
joints that is no joint, and scales that are not uniform.
"""

from __future__ import annotations

import re
import struct

import numpy as np
import torch

from betweener.core.rotations import matrix_to_quaternion, quaternion_to_euler, quaternion_to_matrix
from betweener.formats.jsontext import parse_json

GLB_MAGIC = 0x46546C67   # "glTF"
JSON_CHUNK = 0x4E4F534A  # "JSON"
UNIFORM = 1e-3           # how far apart a scale's three factors may be and still be one scale


def gltf_json(data: bytes, source: str = "glTF") -> dict:
    """The JSON of a GLB (binary glTF) or a .gltf file's bytes; ValueError if it is neither."""
    if len(data) >= 20 and struct.unpack_from("<I", data, 0)[0] == GLB_MAGIC:
        version, _ = struct.unpack_from("<II", data, 4)
        length, kind = struct.unpack_from("<II", data, 12)
        if version != 2 or kind != JSON_CHUNK or 20 + length > len(data):
            raise ValueError(f"{source}: not a glTF 2.0 binary (version {version}, first chunk {kind:#x})")
        data = data[20:20 + length]
    d = parse_json(data, source)
    if not isinstance(d, dict) or not isinstance(d.get("nodes"), list):
        raise ValueError(f"{source}: not glTF (no nodes)")
    return d


def _local(node: dict, source: str) -> tuple[np.ndarray, float]:
    """A node's local transform (4, 4) and its uniform scale."""
    if "matrix" in node:
        m = np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T   # glTF stores columns
    else:
        x, y, z, w = node.get("rotation", [0.0, 0.0, 0.0, 1.0])
        r = quaternion_to_matrix(torch.tensor([w, x, y, z], dtype=torch.float64)).numpy()
        m = np.eye(4)
        m[:3, :3] = r * np.asarray(node.get("scale", [1.0, 1.0, 1.0]))
        m[:3, 3] = node.get("translation", [0.0, 0.0, 0.0])
    scales = np.linalg.norm(m[:3, :3], axis=0)
    if np.ptp(scales) > UNIFORM * scales.max():
        raise ValueError(f"{source}: node '{node.get('name', '?')}' has a scale that is not uniform "
                         f"({', '.join(f'{s:g}' for s in scales)})")
    return m, float(scales.mean())


def _names(nodes: list[dict], order: list[int]) -> list[str]:
    names, seen = [], {}
    for n in order:
        base = re.sub(r"\s+", "_", str(nodes[n].get("name") or f"node{n}"))[:60] or f"node{n}"
        count = seen.get(base, 0)
        seen[base] = count + 1
        names.append(base if count == 0 else f"{base}.{count}")
    return names


def skin_bvh(data: bytes, source: str = "glTF", skin: int = 0) -> tuple[str, list[int]]:
    """The skeleton of a glTF file's ``skin`` as BVH text in meters (module docstring) and the
    node index of each BVH joint, in the file's order."""
    d = gltf_json(data, source)
    nodes, skins = d["nodes"], d.get("skins") or []
    if not 0 <= skin < len(skins):
        raise ValueError(f"{source}: no skin {skin} (it has {len(skins)}): a character needs a skinned mesh")
    joints = set(skins[skin].get("joints", []))
    parent = {c: i for i, n in enumerate(nodes) for c in n.get("children", [])}
    roots = [j for j in joints if parent.get(j) not in joints]
    for j in roots:
        if any(a in joints for a in _ancestors(j, parent)):
            raise ValueError(f"{source}: node '{nodes[parent[j]].get('name', parent[j])}' sits between joints but "
                             "is no joint of the skin")
    if len(roots) != 1:
        raise ValueError(f"{source}: the skin has {len(roots)} root joints "
                         f"({', '.join(str(nodes[j].get('name', j)) for j in roots[:4])}); a character has one")
    above = np.eye(4)
    for a in reversed(_ancestors(roots[0], parent)):
        above = above @ _local(nodes[a], source)[0]
    order = []

    def walk(n: int) -> None:
        order.append(n)
        for c in nodes[n].get("children", []):
            if c in joints:
                walk(c)
    walk(roots[0])
    names = _names(nodes, order)
    lines = ["HIERARCHY"]
    values = []

    def write(k: int, world: np.ndarray, depth: int) -> None:
        n = order[k]
        local, _ = _local(nodes[n], source)
        pad = "  " * depth
        scale = float(np.linalg.norm(world[:3, 0]))                 # of the frame this node sits in
        m = world @ local if depth == 0 else local
        rot = m[:3, :3] / np.linalg.norm(m[:3, :3], axis=0)
        angles = np.rad2deg(quaternion_to_euler(matrix_to_quaternion(torch.from_numpy(rot)), "ZXY").numpy())
        if depth == 0:
            offset, channels = np.zeros(3), "6 Xposition Yposition Zposition"
            values.extend([*m[:3, 3], *angles])
        else:
            offset, channels = local[:3, 3] * scale, "3"
            values.extend(angles)
        lines.extend([f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {names[k]}", f"{pad}{{",
                      f"{pad}  OFFSET {offset[0]:.7g} {offset[1]:.7g} {offset[2]:.7g}",
                      f"{pad}  CHANNELS {channels} Zrotation Xrotation Yrotation"])
        inner = world @ local
        kids = [order.index(c) for c in nodes[n].get("children", []) if c in joints]
        for c in kids:
            write(c, inner, depth + 1)
        if not kids:  # half the bone's length on, in the joint's own frame
            end = rot.T @ (offset * 0.5) if depth else np.array([0.0, 0.1, 0.0])
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {end[0]:.7g} {end[1]:.7g} {end[2]:.7g}",
                          f"{pad}  }}"])
        lines.append(f"{pad}}}")
    write(0, above, 0)
    lines.extend(["MOTION", "Frames: 1", "Frame Time: 0.0333333", " ".join(f"{v:.7g}" for v in values)])
    return "\n".join(lines) + "\n", order


def _ancestors(n: int, parent: dict[int, int]) -> list[int]:
    """The nodes above ``n``, nearest first."""
    out = []
    while n in parent:
        n = parent[n]
        out.append(n)
    return out


def gltf_character_file(data: bytes, source: str) -> tuple[dict, list[int]]:
    """A glTF character as sessions and projects take it (request.CharacterFile: its skeleton's
    BVH, read in meters, Y up, rest from the first frame), and the node of each of its joints."""
    text, nodes = skin_bvh(data, source)
    return {"source": source, "bvh": text, "unit": 1.0, "up": "y", "rest": "first"}, nodes

