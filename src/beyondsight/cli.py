"""The ``beyondsight`` command: thin wrappers over the package's functions (docs/design.md §5)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from .core.constants import HIDDEN_SCORES
from .core.errors import BeyondSightError
from .eval_cli import add_eval_commands
from .sim_cli import TRAFFIC_CHOICES, add_simulate_command

#: `demo --preset` (`demo.PRESETS`, named here so that the parser does not import it): the first is
#: the default, what `make demo` runs
DEMO_PRESETS = ("large", "small")


def _add_plot_scene(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot-scene", help="BEV frames of a scene: map, LiDAR, boxes, hidden truth")
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--scene", required=True, help="scene name, e.g. scene-0000")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--frames", default=None, help="keyframes a:b[:step] (default: 4 spread over the scene)")
    p.set_defaults(func=_run_plot_scene)


def _run_plot_scene(args: argparse.Namespace) -> None:
    from .viz.scene import plot_scene

    out = plot_scene(args.dataroot, args.version, args.scene, args.out, args.frames)
    print(f"wrote {out}")


def _add_extend(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extend", help="write VERSION-permanence: zero-point, interpolated, extrapolated boxes"
    )
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.set_defaults(func=_run_extend)


def _run_extend(args: argparse.Namespace) -> None:
    from .permanence.extend import extend, format_stats

    if args.workers is not None and args.workers <= 0:
        raise BeyondSightError(f"--workers must be positive, got {args.workers}")
    out = extend(args.dataroot, args.version, args.workers, progress=True, log=print)
    stats = json.loads((out / "stats.json").read_text())
    print(format_stats(stats))
    print(f"wrote {out} in {stats['seconds']:.1f} s")


def _write_json(obj: dict, path: str) -> None:
    from .core.io import write_json_atomic

    write_json_atomic(path, obj, indent=1)


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "validate", help="label-quality study: holdout reconstruction (+ truth in the simulator)"
    )
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True, help="the original version (VERSION-permanence must exist)")
    p.add_argument(
        "--out", default=None, help="JSON to write (default: DATAROOT/VERSION-permanence/label_quality.json)"
    )
    p.add_argument("--figures", default=None, help="folder for the occlusion-statistics figure")
    p.set_defaults(func=_run_validate)


def _run_validate(args: argparse.Namespace) -> None:
    from pathlib import Path

    from .core.io import check_output_path
    from .permanence.validate import format_quality, validate
    from .viz.stats import occlusion_stats

    if args.out:
        check_output_path(args.out)
    result = validate(args.dataroot, args.version)
    print(format_quality(result))
    out = args.out or str(Path(args.dataroot) / f"{args.version}-permanence" / "label_quality.json")
    _write_json(_finite(result), out)
    fig_dir = Path(args.figures) if args.figures else Path(out).parent
    fig = occlusion_stats(args.dataroot, f"{args.version}-permanence", fig_dir / "occlusion_stats.png")
    print(f"wrote {out} and {fig}")


def _add_fit_tolerance(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fit-tolerance", help="fit the adaptive matching tolerance (90 %% quantile regression)"
    )
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--out", required=True, help="tolerance.json to write")
    p.add_argument(
        "--figures", default=None, help="folder for the error-growth figure (default: beside --out)"
    )
    p.set_defaults(func=_run_fit_tolerance)


def _run_fit_tolerance(args: argparse.Namespace) -> None:
    from pathlib import Path

    from .core.io import check_output_path
    from .permanence.tolerance_fit import fit_tolerance_pairs, format_coefficients, write_tolerance
    from .permanence.validate import tolerance_pairs
    from .viz.stats import error_growth

    check_output_path(args.out)
    pairs = tolerance_pairs(args.dataroot, args.version, progress=True)
    result = fit_tolerance_pairs(pairs)
    result["version"] = args.version
    print(format_coefficients(result))
    path = write_tolerance(result, args.out)
    fig_dir = Path(args.figures) if args.figures else path.parent
    fig = error_growth(
        pairs.t, pairs.v, pairs.a, pairs.group, pairs.error, result, fig_dir / "error_growth.png"
    )
    print(f"wrote {path} and {fig}")


def _finite(obj):
    """NaN and infinities as null, so the JSON is strict."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _add_train(sub: argparse._SubParsersAction) -> None:
    from .core.ablations import ABLATIONS
    from .train.config import TrainConfig

    d = TrainConfig()
    p = sub.add_parser("train", help="two-stage training of BeyondSight or an ablation (torchrun for DDP)")
    p.add_argument("--preset", "--config", dest="preset", default=d.preset,
                   help="model preset: sim-small | nuscenes-r50 (--config is an alias)")  # fmt: skip
    p.add_argument("--ablation", default=d.ablation, choices=sorted(ABLATIONS))
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--work-dir", required=True)
    p.add_argument("--split", default=d.split)
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="samples (streams) per step and rank")
    p.add_argument("--stage1-epochs", type=float, default=d.stage1_epochs)
    p.add_argument("--stage2-epochs", type=float, default=d.stage2_epochs)
    p.add_argument("--lr", type=float, default=None, metavar="LR",
                   help=f"peak learning rate of both stages (default: {d.lr_stage1:g} / {d.lr_stage2:g})")  # fmt: skip
    p.add_argument("--lr-stage1", type=float, default=None, help="peak learning rate of stage 1")
    p.add_argument("--lr-stage2", type=float, default=None, help="peak learning rate of stage 2")
    p.add_argument("--encoder-lr-mult", type=float, nargs=2, metavar=("STAGE1", "STAGE2"),
                   default=(d.backbone_mult_stage1, d.backbone_mult_stage2),
                   help="the input encoder's learning rate as a share of the peak, per stage (SparseDrive's "
                   "0.5 / 0.1 are for an ImageNet backbone; a BEV encoder trained from scratch may want 1)")  # fmt: skip
    p.add_argument("--warmup", type=int, default=d.warmup_iters,
                   help="linear warm-up iterations (at most 10 %% of a stage)")  # fmt: skip
    p.add_argument("--weight-decay", type=float, default=d.weight_decay, help="AdamW weight decay")
    p.add_argument("--grad-clip", type=float, default=d.grad_clip, help="gradient norm clipping")
    p.add_argument("--amp", action=argparse.BooleanOptionalAction, default=d.amp,
                   help="mixed precision (CUDA only)")  # fmt: skip
    p.add_argument("--threads", type=int, default=None, help="intra-op threads (default: 1 on CPU)")
    p.add_argument("--augment", action="store_true",
                   help="scene-consistent yaw / mirror / scale augmentation in stage 1 (LiDAR presets)")  # fmt: skip
    p.add_argument(
        "--checkpoint-every", type=int, default=d.checkpoint_every, help="steps between checkpoints"
    )
    p.add_argument("--max-steps", type=int, default=None, help="cap each stage (smoke runs)")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--device", default=d.device)
    p.add_argument("--pretrained", default=None, metavar="PATH",
                   help="ResNet-50 weights for a camera preset: a torchvision state dict or a SparseDrive "
                   "checkpoint (see README)")  # fmt: skip
    p.add_argument("--resume", action="store_true", help="continue from WORK_DIR/checkpoint.pt")
    p.add_argument("--model-override", action="append", default=[], metavar="KEY=JSON",
                   help="override a ModelConfig field, e.g. ffn_ratio=2 (repeatable)")  # fmt: skip
    p.add_argument("--class-balance", type=float, default=None, metavar="POWER",
                   help="weigh each class's targets by (n_max / n_class) ** POWER from the training split's "
                   "annotations (capped at 5x, mean 1; 0.5 is CBGS's square root): sets loss.class_weights")  # fmt: skip
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> None:
    from .train.loop import TrainConfig, train

    d = TrainConfig()
    lr1 = args.lr_stage1 or args.lr or d.lr_stage1
    lr2 = args.lr_stage2 or args.lr or d.lr_stage2
    overrides = _overrides(args.model_override)
    if args.class_balance is not None:
        overrides = _with_class_balance(overrides, args)
    cfg = TrainConfig(
        preset=args.preset, ablation=args.ablation, split=args.split, batch_size=args.batch_size,
        stage1_epochs=args.stage1_epochs, stage2_epochs=args.stage2_epochs, max_steps=args.max_steps,
        lr_stage1=lr1, lr_stage2=lr2, warmup_iters=args.warmup, weight_decay=args.weight_decay,
        grad_clip=args.grad_clip, amp=args.amp, threads=args.threads, checkpoint_every=args.checkpoint_every,
        seed=args.seed, device=args.device, model_overrides=overrides,
        pretrained=args.pretrained, augment=args.augment,
        backbone_mult_stage1=args.encoder_lr_mult[0], backbone_mult_stage2=args.encoder_lr_mult[1],
    )  # fmt: skip
    out = train(args.dataroot, args.version, args.work_dir, cfg, resume=args.resume, progress=True, log=print)
    if _is_rank0():
        print(f"wrote {out} and {out.with_name('train_log.csv')}")


def _is_rank0() -> bool:
    """The only process, or rank 0 of a torchrun: the one that speaks for all of them."""
    import os

    return int(os.environ.get("RANK", "0")) == 0


def _with_class_balance(overrides: dict, args: argparse.Namespace) -> dict:
    """``overrides`` with ``loss.class_weights`` from the training split's class counts."""
    from .core.classes import DETECTION_NAMES
    from .train.class_balance import class_weights, split_class_counts

    loss = overrides.get("loss", {})
    if not isinstance(loss, dict) or "class_weights" in loss:
        raise BeyondSightError("--class-balance sets loss.class_weights: give one or the other, not both")
    try:
        weights = class_weights(
            split_class_counts(args.dataroot, args.version, args.split), args.class_balance
        )
    except ValueError as e:
        raise BeyondSightError(f"--class-balance {args.class_balance}: {e}") from None
    if _is_rank0():
        print(
            "class weights: " + ", ".join(f"{c} {w:g}" for c, w in zip(DETECTION_NAMES, weights, strict=True))
        )
    return overrides | {"loss": loss | {"class_weights": list(weights)}}


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep:
            raise BeyondSightError(f"--model-override wants KEY=JSON, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            raise BeyondSightError(f"--model-override {key}: {value!r} is not JSON") from None
    return out


def _add_predict(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="streaming inference of a checkpoint -> results.json")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--split", default="val")
    p.add_argument(
        "--out", required=True, help="results.json to write (detection, tracking ids, motion, plans)"
    )
    p.add_argument("--tracking-out", default=None,
                   help="also write the devkit's tracking submission (tracked boxes of the tracking classes)")  # fmt: skip
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--device", default="cpu")
    p.add_argument("--hidden-score", default="as-trained", choices=HIDDEN_SCORES,
                   help="score of a box the observability head calls hidden: as the checkpoint was trained "
                        "(class x centerness), or 'class': class confidence alone (decode rule, no retraining)")  # fmt: skip
    p.add_argument("--num-decode", type=int, default=None, metavar="N",
                   help="boxes per sample (default: the checkpoint's num_decode; the devkit takes at most 500)")  # fmt: skip
    p.add_argument("--per-class-decode", action="store_true",
                   help="a box per (query, class) pair rather than per query under its best class, so that "
                        "a query whose class is in doubt is output under each (decode rule, no retraining)")  # fmt: skip
    p.add_argument("--plan-mode-average", action="store_true",
                   help="the plan is the mean of the command's modes weighted by their collision-rescored "
                        "scores' softmax, rather than the best mode (decode rule, no retraining)")  # fmt: skip
    p.set_defaults(func=_run_predict)


def _run_predict(args: argparse.Namespace) -> None:
    from .core.io import check_output_path
    from .train.predict import predict, tracking_results, write_results

    check_output_path(args.out)
    if args.tracking_out:
        check_output_path(args.tracking_out)
    res = predict(
        args.checkpoint,
        args.dataroot,
        args.version,
        args.split,
        args.batch_size,
        args.device,
        progress=True,
        hidden_score=args.hidden_score,
        per_class_decode=args.per_class_decode,
        num_decode=args.num_decode,
        plan_mode_average=args.plan_mode_average,
    )
    print(f"wrote {write_results(res, args.out)} ({len(res['results'])} samples)")
    if args.tracking_out:
        print(f"wrote {write_results(tracking_results(res), args.tracking_out)} (tracking submission)")


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="the whole chain on the simulator, with a report")
    p.add_argument("--work-dir", required=True)
    p.add_argument("--quick", action="store_true", help="a tiny configuration (minutes; trains its own rows)")
    p.add_argument("--preset", choices=DEMO_PRESETS, default=None,
                   help="large (the default): 160 scenes of the nuScenes-like mix with sweeps, visibility and "
                        "augmentation, 36-56 min on 2 cores (demo.DemoConfig.large, rows under checkpoints/large/); "
                        "small: 40 scenes of the town's own mix, one sweep, about 10 min (demo.DemoConfig(), "
                        "rows under checkpoints/)")  # fmt: skip
    p.add_argument(
        "--retrain", action="store_true", help="train the models even if checkpoints are committed"
    )
    p.add_argument(
        "--allow-training",
        action="store_true",
        help="train the models that have no fitting committed checkpoint even when that takes over 30 min",
    )
    p.add_argument(
        "--ablations",
        default=None,
        help="comma-separated ablation rows besides the three models ('' for none; default: "
        "prior,prior-fusion,prior-fusion-unobs, none with --quick)",
    )
    g = p.add_argument_group(
        "data and models (any change from the preset needs a new --work-dir and trains every row: "
        "the committed checkpoints are for the presets as they are; None: the preset's value)"
    )
    g.add_argument(
        "--scenes", type=int, default=None, help="scenes to simulate (large 160, small 40, quick 8)"
    )
    g.add_argument("--traffic", choices=TRAFFIC_CHOICES, default=None,
                   help="class mix: the default, or one closer to nuScenes' (docs/simulator.md)")  # fmt: skip
    g.add_argument("--lidar-sweeps", type=int, default=None, metavar="N",
                   help="LiDAR sweeps per keyframe the models aggregate (> 1 also simulates the 10 Hz sweeps; large 5, small 1)")  # fmt: skip
    g.add_argument("--visibility", action="store_true", default=None,
                   help="the free / unknown visibility raster as input, and the fusion decoder's visibility evidence")  # fmt: skip
    g.add_argument(
        "--augment", action="store_true", default=None, help="scene-consistent augmentation in stage 1"
    )
    g.add_argument("--encoder-lr-mult", type=float, nargs=2, metavar=("STAGE1", "STAGE2"), default=None,
                   help="the input encoder's learning-rate share per stage (train --encoder-lr-mult; large 1.0 0.1, small 0.5 0.1)")  # fmt: skip
    g.add_argument("--stage1-epochs", type=float, default=None, help="large 3, small 8, quick 1")
    g.add_argument("--stage2-epochs", type=float, default=None, help="large 0.5, small 3, quick 0.5")
    p.add_argument("--hidden-score", choices=HIDDEN_SCORES, default=None,
                   help="predict --hidden-score of the rows with the observability head (a decode rule: "
                        "committed checkpoints still fit)")  # fmt: skip
    p.add_argument("--per-class-decode", action=argparse.BooleanOptionalAction, default=None,
                   help="predict --per-class-decode for every row, a box per (query, class) pair (a decode rule; "
                        "large: on, small: off)")  # fmt: skip
    p.add_argument("--num-decode", type=int, default=None, metavar="N",
                   help="predict --num-decode for every row, boxes per sample (large 300; small: the model's 100)")  # fmt: skip
    g.add_argument("--model-override", action="append", default=[], metavar="KEY=JSON",
                   help="a further ModelConfig override for every row, e.g. 'bev={\"subcell\":true}' (repeatable)")  # fmt: skip
    p.set_defaults(func=_run_demo)


def _run_demo(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from .demo import PRESETS, DemoConfig, DemoError, demo

    if args.quick and args.preset is not None:
        raise DemoError(f"demo: --quick and --preset {args.preset} are two configurations; give one")
    cfg = DemoConfig.quick() if args.quick else PRESETS[args.preset or DEMO_PRESETS[0]]()
    if args.ablations is not None:
        cfg = replace(cfg, ablations=tuple(a for a in args.ablations.split(",") if a))
    given = {"scenes": args.scenes, "stage1_epochs": args.stage1_epochs, "stage2_epochs": args.stage2_epochs,
             "encoder_lr_mult": None if args.encoder_lr_mult is None else tuple(args.encoder_lr_mult),
             "traffic": args.traffic, "lidar_sweeps": args.lidar_sweeps, "visibility": args.visibility,
             "augment": args.augment, "hidden_score": args.hidden_score,
             "per_class_decode": args.per_class_decode, "num_decode": args.num_decode}  # fmt: skip
    cfg = replace(
        cfg,
        **{k: v for k, v in given.items() if v is not None},
        model_overrides=cfg.model_overrides | _overrides(args.model_override),
    )
    demo(args.work_dir, cfg, retrain=args.retrain, allow_training=args.allow_training)


#: help of the options every command shares, by destination
_COMMON_HELP = {
    "dataroot": "nuScenes data root (holds VERSION/, samples/, sweeps/, maps/)",
    "version": "version folder under the data root, e.g. v1.0-sim or v1.0-trainval",
    "scenes": "number of scenes to simulate",
    "seed": "random seed",
    "split": "scene split (splits.json, else the devkit's official splits, e.g. val, mini_val)",
    "ablation": "which model: the SparseDrive baseline, an ablation row, or BeyondSight",
    "work_dir": "folder for checkpoints, logs and outputs (created; reused to resume)",
    "batch_size": "samples (parallel streams) per step",
    "stage1_epochs": "epochs of stage 1 (detection)",
    "stage2_epochs": "epochs of stage 2 (motion and planning)",
    "device": "auto, cpu or cuda[:N]",
    "checkpoint": "model.pt written by `beyondsight train`",
    "out": "file to write",
}


def _document(parser: argparse.ArgumentParser) -> None:
    """Every option gets a help text and shows its default in ``--help``."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for sub in subs:
        for sp in sub.choices.values():
            sp.formatter_class = argparse.ArgumentDefaultsHelpFormatter
            for action in sp._actions:
                if action.help is None and action.dest in _COMMON_HELP:
                    action.help = _COMMON_HELP[action.dest]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="beyondsight", description=__doc__)
    parser.add_argument("--version", action="version", version=f"beyondsight {_package_version()}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an unexpected error")
    sub = parser.add_subparsers(dest="command", required=True)
    add_simulate_command(sub)
    _add_plot_scene(sub)
    _add_extend(sub)
    _add_validate(sub)
    _add_fit_tolerance(sub)
    _add_train(sub)
    _add_predict(sub)
    _add_demo(sub)
    add_eval_commands(sub)
    _document(parser)
    return parser


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("beyondsight")
    except PackageNotFoundError:
        return "unknown"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point. Bad input (including a file that cannot be read or written) gives a one-line
    error and exit code 2; anything unexpected one line and exit code 1 (the traceback with
    ``--debug``); Ctrl-C exit code 130."""
    parser = build_parser()
    args = parser.parse_args(argv)
    where = f"beyondsight {args.command}"
    try:
        args.func(args)
    except BeyondSightError as e:  # VersionError and EvalInputError among them
        print(f"{where}: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:
        path = e.filename if e.filename is not None else ""
        what = e.strerror or type(e).__name__
        print(f"{where}: error: {path}{': ' if path else ''}{_one_line(what)}", file=sys.stderr)
        return 2
    except json.JSONDecodeError as e:
        print(f"{where}: error: not valid JSON: {_one_line(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # the last line of defence: one line, not a traceback
        if args.debug:
            raise
        print(f"{where}: unexpected error: {type(e).__name__}: {_one_line(e)[:300]} (rerun with --debug for "
              "the traceback)", file=sys.stderr)  # fmt: skip
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
