#!/bin/sh
# Debian's PostGIS (PostgreSQL 15), SpatiaLite (the GeoPackage catalogue's SQL functions) and
# GDAL's ogrinfo, for the catalogue tests against a real server (a throw-away cluster started
# by tests/conftest.py).  Needs root and apt-get; where either is missing or the install fails,
# the tests that need them are skipped with the reason.
set -e
have() {
    [ -f /usr/share/postgresql/15/extension/postgis.control ] \
        && ls /usr/lib/*/mod_spatialite.so >/dev/null 2>&1 \
        && command -v ogrinfo >/dev/null 2>&1
}
have && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "PostGIS/SpatiaLite not installed (needs root and apt-get): catalogue tests will be skipped"
    exit 0
fi
apt-get update -qq >/dev/null
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    postgresql-15 postgresql-15-postgis-3 libsqlite3-mod-spatialite gdal-bin >/dev/null
