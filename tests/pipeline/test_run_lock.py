"""One ``reefcensus run`` per output folder at a time: a second run into a folder that a live
run is writing is refused with the first one's process id; a run killed with ``kill -9``
leaves no lock that blocks the next (``tests/pipeline/test_pipeline.py`` resumes a killed run)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def test_a_second_run_into_the_same_folder_is_refused_naming_the_first(world, tmp_path):
    from reefcensus.fileio import LockedError
    from reefcensus.pipeline.lock import LOCK_FILE, run_folder_lock

    folder = Path(world["outputs"]["survey"]).parent
    cfg = tmp_path / "pipeline.toml"
    cfg.write_text(
        f'[detections]\npath = "{folder / "truth" / "boxes_coco.json"}"\n'
        '[localise]\nchunk_size = 5\n[aggregate]\ndefault = "stationary"\n'
        "[quadrats]\ngrid_m = 1.0\n[complexity]\nsizes_m = [0.6]\nstep_m = 0.1\n"
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "reefcensus.cli", "run", world["outputs"]["survey"]]
    cmd += ["-o", str(out), "--config", str(cfg)]
    env = {**os.environ, "REEFCENSUS_UNIT_DELAY_S": "1"}  # a slow localise stage
    first = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        lock = out / LOCK_FILE
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (
            lock.exists() and lock.read_text() == f"{first.pid}\n"
        ):
            assert first.poll() is None
            time.sleep(0.05)
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        assert first.poll() is None  # the first was still running all along
        lines = second.stderr.strip().splitlines()
        assert second.returncode == 2 and len(lines) == 1, second.stderr
        assert lines[0] == (
            f"error: run folder {out} is in use by another `reefcensus run` "
            f"(process {first.pid}); wait for it to finish or stop it"
        )
        with pytest.raises(LockedError):  # and from the Python API alike
            with run_folder_lock(out):
                pass
        os.kill(first.pid, signal.SIGKILL)
        first.wait(10)
    finally:
        first.kill()
        first.wait(10)
    assert lock.read_text() == f"{first.pid}\n"  # a dead process's lock file is left ...
    with run_folder_lock(out):  # ... and taken over
        assert lock.read_text() == f"{os.getpid()}\n"


def test_a_survey_that_cannot_be_read_leaves_no_folder(tmp_path):
    from reefcensus.errors import ReefcensusError
    from reefcensus.pipeline.config import PipelineConfig
    from reefcensus.pipeline.run import run_pipeline

    toml = tmp_path / "survey.toml"
    toml.write_text("[survey]\nname = 'x'\n")
    with pytest.raises(ReefcensusError):
        run_pipeline(toml, tmp_path / "out", PipelineConfig(), show_progress=False)
    assert not (tmp_path / "out").exists()
