"""The ``export-gt``, ``evaluate`` and ``bootstrap`` subcommands (docs/design.md §5), registered by `add_eval_commands`.

Outputs are written atomically (a temporary file in the target folder, then `os.replace`), so an
interrupted run never leaves a half-written gt.json or metrics.json. Bad input is a
`BeyondSightError` (the CLI prints one line and exits with code 2).
"""

from __future__ import annotations

import argparse
from typing import Any

from .core.constants import DEFAULT_IGNORE_RULE, IGNORE_RULES
from .core.io import check_output_path, write_json_atomic


def _run_export_gt(args: argparse.Namespace) -> None:
    from .eval.evaluate import json_safe
    from .eval.export_gt import export_gt

    check_output_path(args.out)
    gt = export_gt(args.dataroot, args.version, args.split)
    out = write_json_atomic(args.out, json_safe(gt))
    m = gt["meta"]
    print(f"wrote {out} ({m['num_samples']} samples, {m['num_boxes']} boxes, split {args.split})")


def _run_evaluate(args: argparse.Namespace) -> None:
    from tqdm import tqdm

    from .eval.evaluate import evaluate, format_tables

    def progress(it: Any) -> Any:
        return tqdm(it, desc="evaluate", unit="metric", leave=False, disable=None)

    check_output_path(args.out)
    metrics = evaluate(
        args.gt,
        args.results,
        args.tolerance,
        args.subset,
        progress=progress,
        ignore_rule=args.ignore_rule,
        tracking_progress=True,
        tracking_engine=args.tracking_engine,
    )
    print(format_tables(metrics), end="")
    out = write_json_atomic(args.out, metrics)
    print(f"wrote {out}")


def _run_bootstrap(args: argparse.Namespace) -> None:
    from .core.errors import BeyondSightError
    from .eval.bootstrap import scene_bootstrap

    check_output_path(args.out)
    if not 0 < args.level < 1:
        raise BeyondSightError(f"bootstrap: --level {args.level}: must lie between 0 and 1")
    named = {}
    for item in args.results:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise BeyondSightError(f"bootstrap: --results {item!r}: give NAME=results.json")
        named[name] = path
    boot = scene_bootstrap(args.gt, named, args.tolerance, n=args.n, seed=args.seed,
                           ignore_rule=args.ignore_rule, progress=True, workers=args.workers)  # fmt: skip
    out = boot.to_json(args.level)
    pct = f"{100 * args.level:g} %"

    def num(v: float | None, spec: str) -> str:  # a figure the model has not (L2 without plans) is null
        return "-" if v is None else format(v, spec)

    for name, metrics in out["models"].items():
        print(f"{name}: " + ", ".join(f"{m} {num(v['value'], '.4f')} [{num(v['lo'], '.4f')}, {num(v['hi'], '.4f')}]"
                                       for m, v in metrics.items()))  # fmt: skip
    for pair, metrics in out["differences"].items():
        print(f"{pair}: " + ", ".join(f"{m} {num(v['value'], '+.4f')} [{num(v['lo'], '+.4f')}, {num(v['hi'], '+.4f')}] "
                                      f"higher in {num(None if v['share_higher'] is None else 100 * v['share_higher'], '.0f')} %"
                                      for m, v in metrics.items()))  # fmt: skip
    print(f"({pct} percentile intervals over {args.n} scene draws)")
    print(f"wrote {write_json_atomic(args.out, out)}")


def add_eval_commands(subparsers: argparse._SubParsersAction) -> None:
    """Register ``export-gt``, ``evaluate`` and ``bootstrap`` on the ``beyondsight`` parser's subparsers."""
    p = subparsers.add_parser("export-gt", help="write gt.json from a (permanence) version and a split")
    p.add_argument("--dataroot", required=True)
    p.add_argument("--version", required=True)
    p.add_argument("--split", default="val")
    p.add_argument("--out", required=True, help="gt.json to write")
    p.set_defaults(func=_run_export_gt)

    p = subparsers.add_parser("evaluate", help="all metrics of results.json against gt.json")
    p.add_argument("--gt", required=True, help="gt.json (from export-gt)")
    p.add_argument("--results", required=True, help="results.json (nuScenes submission format)")
    p.add_argument("--tolerance", default=None, help="tolerance.json (default: the paper's coefficients)")
    p.add_argument(
        "--subset", default=None, choices=["high-occlusion"], help="also plan on this sample subset"
    )
    p.add_argument(
        "--ignore-rule",
        choices=IGNORE_RULES,
        default=DEFAULT_IGNORE_RULE,
        help="'any' (the paper's: a prediction near any ignored box is dropped) or 'one-to-one' "
        "(stricter, earlier releases: each ignored box absorbs one prediction)",
    )
    p.add_argument(
        "--tracking-engine",
        choices=("fast", "devkit"),
        default="fast",
        help="'fast' (arrays, equal to the devkit) or 'devkit' (nuscenes-devkit's TrackingEval itself, ~30x slower)",
    )
    p.add_argument("--out", required=True, help="metrics.json to write")
    p.set_defaults(func=_run_evaluate)

    p = subparsers.add_parser(
        "bootstrap", help="percentile intervals of mAP / mAP_obs / mAP_unobs / L2 over val-scene draws"
    )
    p.add_argument("--gt", required=True, help="gt.json (from export-gt)")
    p.add_argument("--results", required=True, nargs="+", metavar="NAME=RESULTS",
                   help="results.json of each model, named; every model is scored on the same draws")  # fmt: skip
    p.add_argument("--tolerance", default=None, help="tolerance.json (default: the paper's coefficients)")
    p.add_argument("--ignore-rule", choices=IGNORE_RULES, default=DEFAULT_IGNORE_RULE, help="as in evaluate")
    p.add_argument("--n", type=int, default=200, help="scene draws with replacement")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws")
    p.add_argument("--level", type=float, default=0.95, help="coverage of the percentile intervals")
    p.add_argument("--workers", type=int, default=1, help="processes scoring the draws side by side")
    p.add_argument("--out", required=True, help="bootstrap.json to write")
    p.set_defaults(func=_run_bootstrap)
