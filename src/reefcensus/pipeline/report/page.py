"""``report.html``: the page, made of the report's sections in order, and ``pipeline.toml``
beside it (see ``docs/architecture.md``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from reefcensus.fileio import write_text
from reefcensus.pipeline.report.html import SORT_SCRIPT, esc

if TYPE_CHECKING:
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.report.context import ReportContext
    from reefcensus.pipeline.report.section import Section

STYLE = """body{font-family:system-ui,sans-serif;max-width:62em;margin:auto;padding:0 0.8em;
line-height:1.45}
p,li,figcaption,dd{overflow-wrap:anywhere}
h2{border-bottom:1px solid #ddd;margin-top:1.6em}
.scroll{overflow-x:auto;max-width:100%;margin:0.4em 0}
table{border-collapse:collapse;font-size:0.92em}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:left;vertical-align:top}
td.n{text-align:right;white-space:nowrap}
figure{display:inline-block;vertical-align:top;margin:0.6em 0.5em 0.6em 0;width:29em;
max-width:100%}
figure img{width:100%;height:auto;border:1px solid #eee}
figcaption{font-size:0.9em;color:#333}
pre{overflow-x:auto;background:#f6f6f6;padding:0.6em;font-size:0.85em}
.caveat{background:#fff8e5}
.quote{background:#eef6ee;padding:0.4em 0.6em}
.hint{font-size:0.85em;color:#555;margin:0.2em 0}
th[tabindex]{cursor:pointer}
@media (max-width:40em){table.stack,table.stack tbody,table.stack tr,table.stack td{
display:block}
table.stack thead{display:none}
table.stack tr{border:1px solid #ccc;margin:0 0 0.5em;padding:0.2em 0}
table.stack td{border:none;padding:1px 7px;text-align:left;white-space:normal}
table.stack td::before{content:attr(data-label) ": ";font-weight:600}}"""


@dataclass(frozen=True)
class ReportResult:
    path: Path  # report.html
    #: what the sections add to the report stage's record (validation, abundance, ...)
    record: dict[str, Any] = field(default_factory=dict)


def write_report(ctx: ReportContext, sections: Sequence[Section] | None = None) -> ReportResult:
    """``report.html`` (and ``pipeline.toml``) in the run folder ``ctx.out``, made of
    ``sections`` (default: :data:`reefcensus.pipeline.report.sections.SECTIONS`)."""
    if sections is None:
        from reefcensus.pipeline.report.sections import SECTIONS

        sections = SECTIONS
    write_text(ctx.out / "pipeline.toml", pipeline_toml(ctx.config, ctx.base))
    body = []
    for section in sections:
        html = section.render(ctx)
        if html is None:
            continue
        if section.title:
            html = f"<h2 id='{esc(section.name)}'>{esc(section.title)}</h2>{html}"
        body.append(html)
    record: dict[str, Any] = {}
    for section in sections:
        if section.record is not None:
            record.update(section.record(ctx))
    name = esc(ctx.survey.name)
    page = (
        '<!doctype html><html lang="en"><head><meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        # no favicon: a browser would ask the server for /favicon.ico and log a 404
        '<link rel="icon" href="data:,">\n'
        f"<title>reefcensus report: {name}</title>\n<style>{STYLE}</style>\n"
        f"</head><body><h1>{name}</h1>\n"
        + "\n".join(body)
        + (f"\n<script>{SORT_SCRIPT}</script>" if "class='sortable'" in "".join(body) else "")
        + "\n</body></html>\n"
    )
    path = ctx.out / "report.html"
    write_text(path, page)
    return ReportResult(path, record)


def pipeline_toml(config: PipelineConfig, base: Path | None) -> str:
    """The run's settings as a ``pipeline.toml`` that ``reefcensus run --config`` reads back
    from any folder (every file by its absolute path; unset values left out; a section
    switched off noted as a comment)."""
    import tomli_w

    def clean(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items() if x is not None}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    settings = config.model_dump(mode="json")
    doc = clean(settings)
    for section, key, rel in (
        ("detections", "path", base),  # relative to the pipeline config's folder
        ("aggregate", "verdicts", base),
        ("detections", "checkpoint", None),  # a file relative to where the run was started
        ("segment", "checkpoint", None),
    ):
        v = (doc.get(section) or {}).get(key)
        if v is None or Path(v).is_absolute():
            continue
        p = Path(v) if rel is None else rel / v
        if rel is not None or p.is_file():  # a checkpoint's bundled name stays a name
            doc[section][key] = str(p.resolve())
    off = [k for k, v in settings.items() if v is None]
    head = "".join(
        f"# [{k}] was switched off in this run (in the Python API: {k}=None)\n" for k in off
    )
    return head + tomli_w.dumps(doc)
