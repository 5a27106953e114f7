"""Every command, given a missing file, a folder, a wrong kind of file or its arguments
swapped, ends with one ``error:`` line on stderr naming the input, exit code 2, and no
traceback (issue 17).  The templates below name each command's input files; a command added
without a template fails :func:`test_every_command_has_a_template`."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from reefcensus.cli import app

# {name} is an input file of that kind; {out} the test's output folder.
TEMPLATES: dict[str, list[str]] = {
    "info": ["{survey}"],
    "inspect": ["{csv}"],
    "check-attitude": ["{survey}", "{det}"],
    "localise": ["{survey}", "{det}", "-o", "{out}/loc.gpkg"],
    "views": ["{survey}", "--point", "0,0,0"],
    "aggregate": ["{loc}", "--method", "dbscan"],
    "complexity": ["{dem}"],
    "complexity-raster": ["{dem}", "-o", "{out}/c.tif", "--sizes", "1"],
    "sdm": ["--presences", "{csv}", "--covariates", "{dem}", "-o", "{out}/sdm"],
    "quadrats": ["{mosaic}", "--grid", "1", "-o", "{out}/q.gpkg"],
    "density": ["{quadrats}", "{csv}"],
    "stats": ["{table}", "--site", "site", "--year", "year"],
    "presence-vs-random": ["{dem}", "{csv}"],
    "run": ["{survey}", "-o", "{out}/run"],
    "export": ["{rundir}", "--format", "coco", "-o", "{out}/x.json"],
    "demo": ["{outdir}"],
    "annotate": ["{mosaic}", "-o", "{out}/a.json"],
    "catalogue add": ["{rundir}", "--site", "a", "-c", "{out}/c.gpkg"],
    "catalogue list": ["-c", "{cat}"],
    "catalogue remove": ["1", "-c", "{cat}"],
    "catalogue query": ["densities", "-c", "{cat}"],
    "catalogue export": ["-c", "{cat}", "-o", "{out}/d.zip"],
    "report": ["-c", "{cat}", "-o", "{out}/rep"],
    "experiment finetune": ["{ckpt}", "a={mosaic}"],
    "simulate shift": ["{mosaic}", "-o", "{out}/s.tif"],
    "detect train": ["--mosaic", "{mosaic}", "--mosaic-annotations", "{det}", "-o", "{out}/m.pt"],
    "detect finetune": [
        "{ckpt}",
        "--mosaic",
        "{mosaic}",
        "--mosaic-annotations",
        "{det}",
        "-o",
        "{out}/m.pt",
    ],
    "detect predict": ["{ckpt}", "--mosaic", "{mosaic}", "-o", "{out}/p.csv"],
    "detect evaluate": ["{det}", "--truth", "{det}"],
    "detect filter": ["{loc}", "-o", "{out}/f.csv"],
    "segment train": [
        "--mosaic",
        "{mosaic}",
        "--dem",
        "{dem}",
        "--mask",
        "{mask}",
        "-o",
        "{out}/s.pt",
    ],
    "segment predict": ["{ckpt}", "--mosaic", "{mosaic}", "--dem", "{dem}", "-o", "{out}/seg"],
    "segment evaluate": ["{ckpt}", "--mosaic", "{mosaic}", "--dem", "{dem}", "--mask", "{mask}"],
    "segment compare": [
        "--mosaic",
        "{mosaic}",
        "--dem",
        "{dem}",
        "--mask",
        "{mask}",
        "-o",
        "{out}/cmp",
    ],
}
# Commands that read no file of the user's (simulations, lists): nothing to get wrong.
NO_INPUT_FILES = {
    "experiment robustness",
    "experiment accuracy",
    "experiment calibration",
    "simulate detections",
    "simulate survey",
    "detect checkpoints",
}
# The kind of file each placeholder stands for, and what to give instead ("wrong kind").
WRONG = {"csv": "dem", "det": "dem", "loc": "dem", "table": "dem"}  # text -> a GeoTIFF
PLACEHOLDER = re.compile(r"\{(\w+)\}")


def _leaves(command, path=()):
    if hasattr(command, "commands"):
        for name, sub in command.commands.items():
            yield from _leaves(sub, (*path, name))
    else:
        yield " ".join(path)


def test_every_command_has_a_template():
    commands = set(_leaves(typer.main.get_command(app)))
    assert commands - NO_INPUT_FILES == set(TEMPLATES)


@pytest.fixture(scope="module")
def files(tmp_path_factory, demo_survey):
    """One small real file of each kind."""
    import geopandas as gpd
    import pandas as pd
    import rasterio
    from rasterio.transform import from_origin
    from shapely.geometry import box

    d = tmp_path_factory.mktemp("kinds")
    t = from_origin(0.0, 4.0, 0.1, 0.1)
    profile = {"driver": "GTiff", "width": 40, "height": 40, "crs": "EPSG:32755", "transform": t}
    with rasterio.open(d / "dem.tif", "w", count=1, dtype="float32", **profile) as f:
        f.write(np.random.default_rng(0).normal(size=(1, 40, 40)).astype("float32"))
    with rasterio.open(d / "mosaic.tif", "w", count=3, dtype="uint8", **profile) as f:
        f.write(np.full((3, 40, 40), 120, "uint8"))
    with rasterio.open(d / "mask.tif", "w", count=1, dtype="uint8", **profile) as f:
        f.write(np.zeros((1, 40, 40), "uint8"))
    pd.DataFrame({"x": [1.0, 2.0, 3.0], "y": [1.0, 2.0, 3.0], "label": "urchin"}).to_csv(
        d / "pts.csv", index=False
    )
    pd.DataFrame({"image_id": ["mosaic"] * 2, "u": [5.0, 9.0], "v": [5.0, 9.0]}).assign(
        label="urchin"
    ).to_csv(d / "det.csv", index=False)
    pd.DataFrame(
        {"x": [1.0, 1.1], "y": [1.0, 1.0], "timestamp": [0.0, 1.0], "label": "lobster"}
    ).to_csv(d / "loc.csv", index=False)
    pd.DataFrame(
        {"site": ["a", "a", "b", "b"], "year": [1, 2, 1, 2], "density_per_m2": [1, 2, 3, 4.0]}
    ).to_csv(d / "table.csv", index=False)
    gpd.GeoDataFrame(
        {"quadrat_id": [0], "area_m2": [16.0]}, geometry=[box(0, 0, 4, 4)], crs="EPSG:32755"
    ).to_file(d / "quadrats.gpkg", layer="quadrats")
    (d / "model.pt").write_bytes(b"not a checkpoint")
    (d / "run").mkdir()
    return {
        "survey": demo_survey,
        "csv": d / "pts.csv",
        "det": d / "det.csv",
        "loc": d / "loc.csv",
        "table": d / "table.csv",
        "dem": d / "dem.tif",
        "mosaic": d / "mosaic.tif",
        "mask": d / "mask.tif",
        "quadrats": d / "quadrats.gpkg",
        "cat": d / "quadrats.gpkg",  # a GeoPackage, but no catalogue
        "ckpt": d / "model.pt",
        "rundir": d / "run",
        "outdir": d / "demo-out",
    }


def _args(template: list[str], given: dict[str, Path], out: Path) -> list[str]:
    return [PLACEHOLDER.sub(lambda m: str(given.get(m.group(1), out)), a) for a in template]


def _inputs(template: list[str]) -> list[str]:
    return [m for a in template for m in PLACEHOLDER.findall(a) if m != "out"]


def _positional(template: list[str]) -> list[str]:
    """The input placeholders given as arguments, not as an option's value."""
    return [
        m.group(1)
        for i, a in enumerate(template)
        if (m := PLACEHOLDER.fullmatch(a)) and m.group(1) != "out"
        if i == 0 or not template[i - 1].startswith("-")
    ]


def _assert_one_error_line(result, what: str) -> None:
    assert result.exit_code == 2, f"{what}: exit {result.exit_code}\n{result.output}"
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), f"{what}: {result.stderr!r}"
    assert "Traceback" not in result.output


def _cases():
    for name, template in TEMPLATES.items():
        if name == "demo":  # its argument is an output folder: only a file in its place is wrong
            yield pytest.param(name, "wrong", id=f"{name}-wrong")
            continue
        for case in ("missing", "folder", "wrong"):
            yield pytest.param(name, case, id=f"{name}-{case}")
        positional = _positional(template)
        if len(positional) >= 2 and len(set(positional[:2])) == 2:
            yield pytest.param(name, "swapped", id=f"{name}-swapped")


@pytest.mark.parametrize(("name", "case"), list(_cases()))
def test_bad_input_is_one_error_line(name, case, files, tmp_path):
    template = TEMPLATES[name]
    inputs = _inputs(template)
    given = dict(files)
    if case == "missing":
        given.update({k: tmp_path / f"nope-{k}{Path(files[k]).suffix}" for k in inputs})
    elif case == "folder":
        (tmp_path / "a-folder").mkdir()
        given.update({k: tmp_path / "a-folder" for k in inputs})
    elif case == "wrong":
        given.update({k: files[WRONG.get(k, "csv")] for k in inputs})
        if name == "inspect":  # it reads every kind: a file of none of them
            given["csv"] = files["ckpt"]
        if name == "demo":
            given["outdir"] = files["csv"]
    else:  # swapped: the first two positional inputs change places
        first, second = _positional(template)[:2]
        given[first], given[second] = files[second], files[first]
    args = [*name.split(), *_args(template, given, tmp_path)]
    result = CliRunner().invoke(app, args)
    _assert_one_error_line(result, " ".join(args))
    if case in ("missing", "folder", "wrong"):
        named = {str(given[k]) for k in inputs}
        assert any(n in result.stderr for n in named), f"no input named in {result.stderr!r}"
    if name == "run":
        assert not (tmp_path / "run").exists()  # nothing left behind
    if name == "catalogue add":
        assert not (tmp_path / "c.gpkg").exists()  # no catalogue made for a failed add


def test_debug_shows_the_traceback(tmp_path):
    result = CliRunner().invoke(app, ["--debug", "info", str(tmp_path / "nope.toml")])
    assert result.exit_code != 0 and result.exception is not None  # raised, not one line
    quiet = CliRunner().invoke(app, ["info", str(tmp_path / "nope.toml")])
    _assert_one_error_line(quiet, "info nope.toml")


def test_usage_errors_are_one_line():
    for args in (["aggregate", "--bogus"], ["aggregate", "--sweeps", "many"], ["--nope"]):
        _assert_one_error_line(CliRunner().invoke(app, args), " ".join(args))


def test_errors_are_never_wrapped(tmp_path):
    """A long path stays on one line when stderr is not a terminal (a log, CI)."""
    deep = tmp_path / ("a-very-long-folder-name-" * 8) / "survey.toml"
    result = CliRunner().invoke(app, ["info", str(deep)])
    _assert_one_error_line(result, "info <long path>")
    assert str(deep) in result.stderr


UNWRITABLE = Path("/sys/reefcensus-test")  # refused even to root (CI runs as root)


def _refused() -> bool:
    try:
        UNWRITABLE.mkdir()
    except OSError:
        return True
    UNWRITABLE.rmdir()
    return False


@pytest.mark.skipif(not _refused(), reason=f"{UNWRITABLE} can be written here")
@pytest.mark.parametrize(
    "name",
    ["quadrats", "complexity-raster", "localise", "run", "simulate shift", "density"],
)
def test_an_output_folder_that_cannot_be_written_is_one_error_line(name, files, tmp_path):
    template = [*TEMPLATES[name], *(["-o", "{out}/d.csv"] if name == "density" else [])]
    args = [*name.split(), *_args(template, files, UNWRITABLE)]
    result = CliRunner().invoke(app, args)
    _assert_one_error_line(result, " ".join(args))
    assert str(UNWRITABLE) in result.stderr
