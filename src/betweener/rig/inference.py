"""In-betweening requests: ``betweener.request/1`` in, ``betweener.motion/1`` out.

A request lives in the world frame; the model was trained on canonical
windows. :class:`Inbetweener` turns the request into the canonical frame of
its first keyframe (root over the origin, facing +Z, exactly as training
windows are), runs the model, turns the motion back, and writes the
requested keyframes back bit for bit.

A request with a ``base_motion`` goes to the editing model (SKEL-Betweener*,
models/base_motion.py), whose node states start from that motion: the bundled one, or
the one loaded with ``editing_model=``.

A window longer than the network's training windows (30 frames) is made
coarse to fine (longshot.py) by a model that takes a stride. Planted feet
are then held in place (footlock.py: contact spans, one pin each, two-bone
IK), user contact marks as hard pins, before the optional exact post-pass.

Keyframes carry no contact labels of their own; unless a request gives a
``contact`` constraint on a keyframe frame, a foot counts as planted there
when the lowest joint of the foot is within 6.5 cm of the ground
(contacts.pose_contacts).
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections import OrderedDict
from dataclasses import replace
from pathlib import Path
from typing import Callable

import torch

from betweener.core import kinematics_np as kn
from betweener.core.contacts import pose_contacts
from betweener.core.exact import FALLOFF_SHAPES, SPREAD, falloff, kept_reach, meet_constraints, reach_options
from betweener.core.footlock import lock_feet_quaternions, without_pinned
from betweener.core.kinematics import forward_kinematics, local_to_global
from betweener.core.mapping import head_of
from betweener.core.response import smooth_response_quaternions
from betweener.core.rotations import (
    euler_to_matrix,
    matrix_to_euler,
    matrix_to_quaternion,
    quaternion_multiply,
    quaternion_slerp,
    quaternion_to_matrix,
)
from betweener.core.skeleton import Skeleton
from betweener.data.windows import facing_turn, yaw_matrix
from betweener.formats.bvh import format_bvh, parse_bvh
from betweener.formats.files import atomic_write
from betweener.formats.jsontext import parse_json
from betweener.formats.motion import Motion
from betweener.models.masks import Masks
from betweener.models.registry import DEFAULT_CHECKPOINT, DEFAULT_EDITING, DEFAULT_LONG, load_model
from betweener.models.skel_betweener import Inputs, Outputs, SkelBetweener
from betweener.rig.longshot import generate_long, is_long, plan_joints
from betweener.rig.request import EULER_ORDER, RequestArrays, RequestError, nearest_euler, parse_request
from betweener.rig.runtime import TORCHSCRIPT, TracedBetweener, intra_op_threads, load_onnx, session_options

BACKENDS = ("torchscript", "onnx", "torch")
# the fastest on a CPU that starts at once (docs/model.md, "Real-time inference"), where torch has it
DEFAULT_BACKEND = "torchscript" if TORCHSCRIPT else "torch"
CACHED_PASSES = 256  # coarse and fine passes of long shots kept for reuse (a few shots' worth)
DEFAULT_THREADS = 1  # 2 threads were 2-15x slower while training held both cores (docs/model.md)


class Inbetweener:
    """A loaded model answering requests on its skeleton.

    ``forward`` runs the model (Inputs -> Outputs): the torch module itself,
    or a graph of it (runtime.TracedBetweener, runtime.OnnxBetweener).
    torch runs it on ``threads`` intra-op threads (its own setting is restored
    after each request); an ONNX Runtime session has its own, set on load.
    """

    def __init__(self, model: SkelBetweener, skeleton: Skeleton, fps: float = 30.0,
                 forward: Callable[[Inputs], Outputs] | None = None, threads: int = DEFAULT_THREADS,
                 neutral_pose: dict | None = None, editing_model: "Inbetweener | None" = None, lock_feet: bool = True,
                 long_model: str | Path | None = None, long_backend: str = "torch"):
        self.model, self.skeleton, self.fps = model.eval(), skeleton, fps
        self.lock_feet = lock_feet  # planted feet held on their spans' pins (footlock.py)
        # the passes of long shots (longshot.py) by their request: an edit reruns only its segment
        self._passes: OrderedDict[str, tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = OrderedDict()
        self._passes_lock = threading.Lock()
        self._plan = plan_joints(skeleton.parents, skeleton.feet)  # joints that steer a long shot's coarse pass
        # meet_constraints' keywords for the post-pass that keeps the network's reach (exact.reach_options)
        self.reach_options = reach_options(skeleton.parents, head_of(skeleton.joints, skeleton.parents,
                                                                     skeleton.offsets))
        self.forward, self.threads = forward or self.model, threads
        # {"rotations": (J, 4) local, "root_position": (3,)}: the training data's average pose
        self.neutral_pose = neutral_pose
        self.editing_model = editing_model  # answers requests with a base motion (None: they are refused)
        if editing_model is not None and not editing_model.skeleton.same_topology(skeleton):
            raise ValueError("the editing model was trained on another skeleton than the model's")
        # a model without a stride input makes windows beyond MAX_FRAMES by one that has one: the
        # checkpoint named, loaded on the first such window
        self._long_path, self._long_backend = None if self.takes_stride else long_model, long_backend
        self._long: Inbetweener | None = None
        self._long_lock = threading.Lock()

    @classmethod
    def load(cls, checkpoint: str | Path | None = None, backend: str = DEFAULT_BACKEND,
             threads: int = DEFAULT_THREADS, editing_model: str | Path | None = None,
             long_model: str | Path | None = None) -> "Inbetweener":
        """The model of ``checkpoint`` (default: the bundled one) on a backend of BACKENDS,
        with the editing model of ``editing_model`` (default: with the bundled model, the bundled
        editing model where it exists), and for windows beyond 30 frames, where the model takes no
        stride, the long-shot model of ``long_model`` (default: with the bundled model, the bundled
        long-shot model where it exists; loaded on the first such window).

        ``torchscript`` traces the model on load (about a second); ``onnx`` runs
        the export kept beside the checkpoint, exporting it first when it is
        missing or was made from other weights (runtime.load_onnx); ``torch``
        runs the module eagerly, as an editing model always runs (its graphs
        take no base motion).
        """
        if backend not in BACKENDS:
            raise ValueError(f"unknown backend '{backend}'; choose one of {', '.join(BACKENDS)}")
        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        if not path.exists():
            where = ("; the bundled models ship in the repository's models/ folder: set BETWEENER_MODELS to such "
                     "a folder" if checkpoint is None else "")
            raise FileNotFoundError(f"no model at {path}{where}; train one with 'betweener train' or pass "
                                    "--checkpoint")
        model, skeleton, state = load_model(path)
        pose = state.get("neutral_pose")
        if getattr(model.cfg, "editing", False):
            return cls(model, skeleton, threads=threads, neutral_pose=pose)
        # the bundled model comes with the bundled editing_model; another model with the one named
        editing_model = Path(editing_model) if editing_model else DEFAULT_EDITING if checkpoint is None and DEFAULT_EDITING.exists() else None
        helper = cls.load(editing_model, "torch", threads) if editing_model else None
        long_model = Path(long_model) if long_model else DEFAULT_LONG if checkpoint is None and DEFAULT_LONG.exists() else None
        more = {"neutral_pose": pose, "editing_model": helper, "long_model": long_model, "long_backend": backend}
        if helper is not None and not helper.editing:
            raise ValueError(f"{editing_model}: not an editing model (train one with 'betweener train --config edit')")
        if backend == "torchscript":
            with intra_op_threads(threads):  # its warm-up runs too
                return cls(model, skeleton, forward=TracedBetweener(model), threads=threads, **more)
        if backend == "onnx":
            return cls(model, skeleton, forward=load_onnx(path, model, session_options(threads)), threads=threads,
                       **more)
        return cls(model, skeleton, threads=threads, **more)

    @property
    def editing(self) -> bool:
        """Whether this is an editing model (SKEL-Betweener*: requests need a base motion)."""
        return bool(getattr(self.model.cfg, "editing", False))

    @property
    def takes_stride(self) -> bool:
        """Whether the model takes windows of every s-th frame (long shots go coarse to fine)."""
        return bool(getattr(self.model.cfg, "stride_input", False))

    def _long_shots(self) -> "Inbetweener | None":
        """What runs the passes of a window beyond MAX_FRAMES, coarse to fine: this model where it
        takes a stride, else its long-shot model (None: the window is one pass of this model)."""
        if self.takes_stride:
            return self
        if self._long_path is None:
            return None
        with self._long_lock:
            if self._long is None:
                long = Inbetweener.load(self._long_path, self._long_backend, self.threads)
                if not long.takes_stride or not long.skeleton.same_topology(self.skeleton):
                    raise ValueError(f"{self._long_path}: a long-shot model takes a stride input and the model's "
                                     "skeleton")
                self._long = long
            return self._long

    def info(self) -> dict:
        """The skeleton and config, as ``betweener info --json`` prints them."""
        from dataclasses import asdict

        sk = self.skeleton
        return {"joints": list(sk.joints), "parents": list(sk.parents), "offsets": sk.offsets.tolist(),
                "fps": self.fps, "feet": [sk.joints[f] for f in sk.feet], "config": asdict(self.model.cfg)}

    def read_take(self, text: str, source: str, unit: str | float | None = None) -> Motion:
        """A BVH take (its text, lengths in ``unit``, default cm) on this model's skeleton (ValueError
        if it is another)."""
        m = Motion.from_bvh(parse_bvh(text, source=source, unit="cm" if unit is None else unit), source=source)
        sk = self.skeleton
        if not m.skeleton.same_topology(sk):
            raise ValueError(f"the skeleton of '{source}' ({m.skeleton.num_joints} joints) is not the model's "
                             f"({sk.num_joints} joints: {', '.join(sk.joints[:4])}, ...)")
        return Motion(sk, m.local_rotations, m.root_positions, m.fps)

    def bvh_text(self, motion: Motion) -> str:
        """A motion of this model's skeleton as BVH text, in cm."""
        return format_bvh(motion.to_bvh())

    def __call__(self, request: dict) -> dict:
        """One request object -> one ``betweener.motion/1`` object (RequestError if it is invalid)."""
        return self.run(parse_request(request, self.skeleton)).to_json_dict()

    @torch.no_grad()
    def run(self, r: RequestArrays) -> Motion:
        """The motion of a validated request.

        Constraints with an area of influence (a ``radius``) act through a blend:
        the motion without them, and the motion with everything, mixed by
        weights that are 1 at each such constraint's frame and 0 from
        ``radius + 1`` frames away, so farther frames keep the motion they had
        without it (the network itself sees the whole window and would change
        them all). In between, the weights have the constraint's ``falloff``
        shape (exact.falloff): a raised cosine (smooth), a triangle (linear), or
        1 over the whole area (constant). The exact post-pass keeps the same limits.

        A rotation constraint that pins some Euler channels only (``channels``) is
        not given to the network: its free channels are what the network's motion
        has there, its pinned ones its own (post_pass_rows), and the exact
        post-pass meets that whole rotation, with or without ``options.exact``.

        With ``options.exact`` the post-pass meets every constraint. Without it, it
        meets each constrained entry where the network's raw motion has it: the
        same smoothed response around it (response.py), the network's own reach
        at it (docs/model.md, "Without options.exact"), except where the network
        came within exact.NEAR of a position, which is met (exact.kept_reach), and
        on a planted foot, which keeps footlock's pin (_unplanted).

        A request with a base motion is answered by the editing model.
        """
        # every torch operation of a request on the model's threads, not only the network's: the small
        # ones around it (the canonical frame, conversions) are no faster on two threads, and while
        # another process holds a core (the editor's browser, training) each cost milliseconds on them
        with intra_op_threads(self.threads):
            return self._run(r)

    def _run(self, r: RequestArrays) -> Motion:
        """run, on the model's threads."""
        if r.base_motion is not None and not self.editing:
            if self.editing_model is None:
                raise RequestError("base_motion: no editing model (SKEL-Betweener*) is loaded; train one with "
                                   "'betweener train --config edit' and pass it as the editing_model")
            return self.editing_model.run(r)
        if r.base_motion is None and self.editing:
            raise RequestError("base_motion: this is an editing model (SKEL-Betweener*); a request needs one")
        sk = self.skeleton
        pinned = r.pinned()
        r = r.without_pins()  # the network sees the rest of the request only
        sparse = r.masks.constrained()
        post = r
        if (not r.exact and not r.post_pass_after and r.base_motion is None
                and bool((sparse.position | sparse.rotation).any())):
            # without options.exact the motion keeps the network's reach: each constrained entry where
            # the network's own motion has it, met there by the post-pass on the smoothed response
            raw_q, raw_root, _ = self._blended(r, smooth=False, reuse=True)
            post = _reached(r, raw_q, raw_root, sk)
        local_q, root, contacts = self._blended(r, smooth=post.exact or r.post_pass_after, reuse=post is not r)
        if post.exact or r.pins:  # meet the constraints (or the network's reach) by the post-pass of exact.py
            planted = torch.where(r.given_contacts[0], r.contacts[0] > 0.5, contacts > 0.5)
            if post is not r:
                post = _unplanted(post, planted, sk)
            position, rotations, rotation = post_pass_rows(post, pinned, local_q, sk.parents)
            # a frame's corrections stay within the smallest area of influence of its entries
            limits = r.radius[0, :, :, :2].amin((1, 2))                                 # (T,)
            local_q, root = meet_constraints(local_q, root, torch.as_tensor(sk.offsets, dtype=torch.float64),
                                             sk.parents, post.positions[0], position, rotations, rotation,
                                             keyframes=r.keyframe_frames, planted=planted, limits=limits,
                                             spread=SPREAD, apart=bool(r.exact),
                                             **(self.reach_options if post is not r else {}))
            if post.exact and self.lock_feet and r.given_contacts.any():  # the post-pass's plant rows are soft; marks are hard
                marks = torch.where(r.given_contacts[0], r.contacts[0], torch.zeros_like(contacts))
                local_q, root = self._hold_feet(r, r.masks, local_q, root, marks)
        contacts_out = contacts[:, list(sk.feet)].numpy() if sk.feet else None
        return Motion(sk, local_q.numpy(), root.numpy(), self.fps, contacts_out)

    def _blended(self, r: RequestArrays, smooth: bool,
                 reuse: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The network's motion for a request (_generate), with its constraints that have an area of
        influence blended in over their areas (run's docstring)."""
        local_q, root, contacts = self._generate(r, r.masks, smooth, reuse)
        limited = torch.isfinite(r.radius[0])                                        # (T, J, 3): given entries only
        if limited.any():
            base_q, base_root, base_contacts = self._generate(r, r.without_limited(), smooth, reuse)
            frames, _, _ = torch.nonzero(limited, as_tuple=True)
            shapes = [FALLOFF_SHAPES[k] for k in r.falloff[0][limited].tolist()]
            w = falloff(frames.tolist(), r.frames, r.radius[0][limited] + 1, shape=shapes).amax(0)  # (T,)
            local_q = torch.where(w[:, None, None] > 0, quaternion_slerp(base_q, local_q, w[:, None, None]), base_q)
            root = torch.lerp(base_root, root, w[:, None])
            contacts = torch.lerp(base_contacts, contacts, w[:, None])
        return local_q, root, contacts

    def _generate(self, r: RequestArrays, masks: Masks, smooth: bool,
                  reuse: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The network's motion for a request under ``masks``, in the world frame, float64:
        local rotations (T, J, 4), root positions (T, 3), contacts (T, J); keyframes exact.
        A long window goes coarse to fine where the model takes a stride. With ``smooth`` (a
        post-pass follows), the network's response to the sparse constraints is smoothed in time
        first (response.py). Planted feet are then held (footlock.py), before any blend, so an
        area of influence holds for them too. With ``reuse`` the network's pass is kept in the
        cache of passes, so that run's two motions of one request (raw, smoothed) share it (a drag
        step of its own pays no cache for it)."""
        shots = self._long_shots() if is_long(r.frames) and r.base_motion is None else None
        long = shots is not None
        if long:
            local_q, root, contacts = generate_long(shots._cached_window, r, masks, self._plan, shots._cached_long)
        else:
            local_q, root, contacts = (self._cached_window if reuse else self._window)(r, masks, 1.0)
        sparse = masks.constrained()
        if smooth and r.base_motion is None and (sparse.position | sparse.rotation).any():
            # the keyframes-only pass is the same through a drag: answered from the cache of passes
            bare, base_masks = _keyframes_only(r), masks.keyframes_only()
            base_q, base_root, _ = (shots._cached_long(bare, base_masks) if long
                                    else self._cached_window(bare, base_masks, 1.0))
            local_q, root = smooth_response_quaternions(base_q, local_q, base_root, root, masks.keyframes[0])
        if self.lock_feet:
            local_q, root = self._hold_feet(r, masks, local_q, root, contacts)
        return local_q, root, contacts

    def _hold_feet(self, r: RequestArrays, masks: Masks, local_q: torch.Tensor, root: torch.Tensor,
                   contacts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """footlock.lock_feet on one motion (local quaternions (T, J, 4), root (T, 3), contacts (T, J));
        the quaternions it leaves alone are returned bit for bit."""
        sk = self.skeleton
        return lock_feet_quaternions(local_q, root, sk.offsets, sk.parents, sk.feet, contacts, masks, r.positions)

    def _cached_window(self, r: RequestArrays, masks: Masks,
                       stride: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """_window, answered from the cache of passes when the same pass was run before."""
        return self._memo(("window", stride), r, masks, lambda: self._window(r, masks, stride))

    def _cached_long(self, r: RequestArrays, masks: Masks) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """A long window's or segment's whole coarse-to-fine motion (generate_long), answered from
        the cache when it was made before: its assembly from tens of cached passes cost a 240-frame
        drag step more than its one pass that changed."""
        return self._memo(("long",), r, masks, lambda: generate_long(self._cached_window, r, masks, self._plan,
                                                                      self._cached_long))

    def forget_passes(self) -> None:
        """Empty the cache of passes (``betweener bench`` times each figure from an empty one: a
        figure whose drag passes where another's did would be answered from it)."""
        with self._passes_lock:
            self._passes.clear()

    def _memo(self, kind: tuple, r: RequestArrays, masks: Masks,
              compute: Callable[[], tuple[torch.Tensor, ...]]) -> tuple[torch.Tensor, ...]:
        """``compute()``, or its result kept from the same ``kind`` of pass on the same request."""
        digest = hashlib.sha1(repr((kind, r.frames, r.keyframe_frames)).encode())
        for x in (r.keyframe_rotations, r.keyframe_roots, masks.keyframes, masks.position, masks.rotation,
                  masks.contact, r.positions, r.rotations, r.contacts, r.given_contacts):
            digest.update(x.contiguous().numpy().tobytes())
        key = digest.hexdigest()
        with self._passes_lock:
            hit = self._passes.get(key)
            if hit is not None:
                self._passes.move_to_end(key)
        if hit is None:
            hit = compute()
            with self._passes_lock:
                self._passes[key] = hit
                while len(self._passes) > CACHED_PASSES:
                    self._passes.popitem(last=False)
        return tuple(x.clone() for x in hit)

    def _window(self, r: RequestArrays, masks: Masks,
                stride: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One pass of the network over a request's window whose samples are ``stride`` frames apart."""
        sk, t = self.skeleton, r.frames
        offsets = torch.as_tensor(sk.offsets, dtype=torch.float64)
        # the small conversions in NumPy (kinematics_np): in torch they cost a drag step 2 ms more
        key_grot, key_gpos = (torch.from_numpy(x) for x in kn.forward_kinematics(
            kn.quaternion_to_matrix(r.keyframe_rotations.numpy()), r.keyframe_roots.numpy(), offsets.numpy(),
            tuple(sk.parents)))                                                          # (K, J, 3, 3), (K, J, 3)
        turn, origin = _canonical_frame(key_gpos[0], key_grot[0], sk)                   # (3, 3), (3,)
        turn_q = matrix_to_quaternion(turn)

        def to_canon(p):  # (..., 3) world -> canonical
            return (p - origin) @ turn.T

        frames = r.keyframe_frames
        positions = to_canon(r.positions)
        rotations = quaternion_multiply(turn_q, _quaternions(r.rotations))              # (1, T, J, 4)
        positions[0, frames] = to_canon(key_gpos)
        rotations[0, frames] = quaternion_multiply(turn_q, _quaternions(key_grot))
        local = torch.zeros(1, t, sk.num_joints, 4, dtype=torch.float64)
        local[..., 0] = 1.0
        local[0, frames] = r.keyframe_rotations
        local[0, frames, 0] = quaternion_multiply(turn_q, r.keyframe_rotations[:, 0])
        root = torch.zeros(1, t, 3, dtype=torch.float64)
        root[0, frames] = to_canon(r.keyframe_roots)
        contacts = r.contacts.clone()
        contacts[0, frames] = torch.where(r.given_contacts[0, frames], contacts[0, frames], pose_contacts(key_gpos, sk))
        base = None
        if r.base_motion is not None:  # its global motion in the canonical frame
            grot, gpos = (torch.from_numpy(x) for x in r.base_motion.global_transforms())
            base_contacts = torch.zeros(t, sk.num_joints, dtype=torch.float64)
            if sk.feet:
                base_contacts[:, list(sk.feet)] = torch.from_numpy(r.base_motion.contacts)
            base = (to_canon(gpos)[None].float(), quaternion_multiply(turn_q, grot)[None].float(),
                    base_contacts[None].float())
        inputs = Inputs(positions.float(), rotations.float(), contacts.float(), local.float(), root.float(),
                        offsets.float()[None], masks, base, torch.tensor([stride]))
        out = self.forward(inputs)
        # back to the world frame, in float64
        local_q = _quaternions(out.local_rotations[0].double())                          # (T, J, 4)
        local_q[:, 0] = quaternion_multiply(turn_q * _CONJUGATE, local_q[:, 0])          # turned back
        root_w = out.root_positions[0].double() @ turn + origin
        local_q[frames] = r.keyframe_rotations
        root_w[frames] = r.keyframe_roots
        return local_q, root_w, out.contacts[0].double()


_CONJUGATE = torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=torch.float64)


def _quaternions(m: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) float64 -> canonical quaternions (..., 4), by kinematics_np."""
    return torch.from_numpy(kn.matrix_to_quaternion(m.numpy()))


def _reached(r: RequestArrays, local_q: torch.Tensor, root: torch.Tensor, sk: Skeleton) -> RequestArrays:
    """The request with each constrained position and rotation where a motion (local_q (T, J, 4),
    root (T, 3)) has it (a position the motion came near, where it is: exact.kept_reach), and
    options.exact on: what the post-pass meets to keep that motion's reach."""
    grot, gpos = forward_kinematics(quaternion_to_matrix(local_q), root, torch.as_tensor(sk.offsets, dtype=torch.float64),
                                    sk.parents)                                  # (T, J, 3, 3), (T, J, 3)
    m = r.masks
    return replace(r, positions=torch.where(m.position[..., None], kept_reach(gpos[None], r.positions), r.positions),
                   rotations=torch.where(m.rotation[..., None, None], grot[None], r.rotations), exact=True)


def _unplanted(r: RequestArrays, planted: torch.Tensor, sk: Skeleton) -> RequestArrays:
    """The request (the network's reach, _reached) without the positions that footlock's pins hold
    on planted (T, J) frames (footlock.without_pinned)."""
    position = without_pinned(r.masks.position[0], planted, sk.feet, sk.parents)[None]
    return replace(r, masks=replace(r.masks, position=position))


def _keyframes_only(r: RequestArrays) -> RequestArrays:
    """The request without the values of its sparse constraints (the masks say which entries are
    read; zeroed, a pass from the keyframes alone has the same cache key whatever they are)."""
    return replace(r, positions=torch.zeros_like(r.positions), rotations=torch.eye(3, dtype=r.rotations.dtype)
                   .expand_as(r.rotations).clone())


def post_pass_rows(r: RequestArrays, pinned: torch.Tensor, local_q: torch.Tensor,
                   parents) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """What the exact post-pass meets on a motion (local_q (T, J, 4)) of a request whose channel
    constraints (``pinned`` (1, T, J), RequestArrays.pinned) are out of its masks: the position
    mask (T, J), the rotation targets (T, J, 3, 3) and the rotation mask (T, J). With
    options.exact every constraint, without it the channel constraints alone. A channel
    constraint's target is a whole global rotation: its pinned Euler channels (EULER_ORDER) at
    the constraint's own angles, the others at the motion's, both measured in the pin's space
    (the world, or the parent's orientation in the motion)."""
    c = r.masks.constrained()
    position = c.position[0] if r.exact else torch.zeros_like(c.position[0])
    rotation = c.rotation[0] | pinned[0] if r.exact else pinned[0]
    rotations = r.rotations[0].clone()
    if r.pins:
        grot = local_to_global(quaternion_to_matrix(local_q), parents)                # (T, J, 3, 3)
    for p in r.pins:
        parent = parents[p.joint]
        frame = grot[p.frame, parent] if p.space == "local" and parent >= 0 else torch.eye(3, dtype=torch.float64)
        free = matrix_to_euler(frame.T @ grot[p.frame, p.joint], EULER_ORDER)
        target = matrix_to_euler(frame.T @ r.rotations[0, p.frame, p.joint], EULER_ORDER)
        rotations[p.frame, p.joint] = frame @ euler_to_matrix(_with_channels(free, target, p.channels), EULER_ORDER)
    return position, rotations, rotation


def _with_channels(free: torch.Tensor, target: torch.Tensor, channels: tuple[int, ...]) -> torch.Tensor:
    """Euler angles (3,): ``free`` with ``channels`` taken from the target's triple nearest to
    ``free`` (request.nearest_euler), so that the mix is of angles on the same branch."""
    best = torch.from_numpy(nearest_euler(target.numpy(), free.numpy())).to(free.dtype)
    out = free.clone()
    out[list(channels)] = best[list(channels)]
    return out


def _canonical_frame(gpos: torch.Tensor, grot: torch.Tensor, sk: Skeleton) -> tuple[torch.Tensor, torch.Tensor]:
    """The turn (3, 3) and origin (3,) that put a pose (J, 3) / (J, 3, 3) over the origin facing +Z."""
    yaw = facing_turn(gpos, matrix_to_quaternion(grot[0]), sk)
    origin = gpos[0] * torch.tensor([1.0, 0.0, 1.0], dtype=gpos.dtype)
    return yaw_matrix(yaw).to(gpos.dtype), origin


def answer_file(src: str | Path, dst: str | Path, answer: Callable[[dict], dict], single: bool = False) -> list[dict]:
    """Answer a .json request (-> .json motion) or a .jsonl batch (-> .jsonl motions, in order) with
    ``answer``; ``single`` refuses a batch of more than one. Every request is answered before ``dst``
    is written (atomically), so a refused one leaves nothing; errors name the file and line."""
    src, dst = Path(src), Path(dst)
    batch = src.suffix.lower() == ".jsonl"
    text = src.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip()] if batch else [text]
    if single and batch and len(lines) > 1:
        raise RequestError("--bvh takes a single request, not a batch")
    results = []
    for i, line in enumerate(lines, start=1):
        where = f"{src}:{i}" if batch else str(src)
        try:
            results.append(answer(parse_json(line, where)))
        except ValueError as e:
            raise RequestError(str(e) if str(e).startswith(where) else f"{where}: {e}") from None
    atomic_write(dst, "\n".join(json.dumps(r) for r in results) + "\n" if batch else json.dumps(results[0]))
    return results


def run_file(inbetweener: Inbetweener, src: str | Path, dst: str | Path, bvh: str | Path | None = None) -> int:
    """Answer a request file (answer_file); ``bvh`` also writes the motion as BVH. Returns the count."""
    from betweener.formats.motion import save_motion

    results = answer_file(src, dst, inbetweener, single=bvh is not None)
    if bvh is not None:
        save_motion(Motion.from_json_dict(results[0], inbetweener.skeleton), bvh)
    return len(results)


def request_from_motion(motion: Motion, start: int, frames: int, positions=(), rotations=(), contacts=()) -> dict:
    """A ``betweener.request/1`` that asks for ``frames`` frames of ``motion`` from ``start``:
    its first and last frame as keyframes plus constraints taken from the motion itself.

    ``positions`` / ``rotations`` / ``contacts`` list (frame, joint name) pairs,
    frames counted from ``start``.
    """
    sk = motion.skeleton
    grot, gpos = motion.global_transforms()

    def keyframe(f: int) -> dict:
        return {"frame": f, "root_position": motion.root_positions[start + f].tolist(),
                "rotations": {n: motion.local_rotations[start + f, j].tolist() for j, n in enumerate(sk.joints)}}

    constraints = [{"frame": f, "joint": n, "position": gpos[start + f, sk.index(n)].tolist()} for f, n in positions]
    constraints += [{"frame": f, "joint": n, "rotation": grot[start + f, sk.index(n)].tolist()} for f, n in rotations]
    if motion.contacts is not None:
        constraints += [{"frame": f, "joint": n, "contact": bool(motion.contacts[start + f, sk.feet.index(sk.index(n))])}
                        for f, n in contacts]
    return {"format": "betweener.request/1", "frames": frames, "keyframes": [keyframe(0), keyframe(frames - 1)],
            "constraints": constraints}
