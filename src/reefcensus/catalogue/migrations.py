"""Upgrading a catalogue written under an older schema version (:data:`reefcensus.catalogue.
schema.SCHEMA_VERSION`) in place, one step at a time, each step in one write transaction.

A step only adds columns (``ALTER TABLE ... ADD COLUMN``), which both back ends do without
copying a table; the rows already there get NULL in them (a survey added before sizes were
stored has no sizes: remove it and add its run folder again to fill them).  The step and the
new ``schema_version`` are written together, under the back end's write lock, so several
processes opening one old catalogue at once upgrade it once.  A catalogue of a version this
reefcensus does not know (a newer one's) is refused, saying to upgrade reefcensus."""

from __future__ import annotations

from dataclasses import dataclass

import sqlalchemy as sa

from reefcensus.catalogue.backends import Backend, CatalogueError
from reefcensus.catalogue.schema import SCHEMA_VERSION


@dataclass(frozen=True)
class Migration:
    """From schema version ``source`` to ``target``: the ``(table, column, kind)`` added."""

    source: str
    target: str
    what: str
    added: tuple[tuple[str, str, str], ...]


#: source version -> the step from it
MIGRATIONS: dict[str, Migration] = {
    m.source: m
    for m in (
        Migration(
            "1",
            "2",
            "individuals' sizes (size_m, size_lo_m, size_hi_m, size_coverage, n_sized)",
            (
                ("individuals", "size_m", "float"),
                ("individuals", "size_lo_m", "float"),
                ("individuals", "size_hi_m", "float"),
                ("individuals", "size_coverage", "float"),
                ("individuals", "n_sized", "int"),
            ),
        ),
    )
}

#: SQL column types per back end (GeoPackage: the types GDAL writes)
_SQL_KINDS = {
    "geopackage": {"int": "INTEGER", "float": "REAL", "text": "TEXT"},
    "postgis": {"int": "BIGINT", "float": "DOUBLE PRECISION", "text": "TEXT"},
}
#: the advisory lock key under which a PostGIS catalogue is upgraded ("reefupgr")
_UPGRADE_LOCK = int.from_bytes(b"reefupgr", "big") >> 1


def steps(version: str | None, url: str) -> list[Migration]:
    """The steps from ``version`` to :data:`SCHEMA_VERSION` (none when it is current); a
    version with no way there: the reason, and what to do."""
    out: list[Migration] = []
    at = version
    while at != SCHEMA_VERSION:
        if at not in MIGRATIONS:
            raise CatalogueError(
                f"catalogue {url}: schema version {version!r}, this reefcensus reads version "
                f"{SCHEMA_VERSION!r} and upgrades versions {sorted(MIGRATIONS)}; a newer "
                "version was written by a newer reefcensus: upgrade reefcensus to open it"
            )
        out.append(MIGRATIONS[at])
        at = MIGRATIONS[at].target
    return out


def upgrade(backend: Backend, version: str | None) -> list[str]:
    """Bring the catalogue of ``backend`` (bound, at schema ``version``) to
    :data:`SCHEMA_VERSION`; returns what each step did (empty when it was current)."""
    todo = steps(version, backend.url)
    done: list[str] = []
    for step in todo:
        try:
            with backend.transaction() as conn:
                if _apply(backend, conn, step):
                    done.append(f"schema {step.source} -> {step.target}: {step.what}")
        except sa.exc.OperationalError as exc:
            raise CatalogueError(
                f"catalogue {backend.url}: schema version {step.source!r} needs upgrading to "
                f"{step.target!r} ({step.what}) and the upgrade failed "
                f"({' '.join(str(exc.orig).split())[:200]}); open it once with write access "
                "to upgrade it"
            ) from None
    return done


def _apply(backend: Backend, conn: sa.Connection, step: Migration) -> bool:
    """One step in the transaction ``conn``; False where another process did it first."""
    if backend.kind == "postgis":
        conn.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": _UPGRADE_LOCK})
    info = backend.tables["info"]
    now = conn.execute(sa.select(info.c.value).where(info.c.key == "schema_version")).scalar()
    if now != step.source:
        return False
    kinds = _SQL_KINDS[backend.kind]
    for table, column, kind in step.added:
        conn.execute(sa.text(f'ALTER TABLE "{table}" ADD COLUMN "{column}" {kinds[kind]}'))
    conn.execute(sa.update(info).where(info.c.key == "schema_version").values(value=step.target))
    return True
