"""Evaluation on fixed windows (contracts.md protocol): ``betweener eval``.

Every method sees the same windows and the same constraints per protocol:
windows drawn with a fixed seed from a split (lengths uniform in 10-30, one
length per batch), constraints from constraints.PROTOCOLS with a fixed seed
per protocol (the protocol's place in ``PROTOCOL_SEEDS``, so a protocol
draws the same constraints whichever others run beside it). Methods:

- ``interpolation``: per-joint interpolation of the known values (lerp
  positions, slerp orientations), the paper's initial guess;
- ``slerp-fk``: the keyframes' local rotations slerped and the root lerped,
  through forward kinematics (a valid skeleton; constraints ignored);
- the model(s) as ``betweener inbetween`` returns their motion (keyframe
  contacts from the pose, planted feet held, footlock.py): batched for
  windows of up to 30 frames, which matches the rig's answer to 2 um, and
  window by window through an :class:`~betweener.inference.Inbetweener` for
  longer ones (coarse to fine, longshot.py); beside each SKEL-Betweener
  "<model> (network)", the network's own output (short windows only);
- with ``exact`` each model after the exact post-pass, on the protocols of
  Table 1 (``EXACT_PROTOCOLS``) and in the stability error: the post-pass
  runs window by window in numpy, and on the denser sweeps of Table 2 it
  would take most of an evaluation's time.

With ``long_windows``, the same methods are measured again on longer windows
(``LONG_BUCKETS``: 31-60, 61-120 and 121-240 frames, otherwise contracts.md's
windows), in-distribution and keyframes only, in ``report["long"]``.

Metrics are pooled over all evaluated entries (metrics.py). The report also
holds, for the in-distribution protocol, motion L2P per joint and per
window length.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import torch
from tqdm import tqdm

from betweener.core.contacts import pose_contacts
from betweener.core.exact import SPREAD, kept_reach, meet_constraints
from betweener.core.footlock import lock_feet, without_pinned
from betweener.core.kinematics import forward_kinematics
from betweener.core.response import smooth_response
from betweener.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from betweener.data.cache import MotionCache, WindowSampler
from betweener.data.windows import MAX_FRAMES
from betweener.evaluation.editing import editing_tables, evaluate_editing
from betweener.evaluation.metrics import MetricTotals, foot_skating, mean_jerk, position_errors
from betweener.evaluation.protocols import protocol, sample_eval_constraints
from betweener.models.features import initial_guess, interpolate_positions, interpolate_rotations
from betweener.models.masks import Masks
from betweener.models.skel_betweener import Inputs, SkelBetweener
from betweener.rig.request import RequestArrays

PROTOCOL_SEEDS = ("in-distribution", "ratio-0", "ood", "ratio-10", "ratio-15", "ratio-20")
LONG_BUCKETS = ((31, 60), (61, 120), (121, 240))
LONG_PROTOCOLS = ("in-distribution", "ratio-0")
DEFAULT_PROTOCOLS = PROTOCOL_SEEDS
EXACT_PROTOCOLS = ("in-distribution", "ood")
BASELINES = ("interpolation", "slerp-fk")


def fixed_windows(cache: MotionCache, windows: int, seed: int, batch: int = 50, min_frames: int = 10,
                  max_frames: int = 30) -> list:
    """ceil(windows / batch) batches of canonical windows, the same for a given seed."""
    sampler = WindowSampler(cache, batch_size=batch, seed=seed, min_frames=min_frames, max_frames=max_frames)
    return [sampler.sample() for _ in range(math.ceil(windows / batch))]


def window_request(w, b: int, masks: Masks, target_pos: torch.Tensor, target_rot: torch.Tensor,
                   exact: bool = False) -> RequestArrays:
    """Window ``b`` of a batch, with its constraints, as the validated request the rig would get."""
    t, j = w.shape[1], w.shape[2]
    sel = slice(b, b + 1)
    return RequestArrays(
        frames=t, keyframe_frames=[0, t - 1], keyframe_rotations=w.local_rotations[b, [0, -1]].double(),
        keyframe_roots=w.root_positions[b, [0, -1]].double(),
        masks=Masks(masks.keyframes[sel], masks.position[sel], masks.rotation[sel], masks.contact[sel]),
        positions=target_pos[sel].double(), rotations=target_rot[sel].double(),
        contacts=torch.zeros(1, t, j, dtype=torch.float64), given_contacts=torch.zeros(1, t, j, dtype=torch.bool),
        radius=torch.full((1, t, j, 3), math.inf, dtype=torch.float64),
        falloff=torch.zeros((1, t, j, 3), dtype=torch.int8), exact=exact, base_motion=None)


def product_motion(inbetweener, w, masks: Masks, target_pos: torch.Tensor, target_rot: torch.Tensor,
                   exact: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """The rig's motion for every window of a batch, as ``betweener inbetween`` returns it:
    global positions (B, T, J, 3) and orientations (B, T, J, 3, 3)."""
    sk = inbetweener.skeleton
    local, root = [], []
    for b in range(w.shape[0]):
        m = inbetweener.run(window_request(w, b, masks, target_pos, target_rot, exact))
        local.append(torch.from_numpy(m.local_rotations))
        root.append(torch.from_numpy(m.root_positions))
    rot, pos = forward_kinematics(quaternion_to_matrix(torch.stack(local)), torch.stack(root),
                                  w.offsets[:, None].double(), sk.parents)
    return pos, rot


def with_exact_constraints(out, w, masks: Masks, target_pos: torch.Tensor, target_rot: torch.Tensor,
                           parents, apart: bool = True, reach=None) -> tuple[torch.Tensor, torch.Tensor]:
    """A model's Outputs after the exact post-pass (feet planted where the model says they are,
    as the rig does; big corrections spread up to exact.SPREAD times wider, ``apart`` as with
    options.exact, exact.meet_constraints), window by window: global positions (B, T, J, 3) and
    orientations (B, T, J, 3, 3). With ``reach`` (the Inbetweener whose returned motion this is,
    where the targets are the network's reach), the planted feet keep their pins
    (footlock.without_pinned) and the pass is that rig's (Inbetweener.reach_options)."""
    local_rotations, root_positions = out.local_rotations, out.root_positions
    planted = torch.where(masks.contact, w.contacts > 0.5, out.contacts > 0.5)
    sparse = masks.constrained()
    options = {}
    if reach is not None:
        sparse = replace(sparse, position=without_pinned(sparse.position, planted, reach.skeleton.feet, parents))
        options = reach.reach_options
    local_q = matrix_to_quaternion(local_rotations.double())
    rots, roots = [], []
    for b in range(local_q.shape[0]):
        keys = masks.keyframes[b].nonzero()[:, 0].tolist()
        q, r = meet_constraints(local_q[b], root_positions[b].double(), w.offsets[b].double(), parents,
                                target_pos[b].double(), sparse.position[b], target_rot[b].double(),
                                sparse.rotation[b], keyframes=keys, planted=planted[b], spread=SPREAD,
                                apart=apart, **options)
        rots.append(q)
        roots.append(r)
    rot, pos = forward_kinematics(quaternion_to_matrix(torch.stack(rots)), torch.stack(roots),
                                  w.offsets[:, None].double(), parents)
    return pos, rot


def slerp_fk(w, masks: Masks, parents) -> tuple[torch.Tensor, torch.Tensor]:
    """The keyframes' local rotations slerped and root positions lerped, through FK:
    global positions (B, T, J, 3) and orientations (B, T, J, 3, 3)."""
    key = masks.keyframes[..., None].expand(w.local_rotations.shape[:3])               # (B, T, J)
    local = quaternion_to_matrix(interpolate_rotations(w.local_rotations, key))
    root = interpolate_positions(w.root_positions[:, :, None], key[..., :1])[:, :, 0]  # (B, T, 3)
    rot, pos = forward_kinematics(local, root, w.offsets[:, None], parents)
    return pos, rot


@torch.no_grad()
def evaluate(models: dict[str, SkelBetweener], cache: MotionCache, windows: int = 1000, seed: int = 0,
             protocols=DEFAULT_PROTOCOLS, progress: bool = True, exact: bool = False, long_windows: int = 0) -> dict:
    """{"results": {protocol: {method: {metric: value}}}, "per_joint", "by_length", ...} on fixed windows.

    With ``exact``, each model also has a row "<model> + exact" on EXACT_PROTOCOLS: its
    motion after the exact post-pass (exact.py), on the same windows. Editing models
    (SKEL-Betweener*) are measured apart, in ``report["editing"]`` (editing.evaluate_editing),
    against the first inbetweening model, which also makes their base motions.
    """
    from betweener.rig.inference import Inbetweener

    batches = fixed_windows(cache, windows, seed)
    sk = cache.skeleton
    editing_models = {n: m for n, m in models.items() if getattr(m.cfg, "editing", False)}
    models = {n: m for n, m in models.items() if n not in editing_models}
    if editing_models and not models:
        raise ValueError("an editing model is measured against an inbetweening model: pass one too")
    inbetweeners = {n: Inbetweener(m, sk) for n, m in models.items() if isinstance(m, SkelBetweener)}
    results, per_joint, by_length = {}, {}, {}
    truth = _truth(batches, sk)
    for name in protocols:
        proto = protocol(name)
        with_exact = exact and name in EXACT_PROTOCOLS
        methods = [*BASELINES]
        for m in models:
            methods += [m, f"{m} (network)"] if m in inbetweeners else [m]
            methods += [f"{m} + exact"] if with_exact else []
        g = torch.Generator().manual_seed(seed * 100 + PROTOCOL_SEEDS.index(name))
        totals = {m: MetricTotals() for m in methods}
        joint_sums = {m: torch.zeros(sk.num_joints, dtype=torch.float64) for m in methods}
        joint_counts = torch.zeros(sk.num_joints, dtype=torch.float64)
        lengths: dict[int, dict[str, list[float]]] = {}
        for w in tqdm(batches, desc=f"eval {name}", disable=not progress):
            true_rot = quaternion_to_matrix(w.rotations)
            masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, proto, g)
            predictions = _predictions(models, inbetweeners, sk, w, masks, target_pos, target_rot, with_exact)
            unknown = (~masks.position).double()                                        # (B, T, J)
            joint_counts += unknown.sum(dim=(0, 1))
            frames = w.shape[1]
            for m_name, (pos, rot) in predictions.items():
                totals[m_name].add(pos, rot, w.positions, true_rot, masks, target_pos, target_rot,
                                   true_contacts=w.contacts, feet=sk.feet)
                err = position_errors(pos.double(), w.positions.double()) * unknown
                joint_sums[m_name] += err.sum(dim=(0, 1))
                s, c = lengths.setdefault(frames, {}).setdefault(m_name, [0.0, 0.0])
                lengths[frames][m_name] = [s + float(err.sum()), c + float(unknown.sum())]
        results[name] = {m: t.result() for m, t in totals.items()}
        if name == "in-distribution":
            per_joint = {m: dict(zip(sk.joints, (joint_sums[m] / joint_counts.clamp(min=1)).tolist())) for m in methods}
            by_length = {m: {str(f): lengths[f][m][0] / max(1.0, lengths[f][m][1]) for f in sorted(lengths)}
                         for m in methods}
    report = {"windows": len(batches) * batches[0].shape[0], "seed": seed, "split": cache.split,
              "results": results, "per_joint": per_joint, "by_length": by_length,
              "truth": {k: total / max(1, count) for k, (total, count) in truth.items()}}
    if models:
        report["stability"] = stability_errors(models, batches, sk, seed, exact)
    if editing_models:
        report["editing"] = evaluate_editing(editing_models, next(iter(models.values())), batches, sk, seed)
    if long_windows:
        report["long"] = evaluate_long(models, inbetweeners, cache, long_windows, seed, progress, exact)
    return report


def _truth(batches: list, sk) -> dict[str, list[float]]:
    """[sum, count] of the truth's own foot skating and jerk over the batches (those rows' references)."""
    truth = {"foot_skating": [0.0, 0], "jerk": [0.0, 0]}
    for w in batches:
        for key, (total, count) in (("foot_skating", foot_skating(w.positions, w.contacts, sk.feet)),
                                    ("jerk", mean_jerk(w.positions))):
            truth[key] = [truth[key][0] + total, truth[key][1] + count]
    return truth


def _predictions(models: dict, inbetweeners: dict, sk, w, masks: Masks, target_pos, target_rot, with_exact: bool) -> dict:
    """{method: (global positions (B, T, J, 3), orientations (B, T, J, 3, 3))} on one batch."""
    target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
    pos0, rot0, _ = initial_guess(target_pos, target_q, w.contacts, masks, sk.feet)
    parents = sk.parents
    predictions = {"interpolation": (pos0, quaternion_to_matrix(rot0)), "slerp-fk": slerp_fk(w, masks, parents)}
    inputs = Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
    for m_name, model in models.items():
        inbetweener = inbetweeners.get(m_name)
        if inbetweener is not None and w.shape[1] > MAX_FRAMES:  # coarse to fine: window by window
            predictions[m_name] = product_motion(inbetweener, w, masks, target_pos, target_rot)
            if with_exact:
                predictions[f"{m_name} + exact"] = product_motion(inbetweener, w, masks, target_pos, target_rot,
                                                                  exact=True)
        elif inbetweener is not None:
            out = model(inputs)
            predictions[f"{m_name} (network)"] = (out.fk_positions, out.fk_rotations)
            # what inbetween returns, batched: keyframe contacts from the pose alone, then planted feet held
            key_contacts = pose_contacts(w.positions, inbetweener.skeleton)
            given = torch.where(masks.keyframes[..., None], key_contacts, w.contacts)
            out = model(replace(inputs, contacts=given))

            def held(local, root):  # planted feet held, as the rig does
                return lock_feet(local, root, w.offsets.double(), parents, sk.feet, out.contacts.double(), masks,
                                 target_pos.double())
            locked, lowered = held(out.local_rotations.double(), out.root_positions.double())
            rot, pos = forward_kinematics(locked, lowered, w.offsets[:, None].double(), parents)
            predictions[m_name] = (pos, rot)
            smooth_out = replace(out, local_rotations=locked, root_positions=lowered)
            sparse = masks.constrained()
            if (sparse.position | sparse.rotation).any():
                # before the post-pass, the response to the constraints smoothed (response.py); without
                # options.exact the post-pass keeps the network's reach (inference.Inbetweener.run)
                base = model(replace(inputs, contacts=given, masks=masks.keyframes_only()))
                smoothed = smooth_response(base.local_rotations.double(), out.local_rotations.double(),
                                           base.root_positions.double(), out.root_positions.double(), masks.keyframes)
                locked, lowered = held(*smoothed)
                smooth_out = replace(out, local_rotations=locked, root_positions=lowered)
                reached_pos = torch.where(sparse.position[..., None], kept_reach(pos.to(target_pos), target_pos),
                                          target_pos)
                reached_rot = torch.where(sparse.rotation[..., None, None], rot.to(target_rot), target_rot)
                predictions[m_name] = with_exact_constraints(smooth_out, w, masks, reached_pos, reached_rot, parents,
                                                             apart=False, reach=inbetweener)
            if with_exact:
                predictions[f"{m_name} + exact"] = with_exact_constraints(smooth_out, w, masks, target_pos, target_rot,
                                                                          parents)
        else:
            out = model(inputs)
            predictions[m_name] = (out.fk_positions, out.fk_rotations)
            if with_exact:
                predictions[f"{m_name} + exact"] = with_exact_constraints(out, w, masks, target_pos, target_rot,
                                                                          parents)
    return predictions


@torch.no_grad()
def evaluate_long(models: dict, inbetweeners: dict, cache: MotionCache, windows: int, seed: int,
                  progress: bool = True, exact: bool = False) -> dict:
    """{"a-b": {"windows", "truth", "results": {protocol: {method: metrics}}}} on LONG_BUCKETS; with
    ``exact``, each model also after the exact post-pass on the in-distribution protocol."""
    sk = cache.skeleton
    out = {}
    for lo, hi in LONG_BUCKETS:
        batches = fixed_windows(cache, windows, seed + hi, batch=10, min_frames=lo, max_frames=hi)
        truth = _truth(batches, sk)
        results, by_length = {}, {}
        for name in LONG_PROTOCOLS:
            g = torch.Generator().manual_seed(seed * 100 + hi + PROTOCOL_SEEDS.index(name))
            totals: dict[str, MetricTotals] = {}
            for w in tqdm(batches, desc=f"eval {lo}-{hi} frames, {name}", disable=not progress):
                true_rot = quaternion_to_matrix(w.rotations)
                masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, protocol(name), g)
                predictions = _predictions(models, inbetweeners, sk, w, masks, target_pos, target_rot,
                                           exact and name in EXACT_PROTOCOLS)
                for m_name, (pos, rot) in predictions.items():
                    totals.setdefault(m_name, MetricTotals()).add(pos, rot, w.positions, true_rot, masks, target_pos,
                                                                  target_rot, true_contacts=w.contacts, feet=sk.feet)
                    if name == "in-distribution":
                        unknown = (~masks.position).double()
                        err = position_errors(pos.double(), w.positions.double()) * unknown
                        s, c = by_length.setdefault(m_name, {}).setdefault(str(w.shape[1]), [0.0, 0.0])
                        by_length[m_name][str(w.shape[1])] = [s + float(err.sum()), c + float(unknown.sum())]
            results[name] = {m: t.result() for m, t in totals.items()}
        out[f"{lo}-{hi}"] = {"windows": sum(w.shape[0] for w in batches),
                             "truth": {k: total / max(1, count) for k, (total, count) in truth.items()},
                             "results": results,
                             "by_length": {m: {f: v[0] / max(1.0, v[1]) for f, v in sorted(d.items(), key=lambda kv:
                                                                                          int(kv[0]))}
                                           for m, d in by_length.items()}}
    return out


@torch.no_grad()
def stability_errors(models: dict, batches: list, sk, seed: int, exact: bool = False) -> dict[str, float]:
    """The *stability error* (m) of each model: the mean displacement of every joint over the
    whole window when one position constraint is added where the model already puts that joint.

    Windows carry the in-distribution protocol's constraints; each gets one more, on a random
    interior (frame, joint) without a position constraint. An ideal rig moves nothing (0 m).
    """
    g = torch.Generator().manual_seed(seed * 100 + 50)
    sums = {n: 0.0 for m in models for n in ([m, f"{m} + exact"] if exact else [m])}
    count = 0
    for w in batches:
        b, t, j = w.shape
        true_rot = quaternion_to_matrix(w.rotations)
        masks, target_pos, target_rot = sample_eval_constraints(w.positions, true_rot, protocol("in-distribution"), g)
        target_q = torch.where(masks.rotation[..., None], matrix_to_quaternion(target_rot), w.rotations)
        free = ~masks.position
        free[:, [0, -1]] = False
        pick = torch.multinomial(free.view(b, t * j).double(), 1, generator=g)[:, 0]    # (B,) a free entry each
        frame, joint = pick // j, pick % j
        rows = torch.arange(b)
        added = masks.position.clone()
        added[rows, frame, joint] = True
        masks2 = Masks(masks.keyframes, added, masks.rotation, masks.contact)
        for m_name, model in models.items():
            inputs = Inputs(target_pos, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets, masks)
            out = model(inputs)
            runs = [(m_name, out.fk_positions, lambda o, mk, tp: o.fk_positions)]
            if exact:
                first = with_exact_constraints(out, w, masks, target_pos, target_rot, sk.parents)[0]
                runs.append((f"{m_name} + exact", first, lambda o, mk, tp: with_exact_constraints(
                    o, w, mk, tp, target_rot, sk.parents)[0]))
            for name, before, final in runs:
                pos2 = target_pos.clone()
                pos2[rows, frame, joint] = before[rows, frame, joint].to(pos2.dtype)   # where it already is
                out2 = model(Inputs(pos2, target_q, w.contacts, w.local_rotations, w.root_positions, w.offsets,
                                    masks2))
                moved = (final(out2, masks2, pos2).double() - before.double()).norm(dim=-1)   # (B, T, J)
                sums[name] += float(moved.mean(dim=(1, 2)).sum())
        count += b
    return {n: v / count for n, v in sums.items()}


ROWS = {"l2p": "Motion L2P", "geor": "Motion GeoR", "constraint_l2p": "Constraint L2P",
        "constraint_geor": "Constraint GeoR", "foot_skating": "Foot skating (cm/frame)", "npss": "NPSS",
        "jerk": "Mean jerk (cm/frame^3)"}


def markdown_table(report: dict) -> str:
    """Table 1 (protocol x metric rows, method columns), Table 2 (the model over constraint
    ratios), then motion L2P per window length and per joint."""
    res = report["results"]
    methods = list(dict.fromkeys(m for by_method in res.values() for m in by_method))  # "+ exact" on some only
    lines = [f"Split `{report['split']}`, {report['windows']} windows, seed {report['seed']}; "
             "L2P in meters, GeoR in radians, foot skating in cm/frame.", "",
             "**Table 1.** In-distribution: 5% constraints; OOD: 1%, moved (contracts.md).", "",
             "| protocol | metric | " + " | ".join(methods) + " |",
             "| --- | --- | " + " | ".join("---" for _ in methods) + " |"]
    for proto in [p for p in ("in-distribution", "ood", "ratio-0") if p in res]:
        for key, label in ROWS.items():
            vals = [res[proto].get(m, {}).get(key, math.nan) for m in methods]
            if all(math.isnan(v) for v in vals):
                continue
            lines.append(f"| {proto} | {label} | " + " | ".join("" if math.isnan(v) else f"{v:.4f}" for v in vals)
                         + " |")
    if report.get("truth"):
        lines += ["", f"The test motion itself: foot skating {report['truth']['foot_skating']:.4f} cm/frame, "
                  f"mean jerk {report['truth']['jerk']:.4f} cm/frame^3 (the references for those rows)."]
    sweep = [p for p in ("ratio-0", "ratio-10", "ratio-15", "ratio-20") if p in res]
    if sweep:
        lines += ["", "**Table 2.** Motion L2P / GeoR against the constraint ratio.", "",
                  "| method | " + " | ".join(p.replace("ratio-", "") + "%" for p in sweep) + " |",
                  "| --- | " + " | ".join("---" for _ in sweep) + " |"]
        for m in [m for m in methods if all(m in res[p] for p in sweep)]:
            lines.append(f"| {m} | " + " | ".join(f"{res[p][m]['l2p']:.4f} / {res[p][m]['geor']:.4f}"
                                                  for p in sweep) + " |")
    if report.get("stability"):
        lines += ["", "**Stability error**: mean joint displacement over the window when one position "
                  "constraint is added where the joint already is (m; 0 is ideal).", "",
                  "| method | stability error |", "| --- | --- |"]
        lines += [f"| {m} | {v:.4f} |" for m, v in report["stability"].items()]
    if report.get("editing"):
        lines += editing_tables(report["editing"])
    if report.get("long"):
        lines += long_tables(report["long"])
    if report.get("by_length"):
        lengths = list(next(iter(report["by_length"].values())))
        lines += ["", "**Motion L2P by window length** (in-distribution).", "",
                  "| frames | " + " | ".join(methods) + " |", "| --- | " + " | ".join("---" for _ in methods) + " |"]
        for f in lengths:
            lines.append(f"| {f} | " + " | ".join(f"{report['by_length'][m][f]:.4f}" for m in methods) + " |")
    if report.get("per_joint"):
        joints = list(next(iter(report["per_joint"].values())))
        lines += ["", "**Motion L2P per joint** (in-distribution).", "",
                  "| joint | " + " | ".join(methods) + " |", "| --- | " + " | ".join("---" for _ in methods) + " |"]
        for j in joints:
            lines.append(f"| {j} | " + " | ".join(f"{report['per_joint'][m][j]:.4f}" for m in methods) + " |")
    return "\n".join(lines) + "\n"


LONG_ROWS = {"l2p": "Motion L2P", "constraint_l2p": "Constraint L2P", "npss": "NPSS", "jerk": "Mean jerk",
             "foot_skating": "Foot skating"}


def long_tables(long: dict) -> list[str]:
    """Markdown lines: per long bucket, every method's motion on both protocols, jerk and foot
    skating also as ratios to the truth's own, L2P also as a ratio to interpolation's."""
    lines = ["", "**Long windows** (two keyframes seconds apart; in-distribution 5% constraints and "
             "keyframes only; jerk and foot skating as x the test motion's own, L2P as x interpolation's).", ""]
    for bucket, b in long.items():
        methods = list(next(iter(b["results"].values())))
        lines += [f"*{bucket} frames* ({b['windows']} windows; the test motion's own jerk "
                  f"{b['truth']['jerk']:.3f} cm/frame^3, foot skating {b['truth']['foot_skating']:.3f} cm/frame).", "",
                  "| protocol | metric | " + " | ".join(methods) + " |",
                  "| --- | --- | " + " | ".join("---" for _ in methods) + " |"]
        for proto, res in b["results"].items():
            interp = res["interpolation"]["l2p"]
            for key, label in LONG_ROWS.items():
                cells = []
                for m in methods:
                    v = res.get(m, {}).get(key, math.nan)
                    if math.isnan(v):
                        cells.append("")
                    elif key == "l2p":
                        cells.append(f"{v:.4f} ({v / interp:.2f}x)")
                    elif key in ("jerk", "foot_skating"):
                        cells.append(f"{v:.3f} ({v / b['truth'][key]:.2f}x)")
                    else:
                        cells.append(f"{v:.4f}")
                if any(cells):
                    lines.append(f"| {proto} | {label} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def write_report(report: dict, out: str | Path) -> None:
    out = Path(out)
    out.write_text(json.dumps(report, indent=1))
    out.with_suffix(".md").write_text(markdown_table(report))


TABLES_BEGIN, TABLES_END = "<!-- eval tables: begin -->", "<!-- eval tables: end -->"


def splice_tables(report: dict, document: str | Path) -> None:
    """Put the report's tables into a Markdown document between the TABLES_BEGIN and
    TABLES_END marker lines (docs/results.md), keeping the rest of it as written."""
    document = Path(document)
    text = document.read_text()
    if TABLES_BEGIN not in text or TABLES_END not in text:
        raise ValueError(f"{document}: needs the lines {TABLES_BEGIN} and {TABLES_END} around the tables")
    head, rest = text.split(TABLES_BEGIN, 1)
    _, tail = rest.split(TABLES_END, 1)
    document.write_text(f"{head}{TABLES_BEGIN}\n{markdown_table(report)}{TABLES_END}{tail}")
