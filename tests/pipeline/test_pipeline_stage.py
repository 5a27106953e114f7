"""The pipeline runner on three small stages (issue 16, item 8): it resumes a stage only when
its fingerprint (settings, input files, upstream stages) matches, recomputes it and what
depends on it otherwise, and never mixes units of work made with another unit size."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from reefcensus.pipeline.config import PipelineConfig
from reefcensus.pipeline.run import run_stages
from reefcensus.pipeline.stage import Context, Stage


class Crash(Exception):
    """Stands for kill -9 in the middle of a stage."""


def toy_stages(data: Path, crash_after_units: list[int]) -> list[Stage]:
    def numbers(ctx: Context) -> dict:
        """Rows of ``data`` in units of ``localise.chunk_size``, each unit a part file."""
        rows = [int(x) for x in data.read_text().split()]
        n = ctx.config.localise.chunk_size
        units = [rows[i : i + n] for i in range(0, len(rows), n)]
        for k, unit in enumerate(units):
            part = ctx.work / f"part-{k:05d}.csv"
            if not part.exists():
                if crash_after_units and k == crash_after_units[0]:
                    crash_after_units.pop()
                    raise Crash
                ctx.write_csv(pd.DataFrame({"n": unit}), part)
        parts = sorted(ctx.work.glob("part-*.csv"))
        table = pd.concat([pd.read_csv(p) for p in parts], ignore_index=True)
        ctx.write_csv(table, ctx.out / "numbers.csv")
        return {"rows_in": len(rows), "rows_out": len(table), "rejected": 0}

    def total(ctx: Context) -> dict:
        t = pd.read_csv(ctx.out / "numbers.csv")["n"].sum() * ctx.config.aggregate.density_per_m2
        ctx.write_csv(pd.DataFrame({"total": [t]}), ctx.out / "total.csv")
        return {"total": float(t)}

    def other(ctx: Context) -> dict:
        ctx.write_csv(pd.DataFrame({"step": [ctx.config.complexity.step_m]}), ctx.out / "o.csv")
        return {}

    return [
        Stage(
            name="numbers",
            run=numbers,
            config=lambda cfg: cfg.localise.model_dump(mode="json"),
            inputs=lambda ctx: [data],
            outputs=("numbers.csv",),
        ),
        Stage(
            name="total",
            run=total,
            config=lambda cfg: cfg.aggregate.model_dump(mode="json"),
            upstream=("numbers",),
            outputs=("total.csv",),
        ),
        Stage(
            name="other",
            run=other,
            config=lambda cfg: cfg.complexity.model_dump(mode="json"),
            outputs=("o.csv",),
            enabled=lambda cfg: cfg.complexity.method == "area",
        ),
    ]


def run(
    out: Path, data: Path, crash_after: list[int] | None = None, *, say: bool = False, **cfg
) -> dict:
    config = PipelineConfig.model_validate(cfg)
    record: dict = {"stages": {}}
    ctx = Context(
        out=out,
        survey=None,  # type: ignore[arg-type]  (these stages read no survey)
        survey_toml=out / "survey.toml",
        config=config,
        base=out,
        record=record,
        show_progress=say,
    )
    run_stages(toy_stages(data, crash_after or []), ctx, survey_fp="s", version="1")
    return record["stages"]


def state(stages: dict) -> dict:
    return {k: (v["resumed"], v.get("recomputed")) for k, v in stages.items()}


def test_a_changed_unit_size_never_mixes_units(tmp_path):
    data = tmp_path / "data.txt"
    data.write_text(" ".join(map(str, range(28))))
    with pytest.raises(Crash):  # interrupted after three units of 4
        run(tmp_path, data, crash_after=[3], localise={"chunk_size": 4})
    assert len(list((tmp_path / ".state" / "numbers").glob("part-*"))) == 3
    stages = run(tmp_path, data, localise={"chunk_size": 2})  # resumed with units of 2
    assert sorted(pd.read_csv(tmp_path / "numbers.csv")["n"]) == list(range(28))
    assert stages["numbers"]["rows_out"] == stages["numbers"]["rows_in"] == 28
    assert len(list((tmp_path / ".state" / "numbers").glob("part-*"))) == 14
    # the same settings again: units reused after an interruption, then everything resumed
    assert state(run(tmp_path, data, localise={"chunk_size": 2})) == {
        "numbers": (True, None),
        "total": (True, None),
        "other": (True, None),
    }


def test_changed_settings_or_inputs_recompute_the_stage_and_what_follows(tmp_path, capsys):
    data = tmp_path / "data.txt"
    data.write_text("1 2 3 4 5 6")
    first = run(tmp_path, data)
    assert first["total"]["total"] == pytest.approx(21 * 0.03)
    capsys.readouterr()
    stages = run(tmp_path, data, say=True, aggregate={"density_per_m2": 1.0})
    err = capsys.readouterr().err
    assert "[numbers] already done (resumed)" in err
    assert "[total] settings changed: recomputing it and the stages after it" in err
    assert state(stages) == {
        "numbers": (True, None),
        "total": (False, "settings changed"),
        "other": (True, None),
    }
    assert pd.read_csv(tmp_path / "total.csv")["total"][0] == 21
    data.write_text("1 2 3")  # a shorter input file, same name
    stages = run(tmp_path, data, aggregate={"density_per_m2": 1.0})
    assert state(stages) == {
        "numbers": (False, "input files changed"),
        "total": (False, "upstream stage(s) numbers changed"),
        "other": (True, None),
    }
    assert pd.read_csv(tmp_path / "total.csv")["total"][0] == 6
    (tmp_path / "total.csv").unlink()  # an output removed by hand
    stages = run(tmp_path, data, aggregate={"density_per_m2": 1.0})
    assert stages["total"]["recomputed"] == "outputs missing: total.csv"
    record = json.loads((tmp_path / ".state" / "total.json").read_text())
    assert record["fingerprint"] == stages["total"]["fingerprint"]
    stages = run(tmp_path, data, aggregate={"density_per_m2": 1.0}, complexity={"method": "hvar"})
    assert "other" not in stages and not (tmp_path / "o.csv").exists()  # switched off
