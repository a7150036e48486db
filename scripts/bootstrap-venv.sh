#!/usr/bin/env bash
# Creates .venv with a Python >= 3.11 (installing Debian's python3-venv when ensurepip is missing).
set -euo pipefail
venv="${1:-.venv}"
if [ -x "$venv/bin/python" ] && "$venv/bin/python" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)'; then
  exit 0
fi
py=""
for candidate in ${PYTHON:-} python3.13 python3.12 python3.11 python3; do
  # pyenv shims exist for versions that are not installed: run each one to be sure
  if command -v "$candidate" >/dev/null 2>&1 && \
     "$candidate" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' >/dev/null 2>&1; then
    py="$candidate"; break
  fi
done
if [ -z "$py" ]; then
  echo "benthic-vpr needs Python 3.11 or newer (none found on PATH)" >&2
  exit 1
fi
rm -rf "$venv"
if ! "$py" -m venv "$venv" 2>/dev/null; then
  echo "installing Debian's python3-venv"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-venv
  rm -rf "$venv"
  "$py" -m venv "$venv"
fi
