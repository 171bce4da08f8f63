"""The ``betweener`` command."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

DESCRIPTION = """\
Betweener: a neural motion rig. Give it two poses and it generates the motion
between them; add joint-level constraints to shape it.

Motion files are BVH (usually centimeters), NPZ or JSON (betweener.motion/1);
the world is Y up, in meters, quaternions (w, x, y, z). See docs/ for the
conventions and formats.
"""

EXAMPLES = """\
examples:
  betweener convert take.bvh take.npz          BVH -> arrays (global/local, meters)
  betweener convert take.npz take.bvh          and back
  betweener convert take.bvh take.json         BVH -> betweener.motion/1
  betweener prepare bandai-namco-2 --source ../shared/data/bandai-namco-2/data.tar.xz --out data/bn2
  betweener prepare lafan1 --source path/to/lafan1 --out data/lafan1
  betweener prepare bvh --source my_takes/ --out data/mine
"""


BANDAI_NAMCO_2_TAKES = 2902


def _unit(value: str) -> str | float:
    try:
        return float(value)
    except ValueError:
        return value


def cmd_convert(args: argparse.Namespace) -> int:
    from betweener.formats.bvh import read_bvh
    from betweener.formats.motion import Motion, load_motion, save_motion

    src, dst = Path(args.input), Path(args.output)
    if src.suffix.lower() == ".bvh":
        motion = Motion.from_bvh(read_bvh(src, unit=_unit(args.unit)), source=str(src))
    else:
        motion = load_motion(src)
    if dst.suffix.lower() in (".npz", ".json"):
        motion = motion.with_contacts()
    save_motion(motion, dst, unit=_unit(args.out_unit or args.unit), order=args.order)
    print(f"{src} -> {dst}: {motion.num_frames} frames, {motion.skeleton.num_joints} joints, {motion.fps:g} fps")
    return 0


def cmd_prepare(args: argparse.Namespace) -> int:
    from betweener.core.contacts import ContactThresholds
    from betweener.data.prepare import iter_folder_bvh, iter_tar_bvh, prepare, split_by_take_number, split_lafan1

    source = Path(args.source)
    if not source.exists():
        print(f"error: --source {source} does not exist", file=sys.stderr)
        return 2
    thresholds = ContactThresholds(speed=args.contact_speed, height=args.contact_height)
    if source.is_dir():
        names = [str(p.relative_to(source)) for p in sorted(source.rglob("*")) if p.suffix.lower() == ".bvh"]
        items, total = iter_folder_bvh(source), len(names)
    else:  # an archive is streamed, so its size is known only for the dataset we ship instructions for
        names, items = None, iter_tar_bvh(source)
        total = BANDAI_NAMCO_2_TAKES if args.dataset == "bandai-namco-2" else None
    if args.dataset == "lafan1":
        if names is None:
            print("error: lafan1 --source must be the folder of its BVH files", file=sys.stderr)
            return 2
        table = split_lafan1(names)
        split_of = table.__getitem__
    else:
        split_of = split_by_take_number
    start = time.perf_counter()
    index = prepare(items, args.out, split_of, args.dataset, total=total, unit=_unit(args.unit),
                    thresholds=thresholds, workers=args.workers, progress=not args.quiet)
    seconds = time.perf_counter() - start
    for split, info in index["splits"].items():
        print(f"{split:>10}: {info['takes']:5d} takes, {info['frames']:7d} frames")
    print(f"wrote {args.out} in {seconds:.1f} s")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import json

    from betweener.models.registry import load_checkpoint
    from betweener.models.skel_betweener import PRESETS
    from betweener.training.train import TrainConfig, train

    if args.config is None and args.resume:
        cfg = TrainConfig.from_dict(load_checkpoint(args.resume)["train_config"], checkpoint=True)
    elif args.config in (None, "cpu"):
        cfg = TrainConfig()
    elif args.config == "paper":
        # the paper's constraint sampling and plain weights
        cfg = TrainConfig(model=PRESETS["paper"], out="runs/paper", keyframes_only=0.0, ema=0.0)
    elif args.config in ("edit", "edit-random"):
        # SKEL-Betweener* (training/editing.py), fine-tuned from the released inbetweening model, whose
        # motions from a disjoint constraint set are the base motions ("edit-random": the ablation)
        random = args.config == "edit-random"
        cfg = TrainConfig(base="random" if random else "model", init="models/skel-betweener-bn2.pt",
                          out=f"runs/{args.config}", lr=3e-4, warmup_steps=100, steps=1500)
    elif args.config == "twostage":
        # its own losses ask for the truth everywhere, so constraints moved off the motion would
        # only teach it to ignore them: it trains on constraints from the motion, as in the paper
        cfg = TrainConfig.from_dict({"arch": "twostage", "out": "runs/twostage", "ood_fraction": 0.0})
    else:
        cfg = TrainConfig.from_dict(json.loads(Path(args.config).read_text()))
    for name in ("data", "out", "steps", "batch_size", "eval_every", "threads"):
        if getattr(args, name) is not None:
            setattr(cfg, name, getattr(args, name))
    release = args.release
    if release is None and args.resume and Path(args.resume).resolve().parent.name == "models":
        release = args.resume  # continuing the released model: improvements replace it
    last = train(cfg, resume=args.resume, release=release, max_steps=args.max_steps,
                 max_minutes=args.max_minutes, progress=not args.quiet, keep_steps=args.keep_steps)
    if last:
        print(f"step {last['step']}: validation L2P {last['val_l2p']:.4f} m = {last['val_l2p_ratio']:.3f} x "
              f"interpolation ({last['windows_seen']} windows seen)")
    return 0


def cmd_inbetween(args: argparse.Namespace) -> int:
    from betweener.rig.inference import Inbetweener, run_file

    if args.character:
        return cmd_inbetween_character(args)
    inbetweener = Inbetweener.load(args.checkpoint, args.backend, args.threads, editing_model=args.editing_model)
    n = run_file(inbetweener, args.request, args.output, args.bvh)
    print(f"{args.request} -> {args.output}: {n} motion{'s' if n != 1 else ''}"
          + (f", {args.bvh}" if args.bvh else ""))
    return 0


def _read_character(args: argparse.Namespace):
    """The character named on the command line, in its --unit, --up and --rest."""
    from betweener.formats.character import read_character

    return read_character(args.character, unit=_unit(args.unit) if args.unit else None, up=args.up, rest=args.rest)


def _on_character(args: argparse.Namespace, inbetweener):
    """The model, answering on the --character of the command line (with its --map) if one is named."""
    if not args.character:
        return inbetweener
    from betweener.formats.character import read_mapping
    from betweener.rig.character import CharacterInbetweener

    character = _read_character(args)
    mapping = read_mapping(args.map, character, inbetweener.skeleton.joints) if args.map else None
    return CharacterInbetweener(inbetweener, character, mapping)


def cmd_inbetween_character(args: argparse.Namespace) -> int:
    from betweener.rig.character import run_character_file
    from betweener.rig.inference import Inbetweener

    inbetweener = Inbetweener.load(args.checkpoint, args.backend, args.threads, editing_model=args.editing_model)
    n = run_character_file(_on_character(args, inbetweener), args.request, args.output, args.bvh)
    print(f"{args.request} -> {args.output}: {n} motion{'s' if n != 1 else ''} on {args.character}"
          + (f", {args.bvh}" if args.bvh else ""))
    return 0


def cmd_character_map(args: argparse.Namespace) -> int:
    from betweener.formats.character import write_mapping
    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model
    from betweener.rig.character import find_mapping, neutral_rotations, retarget_for

    character = _read_character(args)
    _, skeleton, state = load_model(Path(args.checkpoint) if args.checkpoint else DEFAULT_CHECKPOINT)
    neutral = neutral_rotations(state.get("neutral_pose"), skeleton)
    mapping = find_mapping(character, skeleton, neutral, allow_missing=args.allow_missing)
    scale = retarget_for(character, skeleton, neutral, mapping).scale
    print(f"{args.character}: {character.skeleton.num_joints} bones, {character.up.upper()} up, "
          f"{character.unit:g} m per unit; hip height {scale:.3f} x the model's")
    width = max(len(m) for m in mapping)
    for model_joint, bone in mapping.items():
        print(f"  {model_joint:<{width}}  <- {bone if bone is not None else '(none: the character has no such bone)'}")
    unmapped = len(character.skeleton.joints) - sum(b is not None for b in mapping.values())
    print(f"  {unmapped} other bones follow their parent (they keep their rest local rotation)")
    if args.output:
        write_mapping(args.output, mapping, skeleton.joints, args.character)
        print(f"wrote {args.output}: edit it to change the mapping (null: the character has no such bone)")
    return 0


def cmd_export_onnx(args: argparse.Namespace) -> int:
    import torch

    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model
    from betweener.rig.runtime import (
        CHECK_FRAMES,
        TOLERANCE,
        OnnxBetweener,
        export_metadata,
        export_onnx,
        max_differences,
        onnx_path,
    )

    checkpoint = Path(args.checkpoint or DEFAULT_CHECKPOINT)
    model, skeleton, _ = load_model(checkpoint)
    out = Path(args.output) if args.output else onnx_path(checkpoint)
    start = time.perf_counter()
    export_onnx(model, out, export_metadata(checkpoint))
    print(f"{checkpoint} -> {out} in {time.perf_counter() - start:.1f} s")
    diff = max_differences(model, OnnxBetweener(out), offsets=torch.as_tensor(skeleton.offsets))
    worst = max(diff["fk_positions"], diff["local_rotations"])
    print(f"max |ONNX - torch| on random windows of {', '.join(map(str, CHECK_FRAMES))} frames: "
          f"FK positions {diff['fk_positions']:.1e} m, local rotations {diff['local_rotations']:.1e}")
    if worst > TOLERANCE:
        print(f"error: the export differs from the torch model by more than {TOLERANCE:g}", file=sys.stderr)
        return 1
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from betweener.rig.inference import Inbetweener
    from betweener.server.app import serve
    from betweener.server.guard import remote_warning, server_file

    if remote_warning(args.host):
        print(remote_warning(args.host), file=sys.stderr)
    model = _on_character(args, Inbetweener.load(args.checkpoint, editing_model=args.editing_model))

    def ready(url: str) -> None:
        print(f"betweener: serving on {url} (API docs at /docs; the token is also in {server_file(args.port)}), "
              f"projects in {args.projects}", flush=True)

    serve(model, args.projects, args.host, args.port, on_ready=ready, allow_hosts=args.allow_host)
    return 0


def cmd_edit(args: argparse.Namespace) -> int:
    import webbrowser

    from betweener.rig.inference import Inbetweener
    from betweener.server.app import EDITOR, serve
    from betweener.server.guard import remote_warning

    if not (EDITOR / "index.html").exists():
        print(f"error: the editor is not built ({EDITOR} is missing): run 'make run', or "
              "'npm ci && npm run build' in web/", file=sys.stderr)
        return 1
    if remote_warning(args.host):
        print(remote_warning(args.host), file=sys.stderr)
    model = _on_character(args, Inbetweener.load(args.checkpoint, editing_model=args.editing_model))

    def ready(url: str) -> None:  # the URL carries the token (?token=), which the page keeps for its tab
        print(f"betweener: the editor is at {url} (Ctrl+C stops it), projects in {args.projects}", flush=True)
        # without a display, webbrowser would start a text browser in this terminal
        graphical = sys.platform in ("darwin", "win32") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        if not args.no_browser and graphical:
            webbrowser.open(url)

    serve(model, args.projects, args.host, args.port, on_ready=ready, allow_hosts=args.allow_host)
    return 0


def cmd_edit_motion(args: argparse.Namespace) -> int:
    from betweener.formats.jsontext import parse_json
    from betweener.rig.inference import Inbetweener
    from betweener.rig.request import Constraint, RequestError, validated
    from betweener.rig.session import Rig

    data = parse_json(Path(args.constraints).read_bytes(), args.constraints)
    try:  # betweener.request/1's constraint objects: a list, or an object (a request) with one under "constraints"
        constraints = validated(list[Constraint], data.get("constraints") if isinstance(data, dict) else data,
                                "constraints")
    except RequestError as e:
        raise RequestError(f"{args.constraints}: {e}") from None
    rig = Rig.new(Inbetweener.load(args.checkpoint, threads=args.threads, editing_model=args.editing_model), 2)
    rig.exact = not args.no_exact
    name = rig.import_take(Path(args.input).read_text(), Path(args.input).stem[:64] or "take", unit=args.unit)
    rig.edit_take(name)
    # the take's poses are keyed every few frames; a position or rotation constraint there frees its frame
    rig.add_constraints(constraints, free_keyframes=True)
    rig.export_bvh(args.output, unit=args.out_unit or args.unit)
    print(f"{args.input} -> {args.output}: {rig.frames} frames, {len(constraints)} constraint"
          f"{'s' if len(constraints) != 1 else ''} met{' exactly' if rig.exact else ''}, the rest of the take kept")
    return 0


def cmd_blender_addon(args: argparse.Namespace) -> int:
    from betweener.blender import build_addon_zip

    out = build_addon_zip(args.output)
    print(f"{out}: install it in Blender 4.2+ with Edit > Preferences > Get Extensions > Install from Disk")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    import json

    from betweener.bench import run

    res = run(args.checkpoint, args.runs, progress=lambda m: print(m, file=sys.stderr))
    if args.json:
        print(json.dumps(res))
        return 0
    print(res["hardware"])
    print(f"{'':>24} {'median ms':>10} {'p95 ms':>8}")
    for name in ("regenerate", "eager"):
        for frames, f in res[name].items():
            label = f"{name} ({res['backend']})" if name == "regenerate" else "regenerate (eager torch)"
            print(f"{label + ', ' + frames:>24} {f['median_ms']:>10} {f['p95_ms']:>8}")
    f = res["websocket"]["30"]
    print(f"{'websocket round trip, 30':>24} {f['median_ms']:>10} {f['p95_ms']:>8}")
    f = res["exact_post_pass"]["30"]
    print(f"options.exact, 30 frames: adds {f['added_ms']} ms to the median ({f['without_ms']} ms without it)")
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    if args.protocol and "lafan1" in args.protocol:  # the standard LAFAN1 benchmark: lafan1.py
        from betweener.evaluation.lafan1 import run_cli

        return run_cli(args)
    from betweener.data.cache import MotionCache
    from betweener.evaluation.evaluate import DEFAULT_PROTOCOLS, evaluate, markdown_table, write_report
    from betweener.models.registry import DEFAULT_CHECKPOINT, load_model

    models = {}
    for path in args.checkpoint or [str(DEFAULT_CHECKPOINT)]:
        model, _, _ = load_model(path)
        models[Path(path).stem] = model
    cache = MotionCache(args.data, args.split)
    protocols = args.protocol or DEFAULT_PROTOCOLS
    report = evaluate(models, cache, args.windows, args.seed, protocols, progress=not args.quiet,
                      exact=args.exact, long_windows=args.long_windows)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        write_report(report, args.out)
    if args.results:
        from betweener.evaluation.evaluate import splice_tables

        splice_tables(report, args.results)
        print(f"updated the tables of {args.results}")
    if args.figures:
        from betweener.evaluation.figures import write_figures

        editing_models = {n: m for n, m in models.items() if getattr(m.cfg, "editing", False)}
        inbetweening_models = {n: m for n, m in models.items() if n not in editing_models}
        for path in write_figures(report, inbetweening_models, cache, args.figures, args.seed, exact=args.exact,
                                  editing_models=editing_models):
            print(f"wrote {path}")
    print(markdown_table(report))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    import json

    from betweener.rig.inference import Inbetweener

    info = Inbetweener.load(args.checkpoint).info()
    if args.json:
        print(json.dumps(info))
    else:
        print(f"{len(info['joints'])} joints at {info['fps']:g} fps; feet: {', '.join(info['feet'])}")
        print("joints: " + ", ".join(info["joints"]))
        print("config: " + ", ".join(f"{k}={v}" for k, v in info["config"].items()))
    return 0


def _add_convert(sub) -> None:
    p = sub.add_parser("convert", help="convert a motion between BVH, NPZ and betweener.motion/1 JSON",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Convert a motion file; the formats follow the file endings.

  .bvh   Biovision hierarchy; read in --unit, written in --out-unit (default: --unit).
  .npz   global_positions [T,J,3] (m), global_rotations [T,J,4], local_rotations [T,J,4],
         root_positions [T,3], parents, joints, offsets [J,3] (m), feet, contacts [T,F], fps.
  .json  betweener.motion/1 (contracts.md).

A static BVH root at the origin with identity rotation and one child (the
Bandai-Namco joint_Root) is dropped, so its child becomes the root. Position
channels of other joints are read as fixed bone offsets. Contacts are
detected from foot speed and height (docs/data.md).""")
    p.add_argument("input", help="input motion (.bvh, .npz or .json)")
    p.add_argument("output", help="output motion (.bvh, .npz or .json)")
    p.add_argument("--unit", default="cm", help="unit of BVH files: m, cm, mm, in or meters per unit (default: cm)")
    p.add_argument("--out-unit", default=None, help="unit of the BVH written (default: --unit)")
    p.add_argument("--order", default="ZXY", help="Euler channel order of the BVH written (default: ZXY)")
    p.set_defaults(func=cmd_convert)


def _add_prepare(sub) -> None:
    from betweener.core.contacts import ContactThresholds

    contact = ContactThresholds()
    p = sub.add_parser("prepare", help="prepare a motion dataset into a training cache",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Convert every take of a dataset, compute foot contacts, split it and write a
cache folder: index.json plus train.npz, validation.npz and test.npz.

  bandai-namco-2  the .tar.xz archive (read directly) or its unpacked folder;
                  split by take number: ..._NNN divisible by 10 -> test, ending in 5 -> validation.
  lafan1          the folder of LAFAN1 BVH files; subject5 -> test, every tenth other take -> validation.
  bvh             any folder of BVH files sharing one skeleton; split by take number as above.""")
    p.add_argument("dataset", choices=["bandai-namco-2", "lafan1", "bvh"])
    p.add_argument("--source", required=True, help="archive or folder of BVH files")
    p.add_argument("--out", required=True, help="cache folder to write")
    p.add_argument("--unit", default="cm", help="unit of the BVH files (default: cm)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--contact-speed", type=float, default=contact.speed,
                   help=f"contact: max foot speed, m/s (default {contact.speed})")
    p.add_argument("--contact-height", type=float, default=contact.height,
                   help=f"contact: max height above the joint's rest height, m (default {contact.height})")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_prepare)


def _add_train(sub) -> None:
    p = sub.add_parser("train", help="train SKEL-Betweener on a prepared cache (resumable)",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Train SKEL-Betweener. --config is a preset (cpu, paper, twostage: the
adapted TwoStage baseline of the evaluation, twostage.py; edit: the motion
editing model SKEL-Betweener*, fine-tuned from the released model, whose
motions are its base motions, training/editing.py; edit-random: its ablation with
random clips as base motions) or a JSON file of TrainConfig fields
(src/betweener/training/train.py); --resume continues a checkpoint
exactly (model, optimizer, schedule, RNG, data position) with its own config.
Every --eval-every steps the fixed validation windows are measured and
OUT/last.pt, OUT/log.csv and OUT/training_curve.png are written; OUT/best.pt
and the --release file when validation L2P improved. Resuming a checkpoint
under models/ releases improvements back into it.

Runs data-parallel with PyTorch's own launcher:
  torchrun --nproc_per_node=2 -m betweener train --config cpu""")
    p.add_argument("--config", default=None, help="cpu (default), paper, twostage, edit, edit-random, or a JSON file")
    p.add_argument("--resume", default=None, help="checkpoint to continue")
    p.add_argument("--release", default=None, help="write the best checkpoint here as it improves")
    p.add_argument("--data", default=None, help="prepared cache folder (default data/bn2)")
    p.add_argument("--out", default=None, help="run folder (default runs/cpu)")
    p.add_argument("--steps", type=int, default=None, help="length of the schedule, in steps")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--threads", type=int, default=None,
                   help="intra-op threads (default: all cores; 1 when another job shares them: "
                        "threads that wait on each other for a busy core slow a step several times)")
    p.add_argument("--max-steps", type=int, default=None, help="stop this run after so many steps")
    p.add_argument("--max-minutes", type=float, default=None, help="stop this run after so many minutes")
    p.add_argument("--keep-steps", action="store_true",
                   help="also keep every validated step's checkpoint in OUT/steps/ (release candidates: "
                        "python benchmarks/release_candidates.py OUT/steps)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train)


def _add_inbetween(sub) -> None:
    from betweener.rig.inference import BACKENDS, DEFAULT_BACKEND, DEFAULT_THREADS

    p = sub.add_parser("inbetween", help="generate the motion for betweener.request/1 requests",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Answer betweener.request/1 requests (contracts.md) with betweener.motion/1
motions: one .json request gives one .json motion, a .jsonl batch (one
request per line) gives a .jsonl of motions in the same order. An invalid
request is refused with the field and the reason; nothing is written then.""")
    p.add_argument("request", help="request .json or batch .jsonl")
    p.add_argument("-o", "--output", required=True, help="motion .json (or .jsonl for a batch)")
    p.add_argument("--bvh", default=None, help="also write the motion as BVH (single request)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--editing-model", default=None, help="editing model for requests with a base motion (default: the bundled one with the bundled model)")
    p.add_argument("--backend", choices=BACKENDS, default=DEFAULT_BACKEND,
                   help=f"what runs the model (default {DEFAULT_BACKEND}, the fastest on a CPU; docs/model.md); "
                        "onnx exports the checkpoint beside it on first use (see export-onnx)")
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                   help=f"intra-op threads of the model (default {DEFAULT_THREADS}; more are far slower "
                        "while other work holds the cores)")
    _add_character_options(p)
    p.set_defaults(func=cmd_inbetween)


def _add_character_options(p) -> None:
    p.add_argument("--character", default=None, help="a character's BVH, or a GLB/glTF with a skin (meters, Y up): "
                                                     "requests and results name its bones (docs/characters.md)")
    _add_character_file_options(p)
    p.add_argument("--map", default=None, help="with --character: the mapping file (betweener character map); "
                                               "default: the mapping found from names and shape")


def _add_character_file_options(p) -> None:
    p.add_argument("--unit", default=None, help="the character file's unit: m, cm, mm, in or meters per unit "
                                                "(default: guessed from its height)")
    p.add_argument("--up", choices=("y", "z"), default=None, help="the character file's up axis (default: found "
                                                                  "from the hierarchy, head above hips)")
    p.add_argument("--rest", choices=("zero", "first"), default="zero",
                   help="the character's rest pose: its zero-rotation pose (default) or its first frame")


def _add_character(sub) -> None:
    p = sub.add_parser("character", help="your own character: map the model's joints onto its bones",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Characters (docs/characters.md). 'map' finds which of a character's bones plays each of the
model's 21 joints, from names (Mixamo, Rigify, VRM, Unreal, ...) and from the hierarchy's
shape, prints it for review and writes it as an editable JSON file for
'betweener inbetween --character CHAR --map MAP.json'.""")
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    m = actions.add_parser("map", help="find and write the bone mapping of a character")
    m.add_argument("character", help="the character's BVH")
    m.add_argument("-o", "--output", default=None, help="write the mapping here (betweener.character-map/1 JSON)")
    m.add_argument("--allow-missing", action="store_true",
                   help="write joints no bone was found for as null (the character has none) instead of failing")
    m.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    _add_character_file_options(m)
    m.set_defaults(func=cmd_character_map)


def _add_edit_motion(sub) -> None:
    from betweener.rig.inference import DEFAULT_THREADS

    p = sub.add_parser("edit-motion", help="edit a BVH take with constraints, keeping the rest of it (SKEL-Betweener*)",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Edit an existing motion: the take's poses every 29 frames (and at its last
frame) are kept as keyframes, the take is the base motion of the editing
model SKEL-Betweener* (models/base_motion.py), and the constraints are met while the
rest of the take keeps its detail. CONSTRAINTS is a JSON list of
betweener.request/1 constraint objects, frames counted from the take's
first frame, e.g.

  [{"frame": 40, "joint": "Hand_L", "position": [0.3, 1.4, 0.5], "radius": 10}]

A position or rotation constraint on a frame the take keys frees that frame.
The same editing runs in the rig (betweener edit: "Edit take") and through
a request's base_motion (betweener inbetween).""")
    p.add_argument("input", help="the take to edit (.bvh)")
    p.add_argument("--constraints", required=True, help="JSON list of constraints (see above)")
    p.add_argument("-o", "--output", required=True, help="the edited take (.bvh)")
    p.add_argument("--unit", default="cm", help="unit of the BVH read (default: cm)")
    p.add_argument("--out-unit", default=None, help="unit of the BVH written (default: --unit)")
    p.add_argument("--no-exact", action="store_true", help="the network's answer, without the exact post-pass")
    p.add_argument("--checkpoint", default=None, help="inbetweening model (default: the bundled model)")
    p.add_argument("--editing-model", default=None, help="editing model (default: the bundled SKEL-Betweener*)")
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS, help=f"intra-op threads (default {DEFAULT_THREADS})")
    p.set_defaults(func=cmd_edit_motion)


def _add_eval(sub) -> None:
    p = sub.add_parser("eval", help="measure models against interpolation on fixed windows",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Run the evaluation protocols of contracts.md on fixed windows of a prepared
split, the same windows and constraints for every method, and print the
tables: Table 1 as in the paper (motion, constraint and OOD-constraint
L2P/GeoR, plus foot skating and NPSS), Table 2 (motion error at 0, 10, 15
and 20% constraints), and motion L2P per window length and per joint.
Methods: per-joint interpolation, slerp of the keyframes' local rotations
through FK, and each --checkpoint. With --out, also JSON and Markdown.
Protocols: in-distribution (5%), ood (1%, moved), ratio-0/10/15/20.

--protocol lafan1 (alone) runs instead the standard LAFAN1 transition
benchmark of Harvey et al. 2020 and the Ubisoft La Forge code: subject5
windows of 65 frames every 40, 10 context frames, transitions of 5, 15,
30 and 45 frames; L2Q, L2P z-scored with subjects 1-4 statistics, and
NPSS; zero-velocity and interpolation baselines plus each --checkpoint
(no default model; --split, --windows, --seed, --exact, --figures unused).
Published LAFAN1 figures (RMI, TwoStage, ...) are comparable only
through this mode: their L2P is unitless, not meters. LAFAN1 is not
bundled: run 'betweener prepare lafan1 --source DIR --out data/lafan1'.

  betweener eval --split test --windows 1000 --seed 0 --out reports/eval-test.json
  betweener eval --checkpoint a.pt --checkpoint b.pt --protocol ood
  betweener eval --protocol lafan1 --data data/lafan1 --checkpoint lafan1.pt --out reports/lafan1.json""")
    p.add_argument("--checkpoint", action="append", help="model checkpoint (repeatable; default: bundled model)")
    p.add_argument("--data", default="data/bn2", help="prepared cache folder")
    p.add_argument("--split", default="test", choices=["train", "validation", "test"])
    p.add_argument("--windows", type=int, default=1000)
    p.add_argument("--long-windows", type=int, default=0, metavar="N",
                   help="also measure N windows in each long bucket (31-60, 61-120, 121-240 frames; "
                        "in-distribution and keyframes only): docs/data.md, 'Long windows'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--protocol", action="append",
                   help="protocol to run (repeatable; default: all of them, Tables 1 and 2), "
                        "or lafan1 alone: the standard LAFAN1 benchmark")
    p.add_argument("--out", default=None, help="write the report here (.json, plus .md beside it)")
    p.add_argument("--exact", action="store_true",
                   help="also report each model after the exact post-pass (options.exact), as '<name> + exact'")
    p.add_argument("--results", default=None, metavar="FILE.md",
                   help="also put the tables into this Markdown file, between its "
                        "'<!-- eval tables: begin -->' and '<!-- eval tables: end -->' lines (docs/results.md)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="also write the figures (constraint L2P vs ratio, L2P vs window length, "
                        "joint trajectories) as PNG into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_eval)


def _add_export_onnx(sub) -> None:
    p = sub.add_parser("export-onnx", help="export a model to ONNX for real-time inference, and check it",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Export a checkpoint's model (the whole forward pass, from the request's
tensors to the motion through forward kinematics) as an ONNX graph with
dynamic batch and frame axes, then run it with ONNX Runtime on random
windows of 2 to 120 frames and print its largest difference from the torch
model; exits 1 if FK positions or local rotations differ by more than 1e-4.

By default the graph is written beside the checkpoint (models/NAME.onnx),
where the onnx backend of 'betweener inbetween' looks for it; it is tagged
with the checkpoint's SHA-256, so a stale graph is exported again, never run.

  betweener export-onnx                                  the bundled model -> models/skel-betweener-bn2.onnx
  betweener export-onnx --checkpoint runs/cpu/best.pt    -> runs/cpu/best.onnx
  betweener export-onnx -o /tmp/rig.onnx                 anywhere, e.g. for another runtime""")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("-o", "--output", default=None, help="ONNX file to write (default: beside the checkpoint)")
    p.set_defaults(func=cmd_export_onnx)


def _add_serve(sub) -> None:
    p = sub.add_parser("serve", help="run the rig's local server (REST + WebSocket)",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Serve the neural motion rig on this machine: POST /api/inbetween (a
betweener.request/1 in, a betweener.motion/1 out), authoring sessions under
/api/sessions (keyframes, constraints, undo/redo, motion curves, BVH in and
out), projects under /api/projects (files in --projects only), and a
WebSocket at /api/sessions/{id}/live for live dragging. The API is listed
at /docs and described by /openapi.json.

Every API call needs the token the server prints in its URL (?token=...),
as ?token= or the header Authorization: Bearer TOKEN; it is also written to
~/.betweener/server-PORT.json (this user only), where the Blender add-on
finds it. Requests must name this machine (localhost, 127.0.0.1, [::1]) as
their Host unless --allow-host allows another name (docs/rig.md, Security).

  betweener serve                       # http://127.0.0.1:8000/?token=..., projects in ./projects
  betweener serve --port 9000 --projects ~/shots
  betweener serve --host 0.0.0.0 --allow-host studio-pc.local   # reachable from other machines""")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="also answer requests whose Host is NAME (repeatable; '*': any name)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--projects", default="projects", help="folder of the projects (default ./projects)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--editing-model", default=None, help="editing model for requests with a base motion (default: the bundled one with the bundled model)")
    _add_character_options(p)
    p.set_defaults(func=cmd_serve)


def _add_edit(sub) -> None:
    p = sub.add_parser("edit", help="open the editor (the server with the bundled model, in your browser)",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Start the rig's server with the model and open the web editor in the
default browser: pose the first and last frames, then drag the neural motion
curves (a sphere per frame: cyan generated, pink constrained) and the graph
editor's rotation curves; every drag is a constraint and the motion is
regenerated while you drag. Projects are saved in --projects.

The address it opens carries the server's token (?token=...): the page keeps
it for its tab. Open that printed address, not a bare http://127.0.0.1:8000/.

  betweener edit                          # http://127.0.0.1:8000/?token=...
  betweener edit --port 9000 --no-browser # print the address only
  betweener edit --character hero.bvh     # animate your own character (docs/characters.md)""")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--allow-host", action="append", default=[], metavar="NAME",
                   help="also answer requests whose Host is NAME (repeatable; '*': any name)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--projects", default="projects", help="folder of the projects (default ./projects)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.add_argument("--editing-model", default=None, help="editing model for requests with a base motion (default: the bundled one with the bundled model)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser, print the address")
    _add_character_options(p)
    p.set_defaults(func=cmd_edit)


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="the rig's regenerate latency and the WebSocket round trip",
                       formatter_class=argparse.RawDescriptionHelpFormatter, description="""\
Time one drag step (move a position constraint, regenerate the shot) on
shots of 30, 60 and 120 frames with a keyframe every 30 frames, for the
fast backend and for eager torch, what options.exact (the rig's default)
adds to it (the step without it runs a post-pass of its own, which keeps
the network's reach, so this can be negative), and the round trip of a
live edit through the server's WebSocket on loopback. With --json it prints one object:
  {"hardware": ..., "regenerate": {"30": {"median_ms", "p95_ms"}, "60": ..., "120": ...},
   "eager": {...}, "exact_post_pass": {"30": {"without_ms", "added_ms"}}, "websocket": {"30": {...}}}""")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--runs", type=int, default=50, help="timed steps per figure (default 50)")
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.set_defaults(func=cmd_bench)


def _add_blender_addon(sub) -> None:
    p = sub.add_parser("blender-addon", help="build the Blender add-on's installable zip")
    p.add_argument("-o", "--output", default="betweener-blender.zip", help="the zip to write (default betweener-blender.zip)")
    p.set_defaults(func=cmd_blender_addon)


def _add_info(sub) -> None:
    p = sub.add_parser("info", help="the bundled model's skeleton and config")
    p.add_argument("--json", action="store_true",
                   help='print {"joints", "parents", "offsets" (m), "fps", "feet", "config"} as JSON')
    p.add_argument("--checkpoint", default=None, help="model checkpoint (default: the bundled model)")
    p.set_defaults(func=cmd_info)


def build_parser() -> argparse.ArgumentParser:
    from betweener import __version__

    parser = argparse.ArgumentParser(prog="betweener", description=DESCRIPTION, epilog=EXAMPLES,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"betweener {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in (_add_convert, _add_prepare, _add_train, _add_inbetween, _add_edit_motion, _add_eval, _add_export_onnx,
                _add_serve, _add_edit, _add_bench, _add_blender_addon, _add_info, _add_character):
        add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, KeyError) as e:  # RequestError and BvhError are ValueErrors
        print(f"error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
