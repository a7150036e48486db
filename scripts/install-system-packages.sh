#!/usr/bin/env bash
# Debian packages the tests' real clients need, installed when missing (idempotent):
#   gdal-bin                 ogrinfo/ogr2ogr/gdalinfo against /ogc and the seafloor GeoTIFFs
#   chromium-headless-shell  the browser Playwright drives for /map and /leaderboard
#   libusb-1.0-0             loaded by open3d at import (point-cloud registration)
#   postgresql-client        pg_dump (the test that no plaintext API key is stored)
#   wrk                      the load generator of bench_serving.py (make bench); without it the
#                            bench falls back to Python threads, which measure the client
set -euo pipefail
need=()
command -v ogrinfo >/dev/null 2>&1 || need+=(gdal-bin)
command -v chromium-headless-shell >/dev/null 2>&1 || [ -x /usr/lib/chromium/headless_shell ] || need+=(chromium-headless-shell)
ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0" || need+=(libusb-1.0-0)
command -v pg_dump >/dev/null 2>&1 || ls /usr/lib/postgresql/*/bin/pg_dump >/dev/null 2>&1 || need+=(postgresql-client)
command -v wrk >/dev/null 2>&1 || need+=(wrk)
if [ ${#need[@]} -eq 0 ]; then exit 0; fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "installing Debian packages: ${need[*]}"
$SUDO apt-get update -qq
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${need[@]}"
