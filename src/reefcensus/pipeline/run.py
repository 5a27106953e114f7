"""``reefcensus run SURVEY.toml [--config pipeline.toml] -o OUT``: the runner (the settings
are :mod:`reefcensus.pipeline.config`).

The stages are the list ``STAGES`` in :mod:`reefcensus.pipeline.stages`, one module each
(``detections``, ``localise``, ``confirm``, ``aggregate``, ``quadrats``, ``complexity``,
``sdm``, ``segment``, ``export``, ``report``).  :func:`run_stages` runs them in order; each
writes its outputs atomically and a completion record with its fingerprint in ``OUT/.state``,
so a run interrupted at any point, even by ``kill -9``, continues where it stopped and
produces the same outputs, and a run after a change of settings or inputs recomputes exactly
the stages it affects (see ``docs/architecture.md``).

``run.json`` holds the config, package versions, seeds, timings and, for every stage, rows
in, out and rejected (with reasons in the stage's rejected table).
"""

from __future__ import annotations

import json
import shutil
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from rich.markup import escape

from reefcensus.errors import ReefcensusError
from reefcensus.fileio import write_text
from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.lock import locks_run_folder
from reefcensus.pipeline.stage import Context, Stage, file_fingerprint, hash_json
from reefcensus.progress import heartbeat, say


def _versions() -> dict[str, str]:
    out = {}
    for pkg in (
        "reefcensus",
        "numpy",
        "pandas",
        "geopandas",
        "rasterio",
        "pyproj",
        "trimesh",
        "embreex",
        "scipy",
        "scikit-learn",
        "python-igraph",
        "elapid",
        "dask",
        "torch",
        "torchvision",
        "pycocotools",
    ):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "not installed"
    return out


@locks_run_folder  # one run per output folder at a time (kill -9 leaves no stale lock)
def run_pipeline(
    survey_toml: str | Path,
    out_dir: str | Path,
    config: PipelineConfig,
    *,
    config_dir: Path | None = None,
    show_progress: bool = True,
    stages: list[Stage] | None = None,
) -> dict:
    """Run (or resume) the pipeline; returns the run record also written to ``run.json``.

    Each stage (``pipeline/stages/``) is resumed only when its fingerprint (settings, input
    files, upstream stages) matches its completion record; otherwise it and everything
    downstream is recomputed (see :mod:`reefcensus.pipeline.stage`).  ``stages``: the
    stages to run, in order (default ``STAGES``; e.g. with a stage of one's own added)."""
    from reefcensus import __version__
    from reefcensus.pipeline.checks import check_config
    from reefcensus.pipeline.stage import survey_fingerprint
    from reefcensus.pipeline.stages import STAGES
    from reefcensus.pipeline.stages.report import VALIDATION_KEYS
    from reefcensus.survey import load_survey
    from reefcensus.survey.checks import check_survey, raise_first_error

    out = Path(out_dir)
    survey = load_survey(survey_toml)  # a survey that cannot be read leaves no folder behind
    findings = check_survey(survey, output_dir=out)  # units, signs, offsets: before stage 1
    raise_first_error(findings, survey_toml)
    settings = check_config(
        config, survey, base=config_dir or Path(survey_toml).parent, state=out / ".state"
    )
    raise_first_error(settings, None)  # the error names the pipeline.toml key
    findings += settings
    out.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {
        "survey": str(survey_toml),
        "config": config.model_dump(mode="json"),
        "versions": _versions(),
        "seed": config.seed,
        "stages": {},
        "notes": [],  # every fallback and skip, as {"stage", "note"}
    }
    for f in findings:  # the survey's warnings, said once and listed in the report
        say(f"\\[survey] warning: {escape(f.message)}", enabled=show_progress)
        record["notes"].append({"stage": "survey", "note": f"warning: {f.message}"})
    ctx = Context(
        out=out,
        survey=survey,
        survey_toml=Path(survey_toml),
        config=config,
        base=config_dir or Path(survey_toml).parent,
        record=record,
        show_progress=show_progress,
    )
    survey_fp = survey_fingerprint(Path(survey_toml), survey)
    run_stages(STAGES if stages is None else stages, ctx, survey_fp=survey_fp, version=__version__)
    report = record["stages"].get("report", {})
    record.update({k: report[k] for k in VALIDATION_KEYS if k in report})
    record["summary"] = record["stages"].get("aggregate", {}).get("by_label", {})
    write_text(out / "run.json", json.dumps(record, indent=2, default=str))
    return record


def run_stages(stages: list[Stage], ctx: Context, *, survey_fp: str, version: str) -> None:
    """Run (or resume) ``stages`` in order; each stage's record goes into
    ``ctx.record["stages"]``, with ``fingerprint``, ``resumed`` and, when an earlier
    record did not match, ``recomputed`` (what changed)."""
    state = ctx.out / ".state"
    state.mkdir(parents=True, exist_ok=True)
    ctx.stages = tuple(stages)
    fps: dict[str, str] = {}
    for k, stage in enumerate(stages):
        record_path = state / f"{stage.name}.json"
        if not stage.enabled(ctx.config):  # a stage switched off leaves nothing behind
            _remove(ctx.out, stage, record_path)
            continue
        ctx.work = state / stage.name
        parts = {
            "version": version,
            "config": hash_json(stage.config(ctx.config)),
            "survey": survey_fp,
            "inputs": hash_json({str(p): file_fingerprint(Path(p)) for p in stage.inputs(ctx)}),
            "upstream": {u: fps[u] for u in _upstream(stage, fps)},
        }
        fp = hash_json(parts)
        fps[stage.name] = fp
        prior = _read_json(record_path)
        if prior is not None and prior.get("fingerprint") == fp:
            missing = [o for o in prior.get("outputs", []) if not (ctx.out / o).exists()]
            if not missing:
                ctx.record["stages"][stage.name] = {**prior, "resumed": True}
                say(f"\\[{stage.name}] already done (resumed)", enabled=ctx.show_progress)
                _notes(ctx, stage.name, prior)
                continue
            why = f"outputs missing: {', '.join(missing)}"
        elif prior is not None:
            why = _what_changed(prior.get("fingerprint_parts", {}), parts)
        else:
            why = None
        if why is not None:
            say(
                f"\\[{stage.name}] {escape(why)}: recomputing it and the stages after it",
                enabled=ctx.show_progress,
            )
        _remove(ctx.out, stage, record_path)
        if _open_work(ctx.work, fp) and why is None:
            say(
                f"\\[{stage.name}] units of an interrupted run with other settings or inputs "
                "discarded",
                enabled=ctx.show_progress,
            )
        say(f"\\[{stage.name}] ...", enabled=ctx.show_progress)
        t0 = time.perf_counter()
        running = f"[{stage.name}] running (stage {k + 1} of {len(stages)})"
        try:
            with heartbeat(running, enabled=ctx.show_progress):
                info = stage.run(ctx)
        except ReefcensusError as exc:
            raise ReefcensusError(f"stage {stage.name}: {exc}") from exc
        info["seconds"] = time.perf_counter() - t0
        info["outputs"] = [o for o in stage.outputs if (ctx.out / o).exists()]
        info["fingerprint"], info["fingerprint_parts"] = fp, parts
        if why is not None:
            info["recomputed"] = why
        shutil.rmtree(ctx.work / "scratch", ignore_errors=True)
        write_text(record_path, json.dumps(info, default=str))
        if "skipped" in info:
            say(f"\\[{stage.name}] skipped: {escape(info['skipped'])}", enabled=ctx.show_progress)
        else:
            say(f"\\[{stage.name}] done in {info['seconds']:.1f} s", enabled=ctx.show_progress)
        _notes(ctx, stage.name, info)
        ctx.record["stages"][stage.name] = {**info, "resumed": False}


def _upstream(stage: Stage, fps: dict[str, str]) -> list[str]:
    """The stages ``stage`` reads that ran before it: its ``upstream``, or all of them."""
    if stage.upstream_all:
        return list(fps)
    return [u for u in stage.upstream if u in fps]


def _notes(ctx: Context, name: str, info: dict) -> None:
    """Every decision a stage took for the user (a fallback, a skip): one line on stderr,
    and a row of ``run.json``'s ``notes`` (the report lists them)."""
    for note in info.get("notes", []):
        say(f"\\[{name}] note: {escape(note)}", enabled=ctx.show_progress)
    items = [
        *info.get("notes", []),
        *([f"skipped: {info['skipped']}"] if "skipped" in info else []),
    ]
    ctx.record.setdefault("notes", []).extend({"stage": name, "note": n} for n in items)


def _what_changed(old: dict, new: dict) -> str:
    if not old:
        return "its record has no fingerprint"
    if old.get("version") != new["version"]:
        return f"reefcensus version changed ({old.get('version')} -> {new['version']})"
    if old.get("config") != new["config"]:
        return "settings changed"
    if old.get("survey") != new["survey"]:
        return "survey files changed"
    if old.get("inputs") != new["inputs"]:
        return "input files changed"
    changed = sorted(
        set(old.get("upstream", {})) ^ set(new["upstream"])
        | {k for k, v in new["upstream"].items() if old.get("upstream", {}).get(k) != v}
    )
    return f"upstream stage(s) {', '.join(changed)} changed" if changed else "changed"


def _open_work(work: Path, fp: str) -> bool:
    """The stage's work folder, emptied unless it was made for this very fingerprint (then its
    finished units are reused).  True when units of another fingerprint were discarded."""
    tag = work / "fingerprint"
    if tag.exists() and tag.read_text() == fp:
        return False
    discarded = work.exists() and any(p.name != "fingerprint" for p in work.iterdir())
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    write_text(tag, fp)
    return discarded


def _remove(out: Path, stage: Stage, record_path: Path) -> None:
    record_path.unlink(missing_ok=True)  # first: a crash after this recomputes the stage
    for name in stage.outputs:
        (out / name).unlink(missing_ok=True)


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
