"""The catalogue: many runs (sites x years) in one store, behind one interface.

>>> cat = Catalogue.open("catalogue.gpkg")                   # doctest: +SKIP
>>> cat.add("runs/north-2023", site="North Point", year=2023)  # doctest: +SKIP
>>> cat.density_summary()                                     # doctest: +SKIP

An add is one transaction: the survey row and all its rows (images, detections,
individuals, quadrats, densities, complexity) are committed together or not at all, so an
add that is killed or fails halfway leaves the catalogue as it was.  Adding a run that is
already there (same fingerprint, :func:`reefcensus.catalogue.runs.run_fingerprint`) changes
nothing.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from os import PathLike
from typing import Any

import numpy as np
import pandas as pd
import shapely
import sqlalchemy as sa
from pyproj import CRS
from pyproj.exceptions import CRSError
from shapely.geometry.base import BaseGeometry

from reefcensus.catalogue.backends import Backend, CatalogueError, open_backend
from reefcensus.catalogue.migrations import upgrade
from reefcensus.catalogue.runs import RunTables, read_run
from reefcensus.catalogue.schema import SCHEMA_VERSION, SURVEY_TABLES, TABLES
from reefcensus.crs import transformer
from reefcensus.progress import say

#: the catalogue CRS unless another is chosen when it is created
DEFAULT_CRS = "EPSG:4326"
#: seconds to sleep after each table of an add (tests kill an add halfway with it)
_DELAY_ENV = "REEFCENSUS_CATALOGUE_TABLE_DELAY_S"


def parse_crs(text: str | CRS, what: str) -> CRS:
    """``text`` as a CRS, or a :class:`CatalogueError` naming ``what`` and the text."""
    if isinstance(text, CRS):
        return text
    try:
        return CRS.from_user_input(text)
    except CRSError as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise CatalogueError(
            f"{what} {text!r} is not a CRS ({reason}); expected e.g. EPSG:4326"
        ) from None


def _plain(v: Any) -> Any:
    """A value the database drivers take: numpy scalars as Python, NaN/NA as NULL."""
    if v is None or v is pd.NA or v is pd.NaT:
        return None
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


class Catalogue:
    """Surveys and their results in a GeoPackage or PostGIS database (see :meth:`open`)."""

    def __init__(self, backend: Backend, crs: CRS) -> None:
        self.backend = backend
        self.crs = crs
        #: the schema upgrades :meth:`open` made (:mod:`reefcensus.catalogue.migrations`)
        self.upgraded: list[str] = []

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(
        cls,
        url: str | PathLike[str] = "catalogue.gpkg",
        *,
        crs: str | None = None,
        create: bool = True,
    ) -> Catalogue:
        """Open a catalogue, creating it when it does not exist.

        Parameters
        ----------
        url : str or path
            ``catalogue.gpkg`` (any path ending in ``.gpkg``) or
            ``postgresql://user:password@host:port/database``.
        crs : str, optional
            The catalogue's CRS (an EPSG code, e.g. ``EPSG:4326``) for a new catalogue;
            an existing one keeps its own (a different ``crs`` is an error).
        create : bool
            Create the catalogue when it does not exist (else that is an error).
        """
        backend = open_backend(url)
        if not backend.exists():
            if not create:
                raise CatalogueError(
                    f"catalogue {backend.url} does not exist (`reefcensus catalogue add` "
                    "creates it)"
                )
            target = parse_crs(crs or DEFAULT_CRS, "catalogue CRS")
            epsg = target.to_epsg()
            if epsg is None:
                raise CatalogueError(
                    f"catalogue CRS {crs!r} has no EPSG code (a catalogue stores its "
                    "geometries with an EPSG SRID)"
                )
            info = {"crs": f"EPSG:{epsg}", "schema_version": SCHEMA_VERSION}
            if backend.create(epsg, info):
                return cls(backend, CRS.from_epsg(epsg))
            # another process created it first: open it as any existing catalogue
        backend.bind(0)
        have_info = cls._read_info(backend)
        upgraded = upgrade(backend, have_info.get("schema_version"))  # or refused, said why
        have = CRS.from_user_input(have_info["crs"])
        if crs is not None and parse_crs(crs, "catalogue CRS") != have:
            raise CatalogueError(
                f"catalogue {backend.url} is in {have_info['crs']}, not {crs}: a catalogue "
                "has one CRS (surveys are reprojected into it)"
            )
        backend.bind(int(have.to_epsg() or 0))
        cat = cls(backend, have)
        cat.upgraded = upgraded
        return cat

    @staticmethod
    def _read_info(backend: Backend) -> dict[str, str]:
        t = backend.tables["info"]
        try:
            with backend.engine.connect() as conn:
                return {k: v for k, v in conn.execute(sa.select(t.c.key, t.c.value))}
        except sa.exc.DBAPIError as exc:
            raise CatalogueError(
                f"{backend.url} is not a reefcensus catalogue (no info table: "
                f"{' '.join(str(exc.orig).split())[:200]})"
            ) from None

    def close(self) -> None:
        self.backend.dispose()

    def __enter__(self) -> Catalogue:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str:
        return self.backend.url

    # ------------------------------------------------------------------ adding
    def _project(self, geoms: Sequence[BaseGeometry | None], src: CRS) -> list[Any]:
        tr = transformer(src, self.crs)
        arr = np.array(list(geoms), dtype=object)
        present = np.array([g is not None for g in arr], dtype=bool)
        out = np.full(len(arr), None, dtype=object)
        if present.any():
            moved = shapely.transform(
                arr[present],
                lambda xy: np.column_stack(tr.transform(xy[:, 0], xy[:, 1])),
            )
            out[present] = moved
        return [self.backend.encode(g) for g in out]

    def _rows(self, name: str, df: pd.DataFrame, survey_id: int, src: CRS) -> list[dict]:
        spec = TABLES[name]
        cols = [c for c, _ in spec.columns if c != "survey_id"]
        frame = df.reindex(columns=cols)
        records = [
            {"survey_id": survey_id, **{c: _plain(v) for c, v in zip(cols, row, strict=True)}}
            for row in frame.itertuples(index=False, name=None)
        ]
        if spec.geometry is not None:
            geoms = self._project(list(df["geometry"]) if len(df) else [], src)
            for rec, g in zip(records, geoms, strict=True):
                rec["geom"] = g
        return records

    def add(
        self,
        run_dir: str | PathLike[str],
        *,
        site: str | None = None,
        year: int | None = None,
        manual: str | PathLike[str] | None = None,
        show_progress: bool = False,
    ) -> dict[str, Any]:
        """Add a finished run folder as one survey, in one transaction.

        Returns ``{"survey_id", "added", "fingerprint", "site", "year", "rows": {table: n}}``;
        ``added`` is False when the run (its fingerprint) is already in the catalogue, and
        then nothing changed."""
        run = read_run(run_dir, site=site, year=year, manual=manual)
        return self.add_run(run, run_dir, show_progress=show_progress)

    def add_run(
        self, run: RunTables, run_dir: str | PathLike[str], *, show_progress: bool = False
    ) -> dict[str, Any]:
        """:meth:`add` of a run already read (:func:`reefcensus.catalogue.runs.read_run`)."""
        try:
            return self._add(run, run_dir, show_progress)
        except sa.exc.IntegrityError:
            # another add of the same run committed first (the unique fingerprint): it is
            # there now, and this one changed nothing
            with self.backend.engine.connect() as conn:
                done = self._existing(conn, run, run_dir)
            if done is None:
                raise
            return done
        except sa.exc.OperationalError as exc:  # e.g. still locked after the busy timeout
            reason = " ".join(str(exc.orig).split())[:200]
            raise CatalogueError(
                f"catalogue {self.url}: {run_dir} not added ({reason}); nothing changed"
            ) from None

    def _existing(
        self, conn: sa.Connection, run: RunTables, run_dir: str | PathLike[str]
    ) -> dict[str, Any] | None:
        s = self.backend.tables["surveys"]
        old = conn.execute(
            sa.select(s.c.fid, s.c.site, s.c.year).where(
                s.c.fingerprint == run.survey["fingerprint"]
            )
        ).first()
        if old is None:
            return None
        if (old.site, old.year) != (run.survey["site"], run.survey["year"]):
            raise CatalogueError(
                f"{run_dir}: this run is already survey {old.fid} of the catalogue "
                f"(site {old.site!r}, year {old.year}); remove it first to file it "
                f"under site {run.survey['site']!r}, year {run.survey['year']}"
            )
        return {
            "survey_id": int(old.fid),
            "added": False,
            "fingerprint": run.survey["fingerprint"],
            "site": old.site,
            "year": int(old.year),
            "rows": {},
        }

    def _add(
        self, run: RunTables, run_dir: str | PathLike[str], show_progress: bool
    ) -> dict[str, Any]:
        fp = run.survey["fingerprint"]
        t = self.backend.tables
        delay = float(os.environ.get(_DELAY_ENV, "0") or 0)
        with self.backend.transaction() as conn:
            done = self._existing(conn, run, run_dir)
            if done is not None:
                return done
            row = {
                **{k: _plain(v) for k, v in run.survey.items()},
                "added_at": datetime.now(tz=UTC).isoformat(timespec="seconds"),
                "geom": self._project([run.outline], run.crs)[0],
            }
            inserted = conn.execute(sa.insert(t["surveys"]), row).inserted_primary_key
            assert inserted is not None
            survey_id = int(inserted[0])
            counts: dict[str, int] = {}
            for name in reversed(SURVEY_TABLES):  # parents first
                records = self._rows(name, run.tables.get(name, pd.DataFrame()), survey_id, run.crs)
                if records:
                    conn.execute(sa.insert(t[name]), records)
                counts[name] = len(records)
                say(f"\\[catalogue] {name}: {len(records)} rows", enabled=show_progress)
                if delay:
                    time.sleep(delay)
        return {
            "survey_id": survey_id,
            "added": True,
            "fingerprint": fp,
            "site": run.survey["site"],
            "year": run.survey["year"],
            "rows": counts,
        }

    # ------------------------------------------------------------------ listing, removing
    def surveys(self) -> pd.DataFrame:
        """One row per survey: ``survey_id, site, year, date, name, run_dir, fingerprint,
        n_images, area_m2, individuals`` (per label, a dict), ``added_at``."""
        t = self.backend.tables
        s, i = t["surveys"], t["individuals"]
        cols = [
            s.c.fid.label("survey_id"),
            s.c.site,
            s.c.year,
            s.c.date,
            s.c.name,
            s.c.run_dir,
            s.c.fingerprint,
            s.c.n_images,
            s.c.area_m2,
            s.c.crs,
            s.c.added_at,
        ]
        with self.backend.engine.connect() as conn:
            df = pd.DataFrame(conn.execute(sa.select(*cols).order_by(s.c.site, s.c.year, s.c.fid)))
            counts = conn.execute(
                sa.select(i.c.survey_id, i.c.label, sa.func.count()).group_by(
                    i.c.survey_id, i.c.label
                )
            ).all()
        if df.empty:
            return pd.DataFrame(columns=[c.name for c in cols] + ["individuals"])
        per: dict[int, dict[str, int]] = {}
        for sid, label, n in counts:
            per.setdefault(int(sid), {})[str(label)] = int(n)
        df["individuals"] = [per.get(int(v), {}) for v in df["survey_id"]]
        return df

    def _survey_ids(self, conn: sa.Connection, key: int | str) -> list[int]:
        s = self.backend.tables["surveys"]
        if isinstance(key, str):
            key = key.strip()
            if not key:
                raise CatalogueError(
                    f"catalogue {self.url}: an empty survey key matches every survey; give "
                    "the survey id or (a unique prefix of) its fingerprint"
                )
        if isinstance(key, int) or (isinstance(key, str) and key.isdigit()):
            cond = s.c.fid == int(key)
        else:
            cond = s.c.fingerprint.startswith(str(key), autoescape=True)
        return [int(r[0]) for r in conn.execute(sa.select(s.c.fid).where(cond))]

    def remove(self, key: int | str) -> dict[str, Any]:
        """Remove a survey (by its id or its fingerprint, or a unique prefix of it) and all its
        rows, in one transaction."""
        t = self.backend.tables
        with self.backend.transaction() as conn:
            ids = self._survey_ids(conn, key)
            if not ids:
                raise CatalogueError(f"catalogue {self.url}: no survey {key!r}")
            if len(ids) > 1:
                raise CatalogueError(
                    f"catalogue {self.url}: {key!r} matches surveys {ids}; give more of "
                    "the fingerprint or the survey id"
                )
            counts = {}
            for name in SURVEY_TABLES:
                res = conn.execute(sa.delete(t[name]).where(t[name].c.survey_id == ids[0]))
                counts[name] = int(res.rowcount)
            conn.execute(sa.delete(t["surveys"]).where(t["surveys"].c.fid == ids[0]))
        return {"survey_id": ids[0], "removed": True, "rows": counts}

    # ------------------------------------------------------------------ reading
    def _frame(self, query: sa.Select, geometry: bool) -> pd.DataFrame:
        import geopandas as gpd

        with self.backend.engine.connect() as conn:
            res = conn.execute(query)
            df = pd.DataFrame(res.all(), columns=list(res.keys()))
        if not geometry:
            return df
        geoms = [self.backend.decode(v) for v in df.pop("geom")] if len(df) else []
        return gpd.GeoDataFrame(df, geometry=gpd.GeoSeries(geoms, crs=self.crs), crs=self.crs)

    def table(self, name: str, *, survey_id: int | None = None) -> pd.DataFrame:
        """A whole table (a GeoDataFrame in the catalogue's CRS for the layers)."""
        if name not in TABLES:
            raise CatalogueError(f"no table {name!r}; the tables are {sorted(TABLES)}")
        t = self.backend.tables[name]
        q = sa.select(t)
        if survey_id is not None and "survey_id" in t.c:
            q = q.where(t.c.survey_id == survey_id)
        return self._frame(q.order_by(t.c.fid), TABLES[name].geometry is not None)

    def quadrat_table(self, label: str | None = None) -> pd.DataFrame:
        """The per-quadrat table of every survey: ``survey_id, site, year, quadrat_id,
        label, count, density_per_m2, manual_count, manual_density_per_m2`` (the table
        ``reefcensus stats`` takes, assembled from the catalogue)."""
        t = self.backend.tables
        s, d = t["surveys"], t["densities"]
        q = (
            sa.select(
                d.c.survey_id,
                s.c.site,
                s.c.year,
                d.c.quadrat_id,
                d.c.label,
                d.c.count,
                d.c.density_per_m2,
                d.c.manual_count,
                d.c.manual_density_per_m2,
            )
            .join(s, s.c.fid == d.c.survey_id)
            .order_by(s.c.site, s.c.year, d.c.survey_id, d.c.label, d.c.fid)
        )
        if label is not None:
            q = q.where(d.c.label == label)
        df = self._frame(q, geometry=False)
        if df.empty:
            return df
        df["year"] = df["year"].astype(int)
        for c in ("count", "manual_count"):
            df[c] = pd.array(df[c], dtype="Int64")
        for c in ("density_per_m2", "manual_density_per_m2"):
            df[c] = pd.to_numeric(df[c], errors="coerce").astype(float)
        return df

    def density_summary(
        self, by: Sequence[str] = ("site", "year", "label"), *, level: float = 0.95
    ) -> pd.DataFrame:
        """Mean density per group with its SE, n (quadrats) and t interval (``low, high``,
        :func:`reefcensus.stats.mean_interval`), and the number of surveys in the group."""
        from reefcensus.stats import mean_interval

        table = self.quadrat_table()
        cols = [*by, "mean", "n", "se", "low", "high", "surveys"]
        rows = []
        if not table.empty:
            for key, g in table.groupby(list(by), sort=True):
                r = mean_interval(g["density_per_m2"].to_numpy(float), level)
                rows.append(
                    {
                        **dict(zip(by, key, strict=True)),
                        **{k: r[k] for k in ("mean", "n", "se", "low", "high")},
                        "surveys": int(g["survey_id"].nunique()),
                    }
                )
        return pd.DataFrame(rows, columns=cols)

    def individuals_within(
        self, polygon: BaseGeometry, *, crs: str | CRS | None = None, label: str | None = None
    ) -> pd.DataFrame:
        """Individuals inside ``polygon`` (in ``crs``, default the catalogue's), found
        through the spatial index, with their survey's site and year."""
        src = None if crs is None else parse_crs(crs, "the polygon's CRS")
        if src is not None and src != self.crs:
            tr = transformer(src, self.crs)
            polygon = shapely.transform(
                polygon, lambda xy: np.column_stack(tr.transform(xy[:, 0], xy[:, 1]))
            )
        q = self.backend.intersecting("individuals", polygon)
        i = self.backend.tables["individuals"]
        if label is not None:
            q = q.where(i.c.label == label)
        df = self._frame(q.order_by(i.c.fid), geometry=True)
        df = df[df.geometry.within(polygon)] if len(df) else df
        s = self.surveys()[["survey_id", "site", "year"]]
        return df.merge(s, on="survey_id", how="left")

    def detections_by_verification(self, verification: str | None = None) -> pd.DataFrame:
        """Detections per survey, label and verification status (``verified``,
        ``rejected``, ``unverified``): ``survey_id, site, year, label, verification, n``;
        with ``verification``, only that status."""
        t = self.backend.tables
        s, d = t["surveys"], t["detections"]
        q = (
            sa.select(
                d.c.survey_id,
                s.c.site,
                s.c.year,
                d.c.label,
                d.c.verification,
                sa.func.count().label("n"),
            )
            .join(s, s.c.fid == d.c.survey_id)
            .group_by(d.c.survey_id, s.c.site, s.c.year, d.c.label, d.c.verification)
            .order_by(s.c.site, s.c.year, d.c.survey_id, d.c.label, d.c.verification)
        )
        if verification is not None:
            q = q.where(d.c.verification == verification)
        return self._frame(q, geometry=False)

    def survey_records(self) -> list[dict[str, Any]]:
        """Every ``surveys`` row with its JSON provenance (config, versions, fingerprints,
        summary) parsed."""
        s = self.backend.tables["surveys"]
        df = self._frame(sa.select(s).order_by(s.c.fid), geometry=True)
        out = []
        for rec in df.to_dict("records"):
            for k in ("config", "versions", "fingerprints", "summary"):
                rec[k] = json.loads(rec[k]) if rec.get(k) else {}
            rec["survey_id"] = int(rec.pop("fid"))
            out.append(rec)
        return out


def open_catalogue(
    url: str | PathLike[str] = "catalogue.gpkg", *, crs: str | None = None, create: bool = True
) -> Catalogue:
    """:meth:`Catalogue.open`."""
    return Catalogue.open(url, crs=crs, create=create)


__all__ = ["DEFAULT_CRS", "Catalogue", "open_catalogue"]
