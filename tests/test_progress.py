"""Progress on a stderr that is not a terminal (a log file, CI): plain lines at least every
LOG_INTERVAL_S seconds, saying what, how far and the time left."""

from __future__ import annotations

import re
import time

from reefcensus import progress as progress_mod
from reefcensus.progress import heartbeat, progress, progress_bar, say

LINE = re.compile(
    r"^(?P<what>.+): (?P<done>\d+)/(?P<total>\d+) \((?P<pct>\d+) %\), \d+ s elapsed, "
    r"ETA (\d+ s|unknown)$"
)


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line]


def test_a_slow_loop_prints_what_how_far_and_eta(monkeypatch, capsys):
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.05)
    seen = []
    for k in progress(range(4), description="detecting in images"):
        time.sleep(0.12)
        seen.append(k)
    assert seen == [0, 1, 2, 3]
    lines = _lines(capsys.readouterr().err)
    beats = [LINE.match(line) for line in lines[:-1]]
    assert len(beats) >= 4 and all(beats), lines
    assert {m["what"] for m in beats} == {"detecting in images"}
    assert all(m["total"] == "4" for m in beats)
    done = [int(m["done"]) for m in beats]
    assert done == sorted(done) and done[-1] >= 2  # how far, in order
    assert all(int(m["pct"]) == round(100 * int(m["done"]) / 4) for m in beats)
    assert lines[-1].startswith("detecting in images: 4/4 done in ")


def test_one_step_longer_than_the_interval_still_leaves_lines(monkeypatch, capsys):
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.05)
    for _ in progress([0], description="one big chunk"):
        time.sleep(0.3)  # no iteration ends while this runs: the lines come from the thread
    lines = _lines(capsys.readouterr().err)
    assert sum(line.startswith("one big chunk: 0/1 (0 %)") for line in lines) >= 3
    assert all("ETA unknown" in line for line in lines[:-1])


def test_a_fast_loop_prints_nothing_and_disabled_prints_nothing(monkeypatch, capsys):
    assert list(progress(range(3), description="quick")) == [0, 1, 2]
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.01)
    for _ in progress(range(3), description="off", enabled=False):
        time.sleep(0.05)
    assert capsys.readouterr().err == ""


def test_eta_is_the_remaining_share_of_the_elapsed_time():
    log = progress_mod._LogLines("x", 10, 60.0)
    log._t0 -= 30.0  # 30 s in, 3 of 10 done: 70 s left
    log.done = 3
    assert log.line_text() == "x: 3/10 (30 %), 30 s elapsed, ETA 70 s"
    log._t0 -= 270.0
    assert log.line_text() == "x: 3/10 (30 %), 5 min 00 s elapsed, ETA 11 min 40 s"


def test_progress_bar_lines_follow_its_changing_description(monkeypatch, capsys):
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.05)
    with progress_bar(3, description="training") as bar:
        for epoch in range(3):
            time.sleep(0.12)
            bar.advance(1, description=f"training  epoch {epoch + 1}  loss 0.5")
    lines = _lines(capsys.readouterr().err)
    assert any(line.startswith("training  epoch 2  loss 0.5: 2/3 (67 %)") for line in lines)
    assert lines[-1].startswith("training  epoch 3  loss 0.5: 3/3 done in ")


def test_messages_are_never_wrapped(capsys):
    long = "[aggregate] " + "settings changed " * 12
    say(long.replace("[", "\\["))
    assert capsys.readouterr().err.strip() == long.strip()


def test_heartbeat_fills_the_silences_between_loops(monkeypatch, capsys):
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.1)
    with heartbeat("[report] running (stage 9 of 9)"):
        time.sleep(0.35)  # nothing else printed: a line every 0.1 s
    quiet = _lines(capsys.readouterr().err)
    assert len(quiet) >= 2, quiet
    line = re.compile(r"\[report\] running \(stage 9 of 9\), \d+ s elapsed")
    assert all(line.fullmatch(x) for x in quiet), quiet
    monkeypatch.setattr(progress_mod, "LOG_INTERVAL_S", 0.5)
    with heartbeat("[detections] running (stage 1 of 9)"):
        for _ in progress(range(6), description="detecting in images"):
            time.sleep(0.2)  # the loop's own lines (every 0.4 s) keep stderr busy
    busy = _lines(capsys.readouterr().err)
    assert busy and not any(x.startswith("[detections]") for x in busy), busy
