"""``skinfree benchmark``: the paper's comparison end to end on one dataset preset, resumable.

Stages: simulate the preset -> train every method on every garment (one model per garment, as in the
paper's protocol) -> predict the held-out clips -> ``skinfree evaluate`` -> report. Each unit of work
(one method on one garment, one method's predictions of one garment) is skipped when its output is already
complete (a training run made with other settings than asked is moved to ``METHOD.stale`` and trained again),
and the units run in ``jobs`` worker processes of one torch thread each, so a 2-core machine
trains two models at once. Folder::

    OUT/data/                     the simulated dataset (unless --data names one)
    OUT/models/GARMENT/METHOD/    a training run (ours, network ablations) or a trained baseline
    OUT/report/                   report.md, report.html, metrics.json, predictions/, plots/, images/
    OUT/results.json              every method's figures per garment (the format of docs/results/benchmark.json)
    OUT/summary.json              settings, seconds per unit, mean metrics per garment and method
"""

from __future__ import annotations

import hashlib
import logging
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from multiprocessing import get_context
from pathlib import Path

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_write_json, read_json

log = logging.getLogger("skinfree.benchmark")
# The stages are imported inside the functions that run them: the skinfree parser imports this module (for
# METHODS) on every command, and the spawned workers import only what their unit needs.


@dataclass(frozen=True)
class BenchMethod:
    """One row of the comparison: ``kind`` is ``train`` (our networks, with ``overrides`` of the training
    config) or ``baseline`` (a registered baseline called ``role``)."""

    name: str
    label: str
    kind: str
    role: str
    overrides: tuple[str, ...] = ()
    networks: int = 2  # image-transfer networks it trains (cost weight)


def _methods() -> dict[str, BenchMethod]:
    from skinfree.baselines.ablations import NETWORK_ABLATIONS
    from skinfree.baselines.registry import BASELINES

    ms = [BenchMethod("ours", "skinfree (ours)", "train", "ours")]
    ms += [BenchMethod(n, b.label, "baseline", n, networks=b.networks) for n, b in BASELINES.items()]
    labels = {"no_body_attn": "w/o Body Attn.", "resnet_encoder": "ResNet Encoder",
              "template_base": "w/o ridge base", "no_kernel": "w/o kernel (linear anchored ridge base)",
              "no_anchor": "w/o kernel or pixel anchor (plain ridge base)",
              "no_history": "w/o motion history (kernel on the current frame)",
              "no_anchor_gain": "anchor without gain", "anchor_gain_all": "anchor gain on every garment",
              "no_garment_bones": "ridge base on every body pixel (not the garment's bones)",
              "components_32": "ridge base on 32 components"}
    ms += [BenchMethod(k, labels.get(k, k), "train", "ours", tuple(v)) for k, v in NETWORK_ABLATIONS.items()]
    return {m.name: m for m in ms}


METHODS = _methods()
# the baselines that train image-transfer networks with the benchmark's training config
IMAGE_BASELINES = tuple(m.name for m in METHODS.values() if m.kind == "baseline" and m.networks)


@dataclass
class BenchmarkConfig:
    """Settings of one benchmark.

    Attributes:
        preset: dataset preset to simulate (ignored when ``data`` is given).
        data: an existing dataset folder to benchmark on instead of simulating one.
        methods: method names (see :data:`METHODS`); ``ours`` is always included.
        garments: garments (templates) to compare on (None: all of the dataset).
        train_config: training config of our networks and of the image baselines (YAML path or preset).
        iterations: optimiser steps of every image-transfer network (None: the config's).
        train_overrides: extra ``key=value`` overrides of that training config.
        baseline_overrides: ``NAME.key=value`` settings of the baselines (``lbs.steps=500``).
        fusion_overrides: ``fusion.key=value`` settings of our model's fusion (on the default preset and
            on each preset of the fusion ablation).
        fusion_ablation: also evaluate our model with fusion stages switched off (Table 4, right).
        images: side-by-side pictures in the report.
        skip_failed: benchmark without the clips whose simulation failed (named in ``results.json`` under
            ``failed_clips``) instead of refusing the dataset.
    """

    preset: str = "benchmark"
    data: str | None = None
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    garments: list[str] | None = None
    train_config: str = "cpu"
    iterations: int | None = 1200
    train_overrides: list[str] = field(default_factory=list)
    baseline_overrides: list[str] = field(default_factory=list)
    fusion_overrides: list[str] = field(default_factory=list)
    fusion_ablation: bool = True
    images: bool = True
    skip_failed: bool = False

    def validate(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise SkinfreeError(f"unknown benchmark method {unknown[0]!r} (available: {', '.join(METHODS)})")
        if "ours" not in self.methods:
            self.methods = ["ours", *self.methods]
        from skinfree.fusion.fuse import FusionConfig

        FusionConfig.from_spec(None, self.fusion_overrides)  # a bad fusion setting fails before any work
        if self.iterations is not None and self.iterations < 1:
            raise SkinfreeError("iterations must be >= 1")
        for o in self.baseline_overrides:
            name = o.split(".", 1)[0]
            if "." not in o or "=" not in o or name not in METHODS or METHODS[name].kind != "baseline":
                raise SkinfreeError(f"baseline setting {o!r} must read NAME.key=value with NAME one of "
                                    + ", ".join(n for n, m in METHODS.items() if m.kind == "baseline"))

    def baseline_settings(self, name: str) -> list[str]:
        return [o.split(".", 1)[1] for o in self.baseline_overrides if o.split(".", 1)[0] == name]

    def network_overrides(self) -> list[str]:
        its = [f"iterations={self.iterations}"] if self.iterations is not None else []
        return [*its, *self.train_overrides]


# ------------------------------------------------------------------------------------------ work units
def _worker_init(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)
    logging.getLogger("skinfree").setLevel(logging.WARNING)
    from skinfree._warp import init_warp

    init_warp()


def _train_unit(method: str, garment: str, data: str, out: str, cfg: BenchmarkConfig) -> float:
    """Train ``method`` on ``garment`` into ``out`` (or finish it); returns seconds spent."""
    t0 = time.perf_counter()
    m = METHODS[method]
    if m.kind == "train":
        from skinfree.train.run import train_run

        if _stale_settings(m, garment, Path(out), cfg):
            _set_aside(Path(out))
        resume = (Path(out) / "config.json").exists()
        train_run(out, data, cfg.train_config, _run_overrides(m, garment, cfg), resume=resume, modality="both",
                  quiet=True)
    else:
        from skinfree.baselines.registry import fit_baseline

        conf: dict = {}
        if m.role in IMAGE_BASELINES:
            conf = {"train_config": cfg.train_config, "train_overrides": cfg.network_overrides()}
        done = Path(out) / "baseline.json"
        before = done.stat().st_mtime_ns if done.exists() else None
        fit_baseline(m.role, data, garment, out, config=conf, overrides=cfg.baseline_settings(method),
                     progress=False)
        if before is not None and done.stat().st_mtime_ns == before:
            return 0.0  # a finished baseline kept as it was: its training minutes stay what they were
    return time.perf_counter() - t0


def _predict_unit(method: dict, data: str, report: str, clip_ids: list[str]) -> float:
    """Cache ``method``'s predictions of ``clip_ids`` under ``report``; returns seconds spent."""
    from skinfree.eval.methods import Method, cache_predictions

    t0 = time.perf_counter()
    cache_predictions(Method.from_json(method), data, report, clip_ids)
    return time.perf_counter() - t0


def fingerprint(folder: Path, fusion: str | None = None, fusion_overrides: list[str] | tuple[str, ...] = ()
                ) -> str | None:
    """Identity of a cached prediction's source (None while the model is unfinished): the trained model's
    weights and, for our runs, the settings of the fusion preset ``fusion``, so a retrained model or a
    changed fusion default (say, after an upgrade) has its predictions redone. A baseline's own file holds
    all it predicts with (an image baseline's fusion too)."""
    from skinfree.baselines.store import config_digest
    from skinfree.config import config_to_dict
    from skinfree.fusion.fuse import FusionConfig

    baseline = (folder / "baseline.json").exists()
    files = [folder / "baseline.json"] if baseline else [folder / "pos" / "state.json", folder / "nrm" / "state.json"]
    if not all(f.exists() for f in files):
        return None
    h = hashlib.sha1()
    for f in files:
        h.update(f.read_bytes())
    if not baseline:
        h.update(config_digest(config_to_dict(FusionConfig.from_spec(fusion, fusion_overrides))).encode())
    return h.hexdigest()[:16]


def _run_overrides(m: BenchMethod, garment: str, cfg: BenchmarkConfig) -> list[str]:
    return [*cfg.network_overrides(), *m.overrides, f"data.templates=[{garment}]"]


def _stale_settings(m: BenchMethod, garment: str, folder: Path, cfg: BenchmarkConfig, want=None) -> list[str]:
    """The settings in which the training run in ``folder`` differs from ``want`` (default: what the benchmark
    asks now), the iterations and the other resumable keys aside: a run with fewer steps is continued."""
    from skinfree.config import read_config
    from skinfree.train.config import TrainConfig, config_differences, make_train_config

    path = folder / "config.json"
    if not path.exists():
        return []
    want = want or make_train_config(cfg.train_config, _run_overrides(m, garment, cfg))
    return config_differences(read_config(TrainConfig, path), want)


def _set_aside(folder: Path) -> None:
    """Move a run trained with other settings to ``<folder>.stale`` (replacing an older one) so that it is
    neither reused nor lost to the retraining."""
    import shutil

    aside = folder.with_name(folder.name + ".stale")
    if aside.exists():
        shutil.rmtree(aside)
    folder.rename(aside)
    log.warning("%s was trained with other settings: moved to %s, training again", folder, aside)


def _is_trained(m: BenchMethod, garment: str, folder: Path, cfg: BenchmarkConfig) -> bool:
    """Whether both networks of a training run reached their iterations with the settings asked for now
    (baselines check themselves)."""
    if m.kind == "baseline":
        return False
    from skinfree.train.config import make_train_config

    want = make_train_config(cfg.train_config, _run_overrides(m, garment, cfg))
    if _stale_settings(m, garment, folder, cfg, want):
        return False
    for mod in ("pos", "nrm"):
        p = folder / mod / "state.json"
        if not p.exists() or int(read_json(p).get("step", 0)) < want.iterations:
            return False
    return True


# ------------------------------------------------------------------------------------------ runner
def run_benchmark(out: str | os.PathLike, cfg: BenchmarkConfig | None = None, *, jobs: int = 2,
                  threads: int | None = None, progress: bool = True) -> dict:
    """Run (or finish) the benchmark into ``out``; returns the summary written to ``OUT/summary.json``.

    ``jobs`` worker processes of ``threads`` torch threads each (default: the cores shared out). More
    threads than free cores makes torch's spinning thread pool very slow, so share a busy machine by jobs.
    """
    from skinfree.data.dataset import GarmentDataset
    from skinfree.eval.evaluate import summarize
    from skinfree.eval.methods import base_only_method, fusion_ablation_methods
    from skinfree.pipeline.evaluate import evaluate_and_report
    from skinfree.threads import default_threads, set_threads

    cfg = cfg or BenchmarkConfig()
    cfg.validate()
    if jobs < 1:
        raise SkinfreeError("jobs must be >= 1")
    if threads is not None and threads < 1:
        raise SkinfreeError(f"--threads must be >= 1, got {threads}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    logging.getLogger("skinfree").setLevel(logging.WARNING)
    t_start = time.perf_counter()
    summary_path = out / "summary.json"
    seconds: dict[str, float] = dict(read_json(summary_path).get("seconds", {})) if summary_path.exists() else {}

    data = _ground_truth(out, cfg, jobs, progress, seconds)
    ds = GarmentDataset(data)
    garments, failed = _check_garments(ds, cfg.garments or ds.template_names, cfg.skip_failed)
    if failed and progress:
        print(f"benchmarking without {len(failed)} clips whose simulation failed: {', '.join(failed)}")
    methods = [METHODS[n] for n in cfg.methods]
    folders = {(m.name, g): out / "models" / g / m.name for m in methods for g in garments}
    runner = _UnitRunner(out, cfg, seconds, jobs, threads or default_threads(jobs), progress)

    # 2. models
    runner.run(_training_units(methods, garments, folders, data, cfg), "training", _train_unit)

    # 3. predictions (cached; stale ones of a retrained model are dropped first)
    report = out / "report"
    eval_methods = _eval_methods(methods, garments, folders, cfg)
    ours = eval_methods[0] if eval_methods and eval_methods[0].kind == "ours" else None
    if ours is not None:  # what the networks add: our bases alone
        eval_methods.append(base_only_method(ours))
    all_methods = eval_methods + (fusion_ablation_methods(ours) if cfg.fusion_ablation and ours else [])
    test = {g: ds.clip_ids(split="test", template=g) for g in garments}
    runner.run(_prediction_units(all_methods, test, data, report), "predicting", _predict_unit)

    # 4. metrics and report (every prediction is cached by now); the evaluation runs in this process alone
    t0 = time.perf_counter()
    set_threads(threads)
    res, _ = evaluate_and_report(eval_methods, data, report, fusion_ablation=cfg.fusion_ablation, images=cfg.images,
                                 progress=progress, templates=list(garments))
    validation = None
    if all(ds.clip_ids(split="val", template=g) for g in garments):  # the same rows on the validation clips
        res_val, _ = evaluate_and_report(eval_methods, data, out / "report_val", images=False, progress=progress,
                                         templates=list(garments), split="val")
        validation = summarize(res_val, eval_methods)
    seconds["evaluate"] = time.perf_counter() - t0
    metrics = summarize(res, all_methods)
    summary = _save_summary(out, cfg, seconds, metrics, total=time.perf_counter() - t_start)
    write_results(out / "results.json", metrics, methods, seconds, all_methods, validation, failed)
    return summary


def _ground_truth(out: Path, cfg: BenchmarkConfig, jobs: int, progress: bool, seconds: dict[str, float]) -> Path:
    """Stage 1: the dataset folder, ``cfg.data`` or the preset simulated (or finished) into ``OUT/data``."""
    if cfg.data is not None:
        return Path(cfg.data)
    from skinfree.data.generate import generate

    data = out / "data"
    t0 = time.perf_counter()
    s = generate(cfg.preset, data, jobs=jobs, progress=progress)
    if s["failed"]:
        raise SkinfreeError(f"simulation failed for {', '.join(s['failed'])}: see {data}/clips/*.failed.json")
    seconds["simulate"] = seconds.get("simulate", 0.0) + time.perf_counter() - t0
    return data


def _check_garments(ds, garments: list[str], skip_failed: bool = False) -> tuple[list[str], dict[str, str]]:
    """``garments``, once each is a garment of dataset ``ds`` whose every planned clip is simulated or, with
    ``skip_failed``, failed; and {clip: why it failed} of the failed clips left out."""
    missing = sorted(set(garments) - set(ds.template_names))
    if missing:
        raise SkinfreeError(f"dataset {ds.root} has no garment {missing[0]!r} (it has {', '.join(ds.template_names)})")
    left_out: dict[str, str] = {}
    for g in garments:
        planned = [c for c, info in ds.planned_clips.items() if info["template"] == g]
        unfinished = sorted(set(planned) - set(ds.clip_ids(split=None, template=g)))
        failed = {c: read_json(ds.failed_path(c)).get("error", "") for c in unfinished if ds.failed_path(c).exists()}
        waiting = [c for c in unfinished if c not in failed]
        if waiting:
            raise SkinfreeError(f"{len(waiting)} of the {len(planned)} clips of {g!r} in {ds.root} are not "
                                f"simulated yet (e.g. {waiting[0]}); finish them with skinfree data generate")
        if failed and not skip_failed:
            first = next(iter(failed))
            raise SkinfreeError(f"{len(failed)} of the {len(planned)} clips of {g!r} in {ds.root} failed to "
                                f"simulate ({first}: {failed[first]}); --skip-failed benchmarks without them")
        left_out.update(failed)
    return list(garments), left_out


class _UnitRunner:
    """Runs units of work in ``jobs`` spawned worker processes of ``threads`` torch threads each, longest first,
    adding each unit's seconds to ``seconds`` and saving the summary as each one ends."""

    def __init__(self, out: Path, cfg: BenchmarkConfig, seconds: dict[str, float], jobs: int, threads: int,
                 progress: bool) -> None:
        self.out, self.cfg, self.seconds = out, cfg, seconds
        self.jobs, self.threads, self.progress = jobs, threads, progress

    def run(self, units: list[tuple[str, tuple, float]], desc: str, fn) -> None:
        """Call ``fn(*args)`` for each unit ``(key, args, weight)``; ``weight`` (rough seconds) paces the bar."""
        from tqdm import tqdm

        if not units:
            return
        bar = tqdm(total=sum(w for _, _, w in units), desc=desc, unit="", disable=not self.progress,
                   bar_format="{l_bar}{bar}| {elapsed}<{remaining} {postfix}", dynamic_ncols=True)
        units = sorted(units, key=lambda u: -u[2])  # longest first packs the workers best
        with ProcessPoolExecutor(self.jobs, mp_context=get_context("spawn"), initializer=_worker_init,
                                 initargs=(self.threads,)) as pool:
            pending = {pool.submit(fn, *args): (key, w) for key, args, w in units}
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        key, w = pending.pop(f)
                        try:
                            self.seconds[key] = self.seconds.get(key, 0.0) + f.result()
                        except SkinfreeError as e:
                            raise SkinfreeError(f"{key}: {e}") from None
                        bar.update(w)
                        bar.set_postfix_str(key)
                        _save_summary(self.out, self.cfg, self.seconds, None)
            except BaseException:
                for f in pending:
                    f.cancel()
                raise
        bar.close()


def _training_units(methods: list[BenchMethod], garments: list[str], folders: dict, data: Path,
                    cfg: BenchmarkConfig) -> list[tuple[str, tuple, float]]:
    """Stage 2's units: every method on every garment not trained yet with the settings asked for now."""
    units = []
    for m in methods:
        for g in garments:
            folder = folders[(m.name, g)]
            if m.kind == "train" and _is_trained(m, g, folder, cfg):
                continue
            done = m.kind == "baseline" and (folder / "baseline.json").exists()
            weight = 1 if done else 30 + 120 * m.networks  # rough seconds, to weight the bar
            units.append((f"train {g} {m.name}", (m.name, g, str(data), str(folder), cfg), weight))
    return units


def _eval_methods(methods: list[BenchMethod], garments: list[str], folders: dict, cfg: BenchmarkConfig) -> list:
    """The :class:`~skinfree.eval.methods.Method` of each benchmark method, one folder per garment; ours first."""
    from skinfree.eval.methods import Method

    out = []
    for m in methods:
        parts = {g: folders[(m.name, g)] for g in garments}
        kind = "ours" if m.kind == "train" else "baseline"
        out.append(Method(m.label, kind, parts[garments[0]], m.role, templates=list(garments), parts=parts,
                          fusion_overrides=list(cfg.fusion_overrides) if kind == "ours" else []))
    return out


def _prediction_units(all_methods: list, test: dict[str, list[str]], data: Path,
                      report: Path) -> list[tuple[str, tuple, float]]:
    """Stage 3's units: the test clips (``test``: garment -> clip ids) each method has no cached prediction of;
    a model whose fingerprint changed has its cached predictions removed first (``REPORT/fingerprints.json``)."""
    from skinfree.eval.methods import prediction_path, safe_label

    fp_path = report / "fingerprints.json"
    old_fp = read_json(fp_path) if fp_path.exists() else {}
    new_fp: dict[str, str | None] = dict(old_fp)  # other garments' entries stay
    units = []
    for m in all_methods:
        for g, clips in test.items():
            key = f"{m.label}|{g}"
            new_fp[key] = fingerprint(m.parts[g], m.fusion, m.fusion_overrides)
            if new_fp[key] is None:
                raise SkinfreeError(f"{m.parts[g]} is not a finished model")
            if old_fp.get(key) != new_fp[key]:
                for cid in clips:
                    prediction_path(report, m.label, cid).unlink(missing_ok=True)
            todo = [c for c in clips if not prediction_path(report, m.label, c).exists()]
            if todo:
                w = len(todo) * (20 if m.kind == "ours" or m.role in IMAGE_BASELINES else 1)
                units.append((f"predict {g} {safe_label(m.label)}", (m.to_json(), str(data), str(report), todo), w))
    atomic_write_json(fp_path, new_fp)
    return units


def write_results(path: Path, metrics: dict, methods: list[BenchMethod], seconds: dict,
                  all_methods: list | None = None, validation: dict | None = None,
                  failed_clips: dict[str, str] | None = None) -> dict:
    """The benchmark's figures in machine-readable form (copied to ``docs/results/benchmark.json``):
    ``{"command", "commit", "methods": {NAME: {GARMENT: {rmse_mm, hausdorff_mm, sted, inside_pct,
    normal_err_deg, wrinkle_ratio, train_minutes}}}}`` with NAME the ``--methods`` names; fusion-ablation rows are
    ``ours[PRESET]``, our bases alone ``base_only``; ``validation`` (the same form, the validation clips'
    metrics) under ``"validation"``; the clips left out because their simulation failed, with why, under
    ``"failed_clips"``."""
    import subprocess
    import sys

    names = {m.label: m.name for m in methods}
    for m in all_methods or []:
        if m.role.startswith("fusion:"):
            names[m.label] = f"ours[{m.role.split(':', 1)[1]}]"
        elif m.base_only:
            names[m.label] = "base_only"

    def table(by_garment: dict) -> dict:
        t: dict = {}
        for g, by_label in by_garment.items():
            for label, d in by_label.items():
                name = names.get(label, label)
                row = {k: d[k] for k in ("rmse_mm", "hausdorff_mm", "sted", "inside_pct", "normal_err_deg",
                                         "wrinkle_ratio") if k in d}
                secs = seconds.get(f"train {g} {name.split('[', 1)[0]}")
                row["train_minutes"] = None if secs is None else round(secs / 60, 2)
                t.setdefault(name, {})[g] = row
        return t
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).resolve().parent, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    doc = {"command": "skinfree " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("skinfree") else None,
           "commit": commit, "methods": table(metrics)}
    if validation is not None:
        doc["validation"] = table(validation)
    if failed_clips:
        doc["failed_clips"] = dict(failed_clips)
    atomic_write_json(path, doc)
    return doc


def _save_summary(out: Path, cfg: BenchmarkConfig, seconds: dict, metrics: dict | None,
                  total: float | None = None) -> dict:
    from skinfree.config import config_to_dict

    s = {"settings": config_to_dict(cfg), "seconds": {k: round(v, 1) for k, v in seconds.items()},
         "report": str(out / "report" / "report.md")}
    if metrics is not None:
        s["metrics"] = metrics
    if total is not None:
        s["seconds_this_call"] = round(total, 1)
    atomic_write_json(out / "summary.json", s)
    return s


def format_benchmark_summary(s: dict) -> str:
    """The benchmark summary as printed lines: mean figures per garment and method, and the report's path."""
    lines = []
    for g, ms in (s.get("metrics") or {}).items():
        for lab, d in ms.items():
            lines.append(f"{g:<8} {lab:<32} RMSE {d['rmse_mm']:7.2f} mm  Hausdorff {d['hausdorff_mm']:7.2f} mm  "
                         f"STED {d['sted']:.4f}  inside {d['inside_pct']:.2f}%")
    lines.append(f"report: {s['report']} (and report.html)")
    return "\n".join(lines)
