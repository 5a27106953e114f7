#!/bin/sh
# Debian's PostgreSQL 15 + PostGIS and GDAL's ogrinfo, for the catalogue tests against a real
# server (a throw-away cluster that tests/conftest.py starts and stops).  Needs root and
# apt-get; where either is missing, or the install fails, the PostGIS tests are skipped with
# the reason (the GeoPackage tests need neither).
set -e
POSTGIS=/usr/share/postgresql/15/extension/postgis.control
if [ -f "$POSTGIS" ] && command -v ogrinfo >/dev/null 2>&1; then
    exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "PostGIS not installed (needs root and apt-get): the PostGIS catalogue tests will be skipped"
    exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq >/dev/null
if [ ! -f "$POSTGIS" ]; then
    apt-get install -y -qq --no-install-recommends postgresql-15 postgresql-15-postgis-3 >/dev/null
fi
# ogrinfo checks that GDAL (as QGIS) reads the PostGIS layers; optional
apt-get install -y -qq --no-install-recommends gdal-bin >/dev/null \
    || echo "gdal-bin not installed: the ogrinfo check of the PostGIS layers will use pyogrio or be skipped"
