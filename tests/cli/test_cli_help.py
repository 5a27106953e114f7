"""Help texts say what a user needs (issue 28): plain flags show no "<bool>" value, markup
does not swallow "[export]", and the options with a fixed set of values list them all."""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from reefcensus.cli import app

runner = CliRunner()


def _help(*args: str) -> str:
    res = runner.invoke(app, [*args, "--help"], terminal_width=200, env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return re.sub(r"\s+", " ", res.output.replace("│", " "))


@pytest.mark.parametrize("cmd", [(), ("run",), ("aggregate",), ("info",), ("detect", "predict")])
def test_flags_show_no_bool_value(cmd):
    text = _help(*cmd)
    assert "--help" in text and "<bool>" not in text


def test_export_config_help_keeps_its_section_name():
    assert "pipeline.toml whose [export] section" in _help("export")


def test_localise_lists_every_attitude_convention():
    from reefcensus.localise.attitude import CONVENTIONS

    for cmd in (("localise",), ("views",)):
        text = _help(*cmd)
        assert all(name in text for name in CONVENTIONS), cmd


def test_inspect_lists_every_format_name():
    from reefcensus.formats import FORMATS

    text = _help("inspect")
    assert sorted({name for _, name in FORMATS}) == sorted(
        re.search(r"a format name: ([a-z, -]+?) \[default", text).group(1).split(", ")
    )


def test_detect_predict_keeps_the_pipelines_score_threshold():
    from reefcensus.pipeline.config import DetectionsSection

    assert f"[default: {DetectionsSection().score_threshold}]" in _help("detect", "predict")
