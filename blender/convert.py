"""The one place where Betweener's conventions meet Blender's.

Betweener (contracts.md): world Y up, meters, quaternions (w, x, y, z),
rotation matrices acting on column vectors. Blender: world Z up, meters,
``mathutils.Quaternion`` also (w, x, y, z). A Betweener point (x, y, z) is the
Blender point (x, -z, y): ``C`` below, a rotation of +90 degrees about X, so
a global orientation ``R`` becomes ``C R C^-1``. Positions here are in the
armature's space; the armature object's own transform is applied on top.

Local rotations need no change of basis: with each bone's rest orientation
``A`` (Betweener basis, ``C^-1 @ bone.matrix_local``) and ``R0 = N^-1 A``,
where ``N`` is the joint's global orientation in the pose the armature's rest
pose shows, a joint's local rotation ``L`` is the pose bone's rotation
``B = pre^-1 L R0`` with ``pre = R0_parent A_parent^-1 A`` (the root:
``pre = A``), so the basis change cancels (see ``BoneFrame``).
"""

from __future__ import annotations

from dataclasses import dataclass

from mathutils import Matrix, Quaternion, Vector

# Betweener (Y up) -> Blender (Z up): (x, y, z) -> (x, -z, y)
C = Matrix(((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)))
C_INV = C.transposed()


def point_to_blender(p) -> Vector:
    """A Betweener position [x, y, z] (Y up) -> a Blender vector (Z up)."""
    return C @ Vector(p)


def point_from_blender(v) -> list[float]:
    """A Blender vector (Z up) -> a Betweener position [x, y, z] (Y up)."""
    return list(C_INV @ Vector(v))


def quat(q) -> Quaternion:
    """A Betweener quaternion [w, x, y, z] -> a normalized mathutils Quaternion (same order)."""
    return Quaternion(q).normalized()


def as_list(q: Quaternion) -> list[float]:
    """A quaternion as the request format's [w, x, y, z]."""
    return [q.w, q.x, q.y, q.z]


def forward_kinematics(parents: list[int], offsets: list, rotations: list[Quaternion], root) -> tuple[list, list]:
    """Local rotations (J quaternions) and the root position (Betweener basis) -> global
    orientations (J quaternions) and positions (J Vectors), as Betweener's kinematics.py."""
    grot: list[Quaternion] = []
    gpos: list[Vector] = []
    for j, p in enumerate(parents):
        if p < 0:
            grot.append(rotations[j])
            gpos.append(Vector(root))
        else:
            grot.append(grot[p] @ rotations[j])
            gpos.append(gpos[p] + grot[p] @ Vector(offsets[j]))
    return grot, gpos


@dataclass(frozen=True)
class BoneFrame:
    """How one joint's local rotation maps to its pose bone's ``rotation_quaternion``.

    ``pre`` and ``post`` are fixed per bone (from the rest pose); ``rest`` and ``head``
    are the bone's rest orientation (3x3, armature space) and head, used for the root's
    translation (``location`` is in the rest bone's frame, as Blender keys it)."""

    pre: Quaternion
    post: Quaternion
    rest: Matrix
    head: Vector

    def to_bone(self, local: Quaternion) -> Quaternion:
        return (self.pre.inverted() @ local @ self.post).normalized()

    def from_bone(self, bone: Quaternion) -> Quaternion:
        return (self.pre @ bone @ self.post.inverted()).normalized()

    def location_to_bone(self, root) -> Vector:
        """The root's Betweener position -> the root bone's ``location``."""
        return self.rest.inverted() @ (point_to_blender(root) - self.head)

    def location_from_bone(self, location) -> list[float]:
        return point_from_blender(self.head + self.rest @ Vector(location))


def bone_frames(parents: list[int], rest_matrices: list[Matrix], rest_globals: list[Quaternion]) -> list[BoneFrame]:
    """The BoneFrame of every joint from its bone's ``matrix_local`` (armature space, 4x4) and
    the global orientation (Betweener basis) of the joint in the pose the rest pose shows."""
    a = [(C_INV @ m.to_3x3()).to_quaternion() for m in rest_matrices]
    r0 = [n.inverted() @ aj for n, aj in zip(rest_globals, a)]
    frames = []
    for j, p in enumerate(parents):
        pre = a[j] if p < 0 else r0[p] @ a[p].inverted() @ a[j]
        frames.append(BoneFrame(pre.normalized(), r0[j].normalized(), rest_matrices[j].to_3x3(),
                                rest_matrices[j].translation.copy()))
    return frames
