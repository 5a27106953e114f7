"""The README's console blocks are run, and what they print is compared with what they show.

How to mark a block (the line just above its opening fence)::

    <!-- checked -->                       run by `make test` (a few seconds at most)
    <!-- checked: long -->                 run by `make test-all` only (minutes)
    <!-- checked: long, in=demo-output, setup=urchin_views -->

In a checked ```console block every line starting with ``$ `` is a command (continued on the
next line after a trailing ``\\``; a ``# comment`` is dropped); the lines after it, up to the
next ``$ ``, are what it prints: its stdout, or what a terminal shows (stdout and stderr
together); when the block shows an ``error:`` line, the command must fail (exit code 2) and
its stderr is compared.  Only ``reefcensus ...`` (also ``.venv/bin/reefcensus``)
and ``cd DIR`` are understood.

What is compared:

- every number the block shows, with the number the command printed in its place, to the
  precision shown (``0.84`` holds for anything in [0.835, 0.845]), so a README may round a
  long float;
- the text between the numbers, with any run of white space (line breaks included) matching
  any other: a long line may be wrapped in the README;
- ``...`` (or ``…``) stands for anything, in a line or as whole lines: what the README leaves
  out;
- a number written ``~12.3`` is a timing or another number that changes from run to run: any
  number matches it.

Where a block runs: a fresh folder with ``tests/`` linked to this repository's (so
``tests/data/real/...`` works as written in a clone); a ``long`` block runs in the folder where
``reefcensus demo demo-output`` has been run (once per test session: the README's own first
block), ``in=`` a folder below it.  ``setup=NAME`` prepares what the README says in words
before the block (see ``SETUPS``).
"""

from __future__ import annotations

import contextlib
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from reefcensus.cli import app

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
MARKER = re.compile(r"^<!--\s*checked\s*(?::\s*(?P<opts>.*?))?\s*-->\s*$")
NUMBER = r"\d+(?:\.\d+)?(?:[eE][-+]?\d+)?"
#: one token of an expected output: an elision, a timing, a number (signed when the sign
#: follows a space or bracket), white space, or one other character
TOKEN = re.compile(
    r"(?P<ellipsis>\.\.\.|…)"
    rf"|~(?P<timing>[-+]?{NUMBER})"
    rf"|(?P<number>(?:(?<![\w.])[-+−])?{NUMBER})"
    r"|(?P<space>\s+)"
    r"|(?P<char>.)",
    re.S,
)


@dataclass
class Command:
    line: int
    argv: list[str]
    expected: str


@dataclass
class Block:
    line: int
    long: bool
    cwd: str = "."
    setup: str | None = None
    commands: list[Command] = field(default_factory=list)


def readme_blocks(text: str) -> list[Block]:
    """Every checked console block of ``text`` (README.md), with its commands."""
    lines = text.splitlines()
    blocks = []
    for i, line in enumerate(lines):
        m = MARKER.match(line.strip())
        if not m:
            continue
        assert i + 1 < len(lines) and lines[i + 1].strip() == "```console", (
            f"README.md:{i + 1}: a checked marker must stand just above a ```console block"
        )
        opts = [o.strip() for o in (m["opts"] or "").split(",") if o.strip()]
        block = Block(line=i + 2, long="long" in opts)
        for o in opts:
            key, _, value = o.partition("=")
            if key == "in":
                block.cwd = value
            elif key == "setup":
                block.setup = value
            else:
                assert key == "long", f"README.md:{i + 1}: unknown option {o!r}"
        body, j = [], i + 2
        while lines[j].strip() != "```":
            body.append((j + 1, lines[j]))
            j += 1
        k = 0
        while k < len(body):
            n, text_line = body[k]
            assert text_line.startswith("$ "), f"README.md:{n}: a block starts with '$ '"
            cmd = text_line[2:]
            while cmd.rstrip().endswith("\\"):
                k += 1
                cmd = cmd.rstrip()[:-1] + " " + body[k][1].strip()
            k += 1
            out = []
            while k < len(body) and not body[k][1].startswith("$ "):
                out.append(body[k][1])
                k += 1
            block.commands.append(Command(n, shlex.split(cmd, comments=True), "\n".join(out)))
        blocks.append(block)
    return blocks


def expected_pattern(expected: str) -> tuple[re.Pattern, list[str]]:
    """A regular expression for the output ``expected`` shows, and its numbers in order."""
    tokens = [(m.lastgroup, m.group()) for m in TOKEN.finditer(expected.strip())]
    parts, numbers = [], []
    for k, (kind, tok) in enumerate(tokens):
        if kind == "ellipsis":
            parts.append(r"[\s\S]*?")
        elif kind == "timing":
            parts.append(rf"[-+]?{NUMBER}")
        elif kind == "number":
            numbers.append(tok.replace("−", "-"))
            parts.append(rf"([-+−]?{NUMBER})" if tok[0] in "-+−" else rf"({NUMBER})")
        elif kind == "space":
            near_elision = any(
                0 <= j < len(tokens) and tokens[j][0] == "ellipsis" for j in (k - 1, k + 1)
            )
            parts.append(r"\s*" if near_elision else r"\s+")
        else:
            parts.append(re.escape(tok))
    return re.compile("".join(parts)), numbers


def tolerance(number: str) -> float:
    """Half a unit in the last digit ``number`` is written with (``2.38e-07``: 5e-10)."""
    mantissa, _, exponent = number.lower().partition("e")
    places = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 0.5 * 10.0 ** (int(exponent or 0) - places)


def same_number(shown: str, printed: str) -> bool:
    """``printed`` rounds to ``shown`` at the precision ``shown`` is written in."""
    s, p = float(shown), float(printed.replace("−", "-"))
    return abs(p - s) <= tolerance(shown) * (1 + 1e-9) + 1e-12 * abs(s)


def mismatch(expected: str, printed: str) -> str | None:
    """Why ``printed`` is not what ``expected`` shows (see the module docstring), or None."""
    pattern, numbers = expected_pattern(expected)
    m = pattern.fullmatch(printed.strip())
    if not m:
        return "the output is not what the README shows"
    for k, (shown, got) in enumerate(zip(numbers, m.groups(), strict=True)):
        if not same_number(shown, got):
            return f"number {k + 1} is {got} where the README shows {shown}"
    return None


def compare(expected: str, *printed: str, where: str = "") -> None:
    """Assert that one of ``printed`` (stdout, say, and the terminal's stdout and stderr
    together) is what ``expected`` shows."""
    why = [mismatch(expected, p) for p in printed]
    if None not in why:
        shown = "".join(f"\n--- printed ({w})\n{p}" for w, p in zip(why, printed, strict=True))
        raise AssertionError(f"{where}: {why[0]}\n--- README\n{expected}{shown}")


# ---------------------------------------------------------------------------------- setups


def _urchin_views(cwd: Path) -> None:
    """The six pixels that `reefcensus views` prints for urchin 18, as detections of one
    urchin (what the README asks the reader to write)."""
    views = [
        ("img_00007", 58.6, 41.1),
        ("img_00008", 61.7, 166.8),
        ("img_00009", 66.0, 263.1),
        ("img_00028", 63.9, 24.0),
        ("img_00029", 85.0, 107.5),
        ("img_00030", 63.4, 217.5),
    ]
    rows = ["image_id,u,v,label,track_id", *(f"{i},{u},{v},urchin,18" for i, u, v in views)]
    (cwd / "urchin_views.csv").write_text("\n".join(rows) + "\n")


def _bad_navigation(cwd: Path) -> None:
    """A copy of the demo's navigation with 'n/a' as the easting of line 7."""
    src = cwd / "demo-output" / "survey" / "navigation.csv"
    lines = src.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[6].split(",")
    cells[header.index("easting [m]")] = "n/a"
    lines[6] = ",".join(cells)
    (cwd / "navigation.csv").write_text("\n".join(lines) + "\n")


def _true_urchins(cwd: Path) -> None:
    """The true urchins of truth/tracks.csv as urchins.csv."""
    import pandas as pd

    tracks = pd.read_csv(cwd / "truth" / "tracks.csv")
    tracks[tracks["label"] == "urchin"].to_csv(cwd / "urchins.csv", index=False)


def _lobster_verdicts(cwd: Path) -> None:
    """verified.json: verdicts on 40 detections drawn at random (seeded) from the simulated
    lobster survey of seed 4, true or false as the simulation's truth says, saved as
    ``reefcensus annotate --mode verify`` saves them."""
    import numpy as np

    from reefcensus.annotate.store import AnnotationStore
    from reefcensus.simulate.pointprocess import simulate_point_process

    det = simulate_point_process("lobster", seed=4).detections
    sample = det.iloc[np.random.default_rng(0).choice(len(det), 40, replace=False)]
    store = AnnotationStore(cwd / "verified.json", {"img": (640, 480)}, ["individual"])
    pairs = zip(sample["detection_id"], sample["is_false_positive"], strict=True)
    for k, (i, false) in enumerate(pairs):
        a = store.add(
            {
                "image_id": "img",
                "label": "individual",
                "u": 10.0 + k,
                "v": 10.0,
                "detection_id": int(i),
            }
        )
        store.update(a["id"], {"verdict": "false" if false else "true"})


def _few_lobster_verdicts(cwd: Path) -> None:
    """few.json: 20 verified true and 3 verified false detections (the first of each, by
    detection_id) of the simulated lobster survey of seed 4: too few false for a score
    model."""
    from reefcensus.annotate.store import AnnotationStore
    from reefcensus.simulate.pointprocess import simulate_point_process

    det = simulate_point_process("lobster", seed=4).detections
    false = det["is_false_positive"].astype(bool)
    rows = [(i, "true") for i in det[~false]["detection_id"][:20]]
    rows += [(i, "false") for i in det[false]["detection_id"][:3]]
    store = AnnotationStore(cwd / "few.json", {"img": (640, 480)}, ["individual"])
    for k, (i, verdict) in enumerate(rows):
        a = store.add(
            {"image_id": "img", "label": "individual", "u": 10.0 + k, "v": 10.0,
             "detection_id": int(i)}
        )  # fmt: skip
        store.update(a["id"], {"verdict": verdict})


SETUPS = {
    "urchin_views": _urchin_views,
    "lobster_verdicts": _lobster_verdicts,
    "few_lobster_verdicts": _few_lobster_verdicts,
    "bad_navigation": _bad_navigation,
    "true_urchins": _true_urchins,
}

# ---------------------------------------------------------------------------------- running

runner = CliRunner()


def _link_tests(folder: Path) -> None:
    link = folder / "tests"
    if not link.exists():
        link.symlink_to(ROOT / "tests", target_is_directory=True)


def run_command(argv: list[str]):
    """``reefcensus ARGS`` in the current folder, in this process."""
    assert argv and Path(argv[0]).name == "reefcensus", f"not a reefcensus command: {argv}"
    return runner.invoke(app, argv[1:])


def check_block(block: Block, root: Path, done: dict[tuple[str, ...], object]) -> None:
    cwd = (root / block.cwd).resolve()
    if block.setup:
        SETUPS[block.setup](cwd)
    for cmd in block.commands:
        where = f"README.md:{cmd.line}: $ {shlex.join(cmd.argv)}"
        if cmd.argv[0] == "cd":
            cwd = (cwd / cmd.argv[1]).resolve()
            assert not cmd.expected.strip(), f"{where}: cd prints nothing"
            continue
        key = (str(cwd), *cmd.argv)
        with contextlib.chdir(cwd):
            result = done.pop(key, None) or run_command(cmd.argv)
        fails = cmd.expected.lstrip().startswith("error:")
        assert result.exit_code == (2 if fails else 0), (
            f"{where}: exit code {result.exit_code}\n{result.output}"
        )
        stream = result.stderr if fails else result.stdout
        compare(cmd.expected, stream, result.output, where=where)


BLOCKS = readme_blocks(README.read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def demo_root(tmp_path_factory) -> tuple[Path, dict]:
    """A folder where the README's first command, ``reefcensus demo demo-output``, ran."""
    root = tmp_path_factory.mktemp("readme-demo").resolve()
    _link_tests(root)
    argv = [".venv/bin/reefcensus", "demo", "demo-output"]
    with contextlib.chdir(root):
        result = run_command(argv)
    return root, {(str(root), *argv): result}


@pytest.mark.parametrize(
    "block",
    [
        pytest.param(b, id=f"line{b.line}", marks=[pytest.mark.long] if b.long else [])
        for b in BLOCKS
    ],
)
def test_readme_console_block(block, request, tmp_path):
    if block.long:
        root, done = request.getfixturevalue("demo_root")
    else:
        root, done = tmp_path.resolve(), {}
        _link_tests(root)
    check_block(block, root, done)


def test_the_readme_has_checked_blocks_of_both_kinds():
    assert sum(not b.long for b in BLOCKS) >= 5 and sum(b.long for b in BLOCKS) >= 3


def test_the_comparison_catches_a_wrong_number_and_allows_rounding_elision_and_timings():
    printed = "mAP@0.5 0.7754 over 163 true boxes: lobster 0.639\n  extra line\ndone in 12.3 s"
    compare(
        "mAP@0.5 0.775 over 163 true boxes: lobster 0.64\n...\ndone in ~1 s", printed, where="t"
    )
    with pytest.raises(AssertionError, match="number 3 is 163 where the README shows 162"):
        compare("mAP@0.5 0.775 over 162 true boxes: ...", printed, where="t")
    with pytest.raises(AssertionError, match=r"number 2 is 0\.7754 where the README shows 0\.774"):
        compare("mAP@0.5 0.774 over ...", printed, where="t")
    with pytest.raises(AssertionError, match="not what the README shows"):
        compare("mAP@0.5 0.775 over 163 false boxes: ...", printed, where="t")
    with pytest.raises(AssertionError, match="not what the README shows"):
        compare("mAP@0.5 0.775 over 163 true boxes: lobster 0.639", printed, where="t")  # no `...`
    compare(
        "z -10.24 .. -9.68, 2023-11-14T22:13:20Z",
        "z -10.24 .. -9.68, 2023-11-14T22:13:20Z",
        where="t",
    )
    with pytest.raises(AssertionError, match=r"number 1 is 10\.24 where the README shows -10\.24"):
        compare("z -10.24", "z 10.24", where="t")
    compare("fd 2.38e-07", "fd 2.384185791015625e-07", where="t")
    with pytest.raises(AssertionError, match="number 1"):
        compare("fd 2.39e-07", "fd 2.384185791015625e-07", where="t")
