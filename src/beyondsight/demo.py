"""The end-to-end demo: the paper's comparison, reproduced on the embedded simulator.

simulate -> extend -> validate -> fit-tolerance -> train (SparseDrive baseline on standard
annotations, the baseline on permanence annotations, BeyondSight on permanence annotations) ->
predict -> export-gt -> evaluate -> ``WORK/report.html``. Each model's evaluation is kept at
``WORK/<name>/metrics.json``. Every step is skipped when its output already exists (a re-run
resumes), except that ``retrain`` forces the three trainings.

Training the three models on 2 CPU cores takes longer than the demo's budget allows at full
length, so unless ``retrain`` is given the demo starts from the checkpoints committed under
``checkpoints/`` (made by this project's own ``beyondsight train``; commands and seeds in
``checkpoints/README.md``) when they exist for the demo's data, and trains otherwise. The report
says which was used.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

from .core.constants import HIDDEN_SCORES, MAX_BOXES_PER_SAMPLE
from .core.errors import BeyondSightError
from .core.workers import worker_pool
from .nuscenes.schema import PERMANENCE_SUFFIX

if TYPE_CHECKING:
    from .train.config import TrainConfig

#: the versions the demo writes: the simulation and its permanence extension
SIM_VERSION = "v1.0-sim"
PERM_VERSION = SIM_VERSION + PERMANENCE_SUFFIX

MODELS = (
    ("baseline-standard", "baseline", SIM_VERSION),
    ("baseline-permanence", "baseline", PERM_VERSION),
    ("beyondsight", "beyondsight", PERM_VERSION),
)
CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
#: the planner's two settings are sim-small's defaults too; they are named here so that the committed
#: checkpoints say what they were trained with whatever a later preset holds
DEMO_OVERRIDES = {
    "ffn_ratio": 2,
    "num_motion_blocks": 1,
    "ego_odometry": True,
    "loss": {"plan_cls_loss": "ce"},
}


def _train_job(args: tuple) -> str:
    """One training in a worker process (spawned: a clean torch runtime per job)."""
    from .train.loop import train

    data, version, out_dir, tc = args
    return str(train(data, version, out_dir, tc, progress=True))


def _timed(timings: dict[str, float], name: str, fn):
    """``fn()``, with the seconds it took recorded as ``timings[name]``."""
    t0 = time.perf_counter()
    out = fn()
    timings[name] = time.perf_counter() - t0
    return out


def _score_job(args: tuple) -> tuple[dict, dict, dict[str, float]]:
    """Predict (unless its results exist), evaluate and bound one model; returns its metrics, its
    persistence bounds and the seconds each step took. Runs in a worker process: every step is
    single-threaded (`predict` sets one torch thread; the devkit's tracking accumulation is pure
    Python), so models are scored side by side."""
    from .core.io import read_json, write_text_atomic
    from .eval.evaluate import evaluate
    from .eval.persistence_bound import persistence_bounds
    from .train.predict import predict, write_results

    name, out_dir, data, gt, tol, inputs_key, rule = args
    out_dir = Path(out_dir)
    timings: dict[str, float] = {}
    res_path, rule_path = out_dir / "results.json", out_dir / HIDDEN_SCORE_FILE
    if needs_predict(out_dir, rule):
        res = _timed(
            timings,
            f"predict {name}",
            lambda: predict(out_dir / "model.pt", data, PERM_VERSION, "val", progress=True, **rule),
        )
        write_results(res, res_path)
        write_text_atomic(rule_path, decode_label(rule) + "\n")
    st = res_path.stat()
    key = hashlib.sha1(
        (inputs_key + _file_sha1(str(res_path.resolve()), st.st_size, st.st_mtime_ns)).encode()
    ).hexdigest()
    cached = _cached_scores(out_dir, key)
    if cached is not None:
        print(f"[demo] evaluate {name}: unchanged since the last run, reusing metrics.json", flush=True)
        return cached[0], cached[1], timings
    results = read_json(res_path, "results")  # `core.gc_pause`: a 0.4-0.7 GB file

    def announce(steps):
        for step in steps:
            print(f"[demo] evaluate {name}: {step} ...", flush=True)
            yield step

    metrics = _timed(
        timings,
        f"evaluate {name}",
        lambda: evaluate(gt, results, tolerance=tol, progress=announce, tracking_progress=True),
    )
    print(f"[demo] persistence bound {name} ...", flush=True)
    bounds = _timed(timings, f"persistence bound {name}", lambda: persistence_bounds(gt, results, tol))
    write_text_atomic(out_dir / "persistence_bound.json", json.dumps(bounds, indent=1))
    write_text_atomic(out_dir / "metrics.json", json.dumps(metrics, indent=1))
    write_text_atomic(out_dir / "score_key.txt", key + "\n")
    return metrics, bounds, timings


def needs_predict(out_dir: Path, rule: dict) -> bool:
    """Whether a row's results file is missing or was made with other decode rules than ``rule``
    (`DemoConfig.decode_of`): a work dir of an earlier release is then scored again, not reused."""
    rule_path = out_dir / HIDDEN_SCORE_FILE
    made_with = rule_path.read_text().strip() if rule_path.exists() else "as-trained"
    return not (out_dir / "results.json").exists() or made_with != decode_label(rule)


def _scoring_inputs_key(gt: dict, tol: dict) -> str:
    """What every model's scores depend on besides its results file: the evaluation code, the
    ground truth and the tolerance (digested once for all models; `_score_job` adds the results)."""
    from . import eval as eval_package

    h = hashlib.sha1()
    for src in sorted(Path(eval_package.__file__).parent.glob("*.py")):
        h.update(src.read_bytes())
    h.update(json.dumps(gt, sort_keys=True).encode())
    h.update(json.dumps(tol, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _cached_scores(out_dir: Path, key: str) -> tuple[dict, dict] | None:
    """The metrics and bounds of an earlier run with the same score key, else None."""
    paths = [out_dir / n for n in ("score_key.txt", "metrics.json", "persistence_bound.json")]
    if not all(p.exists() for p in paths) or paths[0].read_text().strip() != key:
        return None
    return json.loads(paths[1].read_text()), json.loads(paths[2].read_text())


def _bootstrap(work: Path, names: list[str], gt: dict, tol: dict, inputs_key: str, cfg: DemoConfig) -> dict:
    """`eval.bootstrap` over the rows' results (BeyondSight first, so that its differences are
    "beyondsight - X"), kept in ``WORK/bootstrap.json`` and reused while the results are unchanged."""
    from .core.io import write_json_atomic
    from .eval.bootstrap import scene_bootstrap

    names = sorted(names, key=lambda n: n != "beyondsight")
    paths = [work / n / "results.json" for n in names]
    digest = [_file_sha1(str(q.resolve()), q.stat().st_size, q.stat().st_mtime_ns) for q in paths]
    key = hashlib.sha1(
        json.dumps([inputs_key, names, digest, cfg.bootstrap_draws, cfg.seed]).encode()
    ).hexdigest()
    out_path = work / "bootstrap.json"
    if out_path.exists():
        old = json.loads(out_path.read_text())
        if old.get("key") == key:
            return old
    boot = scene_bootstrap(gt, dict(zip(names, paths, strict=True)), tol,
                           n=cfg.bootstrap_draws, seed=cfg.seed, progress=True,
                           workers=max(1, min(cfg.parallel, os.cpu_count() or 1)))  # fmt: skip
    out = {"key": key} | boot.to_json(pairs=[(names[0], b) for b in names[1:]])
    write_json_atomic(out_path, out, indent=1)
    return out


def _run_pool(fn, jobs: list, workers: int) -> list:
    """``fn`` over ``jobs`` in ``workers`` spawned processes (a clean torch runtime each), in order;
    inline when one worker or one job."""
    if workers > 1 and len(jobs) > 1:
        with worker_pool(min(workers, len(jobs)), "spawn") as pool:
            return list(pool.map(fn, jobs))
    return [fn(j) for j in jobs]


@dataclass(frozen=True)
class DemoConfig:
    """Sizes of one demo run (the default, ``quick`` and the tiny CI configuration)."""

    scenes: int = 40
    n_keyframes: int = 40
    seed: int = 0
    stage1_epochs: float = 8.0
    stage2_epochs: float = 3.0
    max_steps: int | None = None
    batch_size: int = 2
    #: further rows of the paper's ablation table (permanence annotations); the default demo takes
    #: them from committed checkpoints like the three main models
    ablations: tuple[str, ...] = ("prior", "prior-fusion", "prior-fusion-unobs")
    #: sim-small with a narrower FFN and one motion block: 4.2 M parameters, an 8.4 MB fp16 checkpoint
    model_overrides: dict = field(default_factory=lambda: dict(DEMO_OVERRIDES))
    #: trainings run side by side (one thread each; the machine has 2 cores); models are scored
    #: side by side too, at most one per core
    parallel: int = 3
    #: the simulator's class mix (`sim.population.TRAFFIC_PRESETS`): "nuscenes" is closer to nuScenes'
    traffic: str = "default"
    #: LiDAR sweeps per keyframe the models aggregate (> 1: the simulator writes the 10 Hz sweeps,
    #: the models get ``bev.lidar_sweeps`` and its time-lag channels)
    lidar_sweeps: int = 1
    #: the free / unknown visibility raster as input to every row, and the fusion decoder's
    #: per-box visibility evidence for the rows that have the fusion decoder
    visibility: bool = False
    #: scene-consistent yaw / mirror / scale augmentation in stage 1 (`train.augment`)
    augment: bool = False
    #: the input encoder's learning-rate share in stage 1 and stage 2 (`train --encoder-lr-mult`)
    encoder_lr_mult: tuple[float, float] = (0.5, 0.1)
    #: `predict --hidden-score` of the rows with the observability head ("class": a box called hidden
    #: is scored by its class confidence alone); a decode rule, so committed checkpoints still fit
    hidden_score: str = "as-trained"
    #: `predict --per-class-decode` for every row (a box per (query, class) pair) and `predict
    #: --num-decode` (boxes per sample; None: the model's own); decode rules too
    per_class_decode: bool = False
    num_decode: int | None = None
    #: scene draws of the bootstrap in the report (`eval.bootstrap`: the spread of every figure over
    #: val splits of this size, and BeyondSight against each baseline, paired)
    bootstrap_draws: int = 200
    #: the folder under ``checkpoints/`` that holds this configuration's committed rows ("": the
    #: default demo's, ``checkpoints/<row>``); each preset has its own, so that its rows can be
    #: committed one by one while the default demo keeps its own
    checkpoint_set: str = ""

    @classmethod
    def quick(cls) -> DemoConfig:
        return cls(scenes=8, n_keyframes=20, stage1_epochs=1.0, stage2_epochs=0.5, max_steps=60, ablations=(),
                   bootstrap_draws=20)  # fmt: skip

    @classmethod
    def large(cls) -> DemoConfig:
        """160 scenes of the nuScenes-like class mix with 5 sweeps, the visibility raster and
        augmentation, on the settings that measured best on that data (docs/experiments.md,
        2026-12-18 and 2026-12-19): the encoder's full learning rate in stage 1, hidden targets no
        slot carried left out of the loss, boxes called hidden scored by class confidence alone; plans
        as offsets from the odometry's constant-velocity plan (2026-12-23); and SparseDrive's 300
        boxes per sample, a box per (query, class) pair (2026-12-24: +0.013-0.017 mAP a row)."""
        overrides = DEMO_OVERRIDES | {"bev": {"subcell": True}, "plan_from_odometry": True,
                                      "loss": DEMO_OVERRIDES["loss"] | {"uncarried_hidden": "ignore"}}  # fmt: skip
        return cls(scenes=160, stage1_epochs=3.0, stage2_epochs=0.5, model_overrides=overrides, parallel=2,
                   traffic="nuscenes", lidar_sweeps=5, visibility=True, augment=True, encoder_lr_mult=(1.0, 0.1),
                   hidden_score="class", per_class_decode=True, num_decode=300, checkpoint_set="large")  # fmt: skip

    def checkpoint_dir(self, name: str) -> Path:
        """Where the committed checkpoint of row ``name`` of this configuration lies."""
        return CHECKPOINTS / self.checkpoint_set / name

    def train_config(self, ablation: str) -> TrainConfig:
        """The `TrainConfig` of one row: what the demo trains and what `checkpoint_fit` expects."""
        from .train.config import TrainConfig

        return TrainConfig(ablation=ablation, stage1_epochs=self.stage1_epochs, stage2_epochs=self.stage2_epochs,
                           max_steps=self.max_steps, batch_size=self.batch_size, seed=self.seed,
                           model_overrides=self.overrides_for(ablation), augment=self.augment,
                           backbone_mult_stage1=self.encoder_lr_mult[0],
                           backbone_mult_stage2=self.encoder_lr_mult[1])  # fmt: skip

    def data_key(self) -> dict:
        """What defines the demo's simulated data (recorded beside it, checked before reuse)."""
        return {"scenes": self.scenes, "seed": self.seed, "n_keyframes": self.n_keyframes,
                "traffic": self.traffic, "sweeps": self.lidar_sweeps > 1}  # fmt: skip

    def hidden_score_of(self, ablation: str) -> str:
        """`hidden_score` where the row has the observability head, "as-trained" elsewhere."""
        from .core.ablations import ABLATIONS

        return self.hidden_score if ABLATIONS[ablation]["observability_head"] else "as-trained"

    def decode_of(self, ablation: str) -> dict:
        """The `predict` decode rules of one row, as its keyword arguments."""
        return {"hidden_score": self.hidden_score_of(ablation), "per_class_decode": self.per_class_decode,
                "num_decode": self.num_decode}  # fmt: skip

    def overrides_for(self, ablation: str) -> dict:
        """The model overrides of one row: `model_overrides` with the input switches merged into
        its ``bev`` entry; the visibility evidence only where the row has the fusion decoder."""
        from .core.ablations import ABLATIONS

        out = json.loads(json.dumps(self.model_overrides))  # a deep copy
        bev = {}
        if self.lidar_sweeps > 1:
            bev |= {"lidar_sweeps": self.lidar_sweeps, "sweep_features": True}
        if self.visibility:
            bev["visibility"] = True
            if ABLATIONS[ablation]["posterior_fusion"]:
                out.setdefault("visibility_evidence", True)
        if bev:
            out["bev"] = bev | out.get("bev", {})
        return out


class DemoError(BeyondSightError):
    """The demo would do something the user has not asked for (hours of training)."""


#: beside a row's results.json: the decode rules it was made with (`decode_label`)
HIDDEN_SCORE_FILE = "hidden_score.txt"


def decode_label(rule: dict) -> str:
    """One line naming `predict`'s decode rules ``rule`` (`DemoConfig.decode_of`): the
    ``--hidden-score`` value, then ``per-class-decode`` and ``num-decode=N`` where set (so a work
    dir from before those rules keeps its predictions)."""
    parts = [rule["hidden_score"]]
    if rule.get("per_class_decode"):
        parts.append("per-class-decode")
    if rule.get("num_decode") is not None:
        parts.append(f"num-decode={rule['num_decode']}")
    return " ".join(parts)


#: beside the demo's data: `DemoConfig.data_key` of the configuration that simulated it
DATA_KEY_FILE = "demo_data.json"


#: `demo --preset NAME` (`cli.DEMO_PRESETS` names them; the first is `make demo`'s default)
PRESETS = {"large": DemoConfig.large, "small": DemoConfig}


def check_data_key(data: Path, cfg: DemoConfig) -> None:
    """Refuse a work dir whose data another configuration simulated (another scene count, class
    mix, ...): its models and scores would silently be of other data. A data root from before the
    key file is checked on what its tables show (scenes, keyframes, sweeps)."""
    want = cfg.data_key()
    key_path = data / DATA_KEY_FILE
    if key_path.exists():
        have = json.loads(key_path.read_text())
    else:
        scenes = json.loads((data / SIM_VERSION / "scene.json").read_text())
        have = want | {"scenes": len(scenes), "n_keyframes": max((s["nbr_samples"] for s in scenes), default=0),
                       "sweeps": (data / "sweeps").is_dir()}  # fmt: skip
    diff = [f"{k} = {have.get(k)} (asked: {v})" for k, v in want.items() if have.get(k) != v]
    if diff:
        made_by = next(
            (f" (the data of `--preset {n}`)" for n, c in PRESETS.items() if c().data_key() == have), ""
        )
        raise DemoError(
            f"{data}: simulated with {', '.join(diff)}{made_by}; use another --work-dir for this configuration"
        )


#: measured cost of one sim-small training step of batch 2 on one CPU core, two trainings side by
#: side on 2 cores: stage 1 0.70-0.91 s/step, stage 2 1.02-1.22 (two runs), weighted by the demo's
#: 4,800 + 1,800 steps 0.89 (benchmarks/README.md "Training cost", 2026-12-17, AMD EPYC)
TRAIN_S_PER_STEP = 0.9
#: the step's cost with 5 aggregated sweeps, the visibility raster and its evidence, against one
#: sweep: 200 + 200 steps of BeyondSight side by side on 160 nuscenes-mix scenes, stage 1 0.696 vs
#: 0.596 s/step, stage 2 0.732 vs 0.680 (2026-12-17, Intel Xeon, 2 cores; docs/experiments.md)
RICH_INPUT_COST = 1.15
#: longer than this, the demo trains only when asked (``--allow-training`` or ``--retrain``)
MAX_UNASKED_TRAINING_S = 30 * 60


def training_estimate(data: Path, version: str, cfg: DemoConfig, n_jobs: int) -> tuple[int, float]:
    """(steps per model, wall seconds for ``n_jobs`` models) of the demo's schedule on this data,
    from `TRAIN_S_PER_STEP` and the trainings that run side by side."""
    splits = json.loads((data / SIM_VERSION / "splits.json").read_text())
    scenes = {r["name"]: r["nbr_samples"] for r in json.loads((data / version / "scene.json").read_text())}
    frames = sum(scenes.get(n, cfg.n_keyframes) for n in splits.get("train", []))
    per_epoch = max(1, -(-frames // max(cfg.batch_size, 1)))
    stages = [max(1, round(e * per_epoch)) for e in (cfg.stage1_epochs, cfg.stage2_epochs)]
    steps = sum(stages if cfg.max_steps is None else [min(n, cfg.max_steps) for n in stages])
    side = max(1, min(cfg.parallel, os.cpu_count() or 1, n_jobs))
    per_step = TRAIN_S_PER_STEP * (RICH_INPUT_COST if cfg.lidar_sweeps > 1 or cfg.visibility else 1.0)
    return steps, steps * per_step * -(-n_jobs // side)


#: what the demo writes, measured on the large preset's data (2026-12-24, 160 scenes, 5 sweeps): a
#: 32-beam LiDAR cast as ``.pcd.bin`` 530-560 KB (17 GB for 31,360 casts), both versions' tables
#: 4 MB a scene (637 MB), and a results file 1.3 KB a box with its six forecast modes (538-617 MB for
#: 1,600 samples of 300 boxes)
LIDAR_CAST_BYTES = 560_000
TABLE_BYTES_PER_SCENE = 4_000_000
RESULT_BYTES_PER_BOX = 1_300


def disk_estimate(cfg: DemoConfig, simulated: bool = False) -> tuple[int, int]:
    """(bytes of simulated data, bytes of results files) the demo writes under its work dir; no
    data bytes where ``simulated`` (the data is there already)."""
    from .model.config import preset
    from .sim.scene import SimConfig
    from .sim.simulate import train_scene_count

    per_keyframe = SimConfig().steps_per_keyframe if cfg.lidar_sweeps > 1 else 1
    casts = cfg.scenes * ((cfg.n_keyframes - 1) * per_keyframe + 1)
    data = 0 if simulated else casts * LIDAR_CAST_BYTES + cfg.scenes * TABLE_BYTES_PER_SCENE
    val_samples = (cfg.scenes - train_scene_count(cfg.scenes)) * cfg.n_keyframes
    boxes = cfg.num_decode if cfg.num_decode is not None else preset("sim-small").num_decode  # the rows' own
    rows = len(MODELS) + len(cfg.ablations)
    return data, rows * val_samples * boxes * RESULT_BYTES_PER_BOX


def check_disk(work: Path, cfg: DemoConfig, simulated: bool) -> None:
    """Refuse to start on a disk that cannot hold what the demo writes, rather than fail minutes in.
    Results files already in ``work`` count as free: a rerun replaces them."""
    data, results = disk_estimate(cfg, simulated)
    on = next(p for p in (work, *work.parents) if p.exists())  # the work dir may not exist yet
    free = shutil.disk_usage(on).free + sum(p.stat().st_size for p in work.glob("*/results.json"))
    if free < data + results:
        parts = ([f"{data / 1e9:.1f} GB of simulated LiDAR and tables"] if data else []) + [
            f"{results / 1e9:.1f} GB of results files"
        ]
        raise DemoError(f"demo: {work} has {free / 1e9:.1f} GB free, the demo writes about "
                        f"{(data + results) / 1e9:.1f} GB there ({' and '.join(parts)}); free some space "
                        f"or use another --work-dir")  # fmt: skip


def demo(
    work_dir: str | os.PathLike[str],
    cfg: DemoConfig | None = None,
    retrain: bool = False,
    log=print,
    allow_training: bool = False,
) -> Path:
    """Run the whole chain into ``work_dir``; returns the report path. Training that would take
    longer than `MAX_UNASKED_TRAINING_S` raises `DemoError` unless ``retrain`` or ``allow_training``."""
    from .core.io import write_json_atomic
    from .eval.evaluate import json_safe
    from .eval.export_gt import export_gt
    from .eval.planning import evaluate_constant_velocity
    from .permanence.extend import extend, format_stats
    from .permanence.tolerance_fit import fit_tolerance_pairs, format_coefficients, write_tolerance
    from .permanence.validate import format_quality, tolerance_pairs, validate
    from .sim.population import TRAFFIC_PRESETS
    from .sim.simulate import SimConfig, simulate
    from .viz.report import NAMES, write_report
    from .viz.scene import plot_scene
    from .viz.stats import error_growth, occlusion_stats, retention_curves

    cfg = cfg or DemoConfig()
    if (
        cfg.traffic not in TRAFFIC_PRESETS
        or cfg.lidar_sweeps < 1
        or cfg.scenes < 2
        or (cfg.hidden_score not in HIDDEN_SCORES)
        or not (cfg.num_decode is None or 1 <= cfg.num_decode <= MAX_BOXES_PER_SAMPLE)
    ):
        raise DemoError(f"demo: traffic {cfg.traffic!r} (one of {sorted(TRAFFIC_PRESETS)}), lidar_sweeps "
                        f"{cfg.lidar_sweeps} (>= 1), scenes {cfg.scenes} (>= 2: a train and a val split), "
                        f"hidden_score {cfg.hidden_score!r} (one of {', '.join(HIDDEN_SCORES)}), num_decode "
                        f"{cfg.num_decode} (None or 1-{MAX_BOXES_PER_SAMPLE})")  # fmt: skip
    work = Path(work_dir)
    data = work / "data"
    check_disk(work, cfg, simulated=(data / SIM_VERSION / "sim_stats.json").exists())
    work.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    def timed(name, fn):
        log(f"[demo] {name} ...")
        out = _timed(timings, name, fn)
        log(f"[demo] {name}: {timings[name]:.1f} s")
        return out

    if not (data / SIM_VERSION / "sim_stats.json").exists():
        sim_cfg = replace(SimConfig(), n_keyframes=cfg.n_keyframes, lidar_sweeps=cfg.lidar_sweeps > 1,
                          traffic=TRAFFIC_PRESETS[cfg.traffic])  # fmt: skip
        timed(
            "simulate",
            lambda: simulate(
                data, scenes=cfg.scenes, seed=cfg.seed, config=sim_cfg, overwrite=True, progress=True
            ),
        )
        write_json_atomic(data / DATA_KEY_FILE, cfg.data_key(), indent=1)
    check_data_key(data, cfg)
    if not (data / PERM_VERSION / "stats.json").exists():
        timed("extend", lambda: extend(data, SIM_VERSION, progress=True))
    perm_stats = json.loads((data / PERM_VERSION / "stats.json").read_text())
    log(format_stats(perm_stats))
    quality = timed("validate", lambda: validate(data, SIM_VERSION))
    log(format_quality(quality))
    pairs = timed("fit-tolerance pairs", lambda: tolerance_pairs(data, SIM_VERSION, progress=True))
    tol = timed("fit-tolerance", lambda: fit_tolerance_pairs(pairs))
    write_tolerance(tol, work / "tolerance.json")
    figs = work / "figures"
    figs.mkdir(exist_ok=True)
    error_growth(pairs.t, pairs.v, pairs.a, pairs.group, pairs.error, tol, figs / "error_growth.png")
    log(format_coefficients(tol))
    gt = timed("export-gt", lambda: export_gt(data, PERM_VERSION, "val"))

    runs = list(MODELS) + [(f"ablation-{a}", a, PERM_VERSION) for a in cfg.ablations]
    sources: dict[str, str] = {}
    jobs, plan = [], []
    for name, ablation, version in runs:
        out_dir = work / name
        ckpt = out_dir / "model.pt"
        committed = cfg.checkpoint_dir(name) / "model.pt"
        fit = None
        if not ckpt.exists() and not retrain and committed.exists():
            fit = checkpoint_fit(committed, cfg, data, version, ablation)
        if ckpt.exists():
            sources[name] = (out_dir / "source.txt").read_text().strip() if (out_dir / "source.txt").exists() else (
                "trained earlier in this work dir")  # fmt: skip
        elif fit is not None and fit.ok:
            out_dir.mkdir(parents=True, exist_ok=True)
            shutil.copy(committed, ckpt)
            sources[name] = (
                f"committed checkpoint {committed.relative_to(CHECKPOINTS.parent)}, for {fit.reason}"
            )
            (out_dir / "source.txt").write_text(sources[name] + "\n")
            log(f"[demo] {name}: {sources[name]}")
        else:
            if retrain:
                why = "--retrain"
            elif fit is None:
                why = "no committed checkpoint"
            else:
                why = f"the committed checkpoint does not fit: {fit.reason}"
            jobs.append((str(data), version, str(out_dir), cfg.train_config(ablation)))
            plan.append((name, why))
            sources[name] = f"trained in this run ({why})"
    if jobs:
        steps, seconds = training_estimate(data, version, cfg, len(jobs))
        lines = [f"[demo] will train {len(jobs)} model(s), {steps:,} steps each: about {seconds / 60:.0f} min "
                 f"at {TRAIN_S_PER_STEP} s/step, {min(cfg.parallel, os.cpu_count() or 1, len(jobs))} side by side"]  # fmt: skip
        lines += [f"[demo]   {name}: {why}" for name, why in plan]
        for line in lines:
            log(line)
        if seconds > MAX_UNASKED_TRAINING_S and not (retrain or allow_training):
            raise DemoError(
                f"training would take about {seconds / 60:.0f} min ({'; '.join(f'{n}: {w}' for n, w in plan)}); "
                "rerun with --allow-training to train, or --retrain to retrain every model"
            )
        for _, _, out_dir, _ in jobs:
            Path(out_dir, "source.txt").unlink(missing_ok=True)
        timed(f"train {len(jobs)} models", lambda: _run_pool(_train_job, jobs, cfg.parallel))
    # scoring is single-threaded per model: one model per core
    inputs_key = _scoring_inputs_key(gt, tol)
    score_jobs = [(name, str(work / name), str(data), gt, tol, inputs_key, cfg.decode_of(ablation))
                  for name, ablation, _ in runs]  # fmt: skip
    scored = timed(
        f"score {len(runs)} models",
        lambda: _run_pool(_score_job, score_jobs, min(cfg.parallel, os.cpu_count() or 1)),
    )
    metrics: dict[str, dict] = {}
    bounds: dict[str, dict] = {}
    for (name, _, _), (m, b, t) in zip(runs, scored, strict=True):
        metrics[name], bounds[name] = m, b
        for step, seconds in t.items():
            timings[step] = seconds
            log(f"[demo] {step}: {seconds:.1f} s")

    boot = timed("bootstrap", lambda: _bootstrap(work, [n for n, _, _ in runs], gt, tol, inputs_key, cfg))
    # the planner every model must beat: go on at the odometry (eval.planning.constant_velocity_plans)
    references = json_safe({"constant-velocity": {"planning": evaluate_constant_velocity(gt)}})
    write_json_atomic(work / "planning_reference.json", references, indent=1)

    occlusion_stats(data, PERM_VERSION, figs / "occlusion_stats.png")
    retention_curves(
        {n: b["retention"] for n, b in bounds.items()},
        NAMES,
        figs / "retention.png",
        [n for n, _, _ in MODELS],
    )
    val_scenes = json.loads((data / SIM_VERSION / "splits.json").read_text()).get("val", [])
    val_scene = val_scenes[0]
    plot_scene(
        data,
        PERM_VERSION,
        val_scene,
        figs / "scene.png",
        frames=f"0:{cfg.n_keyframes}:{max(cfg.n_keyframes // 4, 1)}",
    )
    timings["total"] = time.perf_counter() - t_all
    n_val = len(val_scenes)
    lidar = ("one 32-beam LiDAR sweep per keyframe" if cfg.lidar_sweeps == 1 else
             f"a 32-beam LiDAR at 10 Hz, the last {cfg.lidar_sweeps} sweeps aggregated per keyframe")  # fmt: skip
    extras = (
        [f"the {cfg.traffic} class mix"]
        + ["a visibility raster"] * cfg.visibility
        + ["augmentation"] * cfg.augment
        + ["boxes called hidden scored by class confidence alone"] * (cfg.hidden_score == "class")
        + ["a box per (query, class) pair"] * cfg.per_class_decode
        + [f"{cfg.num_decode} boxes per sample"] * (cfg.num_decode is not None)
    )
    data_note = (f"the embedded simulator, one seed ({cfg.seed}), {cfg.scenes} scenes of {cfg.n_keyframes} keyframes at "
                 f"2 Hz, {lidar} (radar: point counts only), no cameras, {', '.join(extras)}; val: {n_val} scenes, "
                 f"{len(gt['samples'])} samples; LiDAR sim-small models trained on 2 CPU cores")  # fmt: skip
    report = write_report(
        work, perm_stats, quality, tol, metrics, sources, timings, gt, bounds, references, data_note, boot
    )
    log(f"[demo] report: {report} ({timings['total'] / 60:.1f} min)")
    return report


def _annotations_file(data: str | os.PathLike[str], version: str) -> tuple[str, int, int]:
    """(path, size, mtime) of a version's ``sample_annotation.json``: the cache key of its hashes."""
    path = Path(data) / version / "sample_annotation.json"
    st = path.stat()
    return str(path.resolve()), st.st_size, st.st_mtime_ns


def annotations_sha1(data: str | os.PathLike[str], version: str) -> str:
    """SHA-1 of a version's ``sample_annotation.json``: which labels a model was trained on."""
    return _file_sha1(*_annotations_file(data, version))


@lru_cache(maxsize=8)
def _file_sha1(path: str, size: int, mtime_ns: int) -> str:
    """Hashed once per file version (size and mtime are part of the key): two models share a version."""
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def annotations_fingerprint(data: str | os.PathLike[str], version: str) -> dict:
    """`nuscenes.fingerprint` of a version's ``sample_annotation.json`` (cached per file version)."""
    return _file_fingerprint(*_annotations_file(data, version))


@lru_cache(maxsize=8)
def _file_fingerprint(path: str, size: int, mtime_ns: int) -> dict:
    from .nuscenes.fingerprint import fingerprint_file

    return fingerprint_file(path)


def checkpoint_meta(cfg: DemoConfig, data: str | os.PathLike[str], version: str, train_config: dict) -> dict:
    """What `checkpoint_fit` checks before the demo uses a committed checkpoint: the data's key (what
    defines it: simulator seed, scenes, keyframes, version; and its annotations' fingerprint), the
    model code and the training config."""
    from .model.config import MODEL_REVISION

    return cfg.data_key() | {
        "model_revision": MODEL_REVISION,
        "version": version,
        "annotations_sha1": annotations_sha1(data, version),
        "annotations_fingerprint": annotations_fingerprint(data, version),
        "train_config": train_config,
    }


@dataclass(frozen=True)
class CheckpointFit:
    """Whether a committed checkpoint serves the demo's data, code and schedule, and why (one line)."""

    ok: bool
    reason: str


def checkpoint_fit(
    checkpoint: Path, cfg: DemoConfig, data: Path, version: str, ablation: str = "beyondsight"
) -> CheckpointFit:
    """A committed checkpoint is used only for the data it was trained on (seed, scene count,
    keyframes and the annotations: byte for byte, or equal up to float noise between CPUs by
    `nuscenes.fingerprint`), for the model code it was trained with (`MODEL_REVISION`) and for the
    demo's training schedule and model overrides."""
    from .model.config import MODEL_REVISION
    from .nuscenes.fingerprint import ATOL, mismatch

    meta_path = checkpoint.with_name("meta.json")
    if not meta_path.exists():
        return CheckpointFit(False, f"no {meta_path.name} beside it")
    m = json.loads(meta_path.read_text())
    tc = m.get("train_config", {})
    schedule = (
        cfg.stage1_epochs,
        cfg.stage2_epochs,
        cfg.batch_size,
        cfg.max_steps,
        cfg.overrides_for(ablation),
        cfg.augment,
        tuple(cfg.encoder_lr_mult),
    )
    keys = ("stage1_epochs", "stage2_epochs", "batch_size", "max_steps", "model_overrides")
    encoder = (tc.get("backbone_mult_stage1", 0.5), tc.get("backbone_mult_stage2", 0.1))  # older: defaults
    trained = (*(tc.get(k) for k in keys), tc.get("augment", False), encoder)
    if trained != schedule:
        return CheckpointFit(False, "trained with another schedule or model overrides")
    made_for = {"traffic": "default", "sweeps": False} | m  # checkpoints from before those options
    for key, value in cfg.data_key().items():
        if made_for.get(key) != value:
            return CheckpointFit(False, f"made for {key} = {made_for.get(key)}, the demo has {value}")
    if m.get("model_revision") != MODEL_REVISION:
        return CheckpointFit(False, f"model code revision {m.get('model_revision')}, now {MODEL_REVISION}")
    sha = annotations_sha1(data, version)
    if m.get("annotations_sha1") == sha:
        return CheckpointFit(True, f"the annotations it was made for (SHA-1 {sha[:12]})")
    reference = m.get("annotations_fingerprint")
    if reference is None:
        return CheckpointFit(
            False, f"other annotations (SHA-1 {sha[:12]}, made for {str(m.get('annotations_sha1'))[:12]})"
        )
    why = mismatch(annotations_fingerprint(data, version), reference)
    if why is not None:
        return CheckpointFit(False, f"other annotations: {why}")
    return CheckpointFit(
        True,
        f"annotations equal up to {ATOL:g} per float to those it was made for (SHA-1 "
        f"{str(m.get('annotations_sha1'))[:12]}; here {sha[:12]}: float noise between CPUs)",
    )


def export_demo_checkpoint(
    name: str, data: str | os.PathLike[str], trained: str | os.PathLike[str], cfg: DemoConfig | None = None
) -> Path:
    """Commit-ready copy of a demo model trained by `beyondsight train` (fp16, with `checkpoint_meta`
    of the demo configuration ``cfg`` that the data was simulated for, into its `checkpoint_dir`;
    default `DemoConfig()`)."""
    from .train.loop import export_checkpoint

    version = {n: v for n, _, v in MODELS}.get(name, PERM_VERSION)
    train_config = json.loads((Path(trained).parent / "train_config.json").read_text())
    cfg = cfg or DemoConfig()
    meta = checkpoint_meta(cfg, data, version, train_config)
    return export_checkpoint(trained, cfg.checkpoint_dir(name) / "model.pt", meta)
