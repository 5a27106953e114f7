"""A pipeline stage, and the runner that owns resuming, fingerprints, scratch and progress.

A :class:`Stage` declares what its result depends on: its settings (``config``), files beyond
the survey (``inputs``), the stages whose outputs it reads (``upstream``) and the files it
writes (``outputs``).  Its fingerprint hashes all of that: the settings as JSON, every survey
file (the survey TOML and each file it names: content when at most 64 MiB, else size and
mtime; raw images by size and mtime), the extra inputs, the upstream fingerprints and the
package version.  The runner resumes a stage only when its completion record in
``OUT/.state`` carries the same fingerprint and its outputs are all there; otherwise it
removes the stage's old outputs and its work folder, recomputes it, and every stage
downstream follows because its upstream fingerprint changed.  Units of work (images,
detections) live in ``OUT/.state/<stage>/``, tagged with the fingerprint, so a changed unit
size can never mix old units with new ones.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd
from rich.markup import escape

from reefcensus.errors import ReefcensusError
from reefcensus.fileio import atomic_path, write_text
from reefcensus.progress import heartbeat, say

if TYPE_CHECKING:
    from reefcensus.pipeline.run import PipelineConfig
    from reefcensus.survey import Survey

#: files up to this size are fingerprinted by content, larger ones by size and mtime
HASH_CONTENT_MAX_BYTES = 64 * 2**20


@dataclass
class Context:
    """What a stage's ``run`` gets: the survey, the settings, the run folder and its own work
    folder (units and scratch, kept while its fingerprint holds)."""

    out: Path
    survey: Survey
    survey_toml: Path
    config: PipelineConfig
    base: Path  # relative paths in the pipeline config are relative to this
    record: dict[str, Any]
    show_progress: bool = True
    work: Path = field(default_factory=Path)

    def scratch(self) -> Path:
        """A folder for temporary files of this stage, removed when the stage succeeds."""
        path = self.work / "scratch"
        path.mkdir(parents=True, exist_ok=True)
        return path

    def write_parquet(self, df: pd.DataFrame, path: Path) -> Path:
        """Atomically, typed by its table's Arrow schema where the file name has one
        (:data:`reefcensus.report.schemas.RUN_FILES`)."""
        from reefcensus.report.schemas import RUN_FILES
        from reefcensus.report.writers import write_parquet

        return write_parquet(df, path, table=RUN_FILES.get(Path(path).name))

    def write_csv(self, df: pd.DataFrame, path: Path) -> Path:
        """Atomically; a rejected table with its documented columns."""
        from reefcensus.report.schemas import REJECTED_COLUMNS
        from reefcensus.report.writers import write_rejected

        if Path(path).name in REJECTED_COLUMNS:
            return write_rejected(df, path)
        with atomic_path(path) as tmp:
            pd.DataFrame(df).to_csv(tmp, index=False)
        return path


@dataclass(frozen=True, kw_only=True)
class Stage:
    """One step of the pipeline.  ``run(ctx)`` writes the stage's outputs (each atomically)
    into ``ctx.out`` and returns its record (rows in, out, rejected, ...)."""

    name: str
    run: Callable[[Context], dict]
    #: the settings its result depends on (JSON-able)
    config: Callable[[PipelineConfig], Any]
    #: stages whose outputs it reads (stages that are not enabled are left out)
    upstream: tuple[str, ...] = ()
    #: files in the run folder it writes; removed before it is recomputed
    outputs: tuple[str, ...] = ()
    #: files it reads beyond the survey's (e.g. a detections file, a checkpoint)
    inputs: Callable[[Context], Iterable[Path]] = lambda ctx: ()
    #: whether it runs at all with these settings
    enabled: Callable[[PipelineConfig], bool] = lambda cfg: True


def file_fingerprint(path: Path, *, by_content: bool = True) -> str:
    """sha256 of the content (files up to 64 MiB when ``by_content``), else size and mtime;
    ``missing`` for a file that is not there."""
    try:
        st = path.stat()
    except OSError:
        return "missing"
    if by_content and path.is_file() and st.st_size <= HASH_CONTENT_MAX_BYTES:
        h = hashlib.sha256()
        with path.open("rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        return "sha256:" + h.hexdigest()
    return f"size:{st.st_size}:mtime_ns:{st.st_mtime_ns}"


def survey_fingerprint(survey_toml: Path, survey: Survey) -> str:
    """The survey TOML, every file it names (by content up to 64 MiB) and every raw image
    (by size and mtime: a dive has 10^4 of them)."""
    toml = Path(survey_toml)
    named: set[Path] = set()

    def walk(v: Any) -> None:
        if isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            for x in v:
                walk(x)
        elif isinstance(v, str) and v:
            p = (toml.parent / v).resolve()
            try:
                if p.is_file():
                    named.add(p)
            except OSError:
                pass

    walk(tomllib.loads(toml.read_text(encoding="utf-8")))
    parts = {"survey.toml": file_fingerprint(toml)}
    parts.update({str(p): file_fingerprint(p) for p in sorted(named)})
    if len(survey.images) and "path" in survey.images:
        base = survey.image_directory or toml.parent
        h = hashlib.sha256()
        for rel in survey.images["path"].astype(str):
            p = Path(rel) if Path(rel).is_absolute() else base / rel
            h.update(f"{rel}={file_fingerprint(p, by_content=False)};".encode())
        parts["images"] = h.hexdigest()
    return _hash(parts)


def _hash(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def run_stages(stages: list[Stage], ctx: Context, *, survey_fp: str, version: str) -> None:
    """Run (or resume) ``stages`` in order; each stage's record goes into
    ``ctx.record["stages"]``, with ``fingerprint``, ``resumed`` and, when an earlier
    record did not match, ``recomputed`` (what changed)."""
    state = ctx.out / ".state"
    state.mkdir(parents=True, exist_ok=True)
    fps: dict[str, str] = {}
    for k, stage in enumerate(stages):
        record_path = state / f"{stage.name}.json"
        if not stage.enabled(ctx.config):  # a stage switched off leaves nothing behind
            _remove(ctx.out, stage, record_path)
            continue
        ctx.work = state / stage.name
        parts = {
            "version": version,
            "config": _hash(stage.config(ctx.config)),
            "survey": survey_fp,
            "inputs": _hash({str(p): file_fingerprint(Path(p)) for p in stage.inputs(ctx)}),
            "upstream": {u: fps[u] for u in stage.upstream if u in fps},
        }
        fp = _hash(parts)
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
