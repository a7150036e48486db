#!/usr/bin/env bash
# Installs Debian's PostGIS for the system PostgreSQL when it is missing (idempotent).
set -euo pipefail
have_postgis() {
  for d in /usr/share/postgresql/*/extension/postgis.control; do [ -e "$d" ] && return 0; done
  return 1
}
if have_postgis; then exit 0; fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
echo "installing PostGIS from Debian's packages"
$SUDO apt-get update -qq
ver=""
for d in /usr/lib/postgresql/*/bin/initdb; do [ -e "$d" ] && ver=$(basename "$(dirname "$(dirname "$d")")"); done
if [ -z "$ver" ]; then
  # no server yet: take the distribution's default major version
  ver=$(apt-cache depends postgresql 2>/dev/null | sed -n 's/.*Depends: postgresql-\([0-9][0-9]*\)$/\1/p' | head -n1)
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "postgresql-$ver"
fi
$SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "postgresql-$ver-postgis-3"
have_postgis
