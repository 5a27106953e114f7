#!/bin/sh
# Debian's Chromium and ChromeDriver for the real-browser test of `reefcensus annotate`.
# Needs root and apt-get; where either is missing the browser test is skipped with a reason.
set -e
command -v chromium >/dev/null 2>&1 && exit 0
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "chromium not installed (needs root and apt-get): the browser test will be skipped"
    exit 0
fi
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium chromium-driver
