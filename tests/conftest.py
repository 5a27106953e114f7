"""Shared fixtures: tiny files written per test, the real reference data, the demo survey."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: real files written by other software, shipped with the tests (sources: SOURCES.md there)
REAL = Path(__file__).resolve().parent / "data" / "real"

# format-valid WoRMS LSIDs for the tests only (not the real AphiaIDs of these species)
TAXA = {
    "urchin": {
        "scientificName": "Centrostephanus rodgersii",
        "scientificNameID": "urn:lsid:marinespecies.org:taxname:1000001",
    },
    "lobster": {
        "scientificName": "Jasus edwardsii",
        "scientificNameID": "urn:lsid:marinespecies.org:taxname:1000002",
    },
}


#: where the Metashape chunk of ``metashape_xml`` is georeferenced (shared by the
#: calibration, bad-input and survey tests)
LAT, LON, H = -14.688, 145.448, -10.0


def metashape_xml(*, with_unaligned=True, k4=0.0):
    """A georeferenced chunk: chunk axes = local ENU at (LAT, LON) scaled by 2, one camera at
    chunk (1, 2, 3) looking straight down with the image top to true north."""
    import numpy as np
    from pyproj import Transformer

    from reefcensus.frames import rotation_enu_from_ecef

    ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    target = np.array(ecef.transform(LON, LAT, H))
    R_ecef_from_enu = rotation_enu_from_ecef(np.deg2rad(LAT), np.deg2rad(LON))[0].T
    s, c = 2.0, np.array([1.0, 2.0, 3.0])
    T = target - s * R_ecef_from_enu @ c
    M = np.eye(4)
    M[:3, :3] = np.column_stack([[1, 0, 0], [0, -1, 0], [0, 0, -1]])  # R_ENU<-C
    M[:3, 3] = c
    unaligned = '<camera id="1" sensor_id="0" label="IMG_0002"/>' if with_unaligned else ""
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<document version="1.5.0">
  <chunk label="Chunk 1" enabled="true">
    <sensors next_id="1">
      <sensor id="0" label="GoPro" type="frame">
        <resolution width="2000" height="1000"/>
        <calibration type="frame" class="adjusted">
          <resolution width="2000" height="1000"/>
          <f>1000</f><cx>10</cx><cy>-5</cy><b1>2</b1><b2>0.5</b2>
          <k1>-0.1</k1><k2>0.05</k2><k3>0.01</k3><k4>{k4}</k4><p1>0.001</p1><p2>0.002</p2>
        </calibration>
      </sensor>
    </sensors>
    <cameras next_id="2">
      <camera id="0" sensor_id="0" label="IMG_0001">
        <transform>{" ".join(f"{v:.17g}" for v in M.ravel())}</transform>
      </camera>
      {unaligned}
    </cameras>
    <transform>
      <rotation locked="false">{" ".join(f"{v:.17g}" for v in R_ecef_from_enu.ravel())}</rotation>
      <translation locked="false">{" ".join(f"{v:.17g}" for v in T)}</translation>
      <scale locked="false">{s}</scale>
    </transform>
    <reference>GEOGCS["WGS 84",DATUM["World Geodetic System 1984"]]</reference>
  </chunk>
</document>
"""


def one_error_line(result, *named: str) -> str:
    """The one ``error:`` line of a CLI result that exited 2 with no traceback, after checking
    that it names each of ``named``."""
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "Traceback" not in result.output
    for name in named:
        assert name in lines[0], f"{name!r} not in {lines[0]!r}"
    return lines[0]


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not REAL.exists():
        pytest.skip(f"real reference data not found at {REAL}")
    return REAL


@pytest.fixture(scope="session")
def world(tmp_path_factory) -> dict:
    """A small rendered survey (the ``tiny`` preset), shared by the tests that only read it."""
    from reefcensus.simulate.world import simulate_world

    return simulate_world(tmp_path_factory.mktemp("world"), "tiny", seed=0, show_progress=False)


@pytest.fixture(scope="session")
def demo_survey(world) -> Path:
    return Path(world["outputs"]["survey"])


@pytest.fixture
def write(tmp_path):
    """``write(name, text)`` -> path of a new file in the test's folder."""

    def _write(name: str, text: str) -> Path:
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")
        return p

    return _write


_FULL_DISK_SERVER = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
from reefcensus.cli import main
sys.argv = ["reefcensus", *sys.argv[2:]]
main()
"""


@pytest.fixture
def full_disk_annotate():
    """``start(source, out, limit_bytes)`` -> a ``reefcensus annotate`` process that cannot
    write a file over ``limit_bytes`` (RLIMIT_FSIZE: a real failing write, as on a full
    disk); its first stdout line is the URL.  Killed at the end of the test."""
    procs: list[subprocess.Popen] = []

    def start(source: Path, out: Path, limit_bytes: int) -> subprocess.Popen:
        cmd = [sys.executable, "-c", _FULL_DISK_SERVER, str(limit_bytes)]
        cmd += ["annotate", str(source), "-o", str(out)]
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONDONTWRITEBYTECODE": "1"}
        procs.append(subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env))
        return procs[-1]

    yield start
    for proc in procs:
        proc.kill()
        proc.wait(10)
        if proc.stdout:
            proc.stdout.close()


# ------------------------------------------------------------------ PostgreSQL + PostGIS
PG_BIN = Path("/usr/lib/postgresql/15/bin")
POSTGIS_CONTROL = Path("/usr/share/postgresql/15/extension/postgis.control")


def _as_cluster_owner(cmd: list[str]) -> list[str]:
    """initdb and postgres refuse to run as root: as root, run them as the ``postgres`` user."""
    return ["runuser", "-u", "postgres", "--", *cmd] if os.geteuid() == 0 else cmd


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop_orphan_clusters(tmp: Path) -> None:
    """Stop and remove the throw-away clusters of earlier test runs that were killed before
    their fixture could stop them (their ``owner.pid`` names a process that is gone)."""
    import shutil

    for root in tmp.glob("reefcensus-pg-*"):
        try:
            owner = int((root / "owner.pid").read_text())
        except (OSError, ValueError):
            continue
        try:
            os.kill(owner, 0)
            continue  # its run is still going
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        if (root / "data" / "postmaster.pid").exists():
            subprocess.run(
                _as_cluster_owner(
                    [str(PG_BIN / "pg_ctl"), "-D", str(root / "data"), "-m", "immediate", "stop"]
                ),
                capture_output=True,
            )
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres_url():
    """A PostgreSQL URL with PostGIS: ``REEFCENSUS_TEST_POSTGRES_URL`` when set (an existing
    server; the tests make and drop their own databases on it), else a throw-away cluster
    (initdb in a temporary folder, a free port, stopped and removed at the end).  Skipped, with
    the reason, where PostgreSQL 15 or PostGIS is not installed (``tools/install-postgis.sh``)."""
    given = os.environ.get("REEFCENSUS_TEST_POSTGRES_URL")
    if given:
        yield given
        return
    import shutil
    import tempfile

    if not (PG_BIN / "initdb").exists():
        pytest.skip(f"PostgreSQL 15 not installed ({PG_BIN}): run tools/install-postgis.sh")
    if not POSTGIS_CONTROL.exists():
        pytest.skip(f"PostGIS not installed ({POSTGIS_CONTROL}): run tools/install-postgis.sh")
    _stop_orphan_clusters(Path(tempfile.gettempdir()))
    root = Path(tempfile.mkdtemp(prefix="reefcensus-pg-"))
    (root / "owner.pid").write_text(str(os.getpid()))
    data = root / "data"
    if os.geteuid() == 0:
        shutil.chown(root, "postgres", "postgres")
    port = _free_port()
    try:
        subprocess.run(
            _as_cluster_owner(
                [str(PG_BIN / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres"]
            ),
            check=True,
            capture_output=True,
        )
        subprocess.run(
            _as_cluster_owner(
                [
                    str(PG_BIN / "pg_ctl"),
                    "-D",
                    str(data),
                    "-l",
                    str(root / "log"),
                    "-w",
                    "-o",
                    f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off",
                    "start",
                ]
            ),
            check=True,
            capture_output=True,
        )
    except subprocess.CalledProcessError as exc:
        shutil.rmtree(root, ignore_errors=True)
        pytest.fail(f"could not start a throw-away PostgreSQL: {exc.stderr.decode()[-500:]}")
    try:
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run(
            _as_cluster_owner([str(PG_BIN / "pg_ctl"), "-D", str(data), "-m", "fast", "stop"]),
            capture_output=True,
        )
        shutil.rmtree(root, ignore_errors=True)
