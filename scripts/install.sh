#!/usr/bin/env bash
# Install everything betweener needs on a fresh machine; each step is skipped
# when what it depends on is unchanged since its last run.
#   scripts/install.sh           .venv with betweener and its test tools, the web editor built
#   scripts/install.sh --browser also Debian's chromium, for the editor's browser tests
set -euo pipefail
cd "$(dirname "$0")/.."

# ---- Python: .venv with betweener (editable) and the test tools ----
PYTHON=${PYTHON:-python3.11}
if ! command -v "$PYTHON" >/dev/null 2>&1; then
  PYTHON=python3
fi
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then
  echo "error: betweener needs Python 3.11 or newer (found $("$PYTHON" --version 2>&1)); set PYTHON=..." >&2
  exit 1
fi
# pip keeps no wheel cache: torch's CUDA wheels would take their size twice on disk
export PIP_NO_CACHE_DIR=1
need_disk() {  # need_disk GB WHAT: stop early, in words, where pip would fail half way with ENOSPC
  local free_gb
  free_gb=$(df -Pk . "${TMPDIR:-/tmp}" | awk 'NR > 1 { print int($4 / 1048576) }' | sort -n | head -1)
  if [ "$free_gb" -lt "$1" ]; then
    echo "error: $2 needs about $1 GB of free disk (here and in ${TMPDIR:-/tmp}); $free_gb GB is free" >&2
    exit 1
  fi
}
stamp=.venv/.betweener-installed
want=$(cat pyproject.toml | sha256sum | cut -d' ' -f1)
if ! { [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ] && .venv/bin/python -c 'import betweener' 2>/dev/null; }; then
  [ -f "$stamp" ] || need_disk 8 ".venv (torch from PyPI comes with its CUDA libraries, 5.7 GB installed)"
  [ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
  .venv/bin/python -m pip install --quiet --upgrade pip
  # torch comes from PyPI (the only index reachable here); its CUDA wheels also run on CPU.
  .venv/bin/python -m pip install --quiet -e ".[test]"
  echo "$want" > "$stamp"
  echo "installed betweener into .venv"
fi

# ---- Blender's Python: .venv-blender with the bpy module, for the add-on's headless tests ----
if [ "${1:-}" = "--blender" ] || [ "${1:-}" = "--browser" ]; then
  bpy_version=4.2.0  # Blender 4.2 LTS as a module; its wheels are built for Python 3.11 only
  stamp=.venv-blender/.betweener-installed
  if ! { [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$bpy_version" ] && .venv-blender/bin/python -c 'import bpy' 2>/dev/null; }; then
    if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
      echo "error: bpy $bpy_version needs Python 3.11 (found $("$PYTHON" --version 2>&1)); set PYTHON=..." >&2
      exit 1
    fi
    need_disk 3 ".venv-blender (bpy, 1.6 GB installed)"
    [ -x .venv-blender/bin/python ] || "$PYTHON" -m venv .venv-blender
    .venv-blender/bin/python -m pip install --quiet --upgrade pip
    .venv-blender/bin/python -m pip install --quiet "bpy==$bpy_version"
    echo "$bpy_version" > "$stamp"
    echo "installed bpy $bpy_version into .venv-blender"
  fi
fi

# ---- the web editor: npm packages, then the Vite build into src/betweener/static ----
if ! command -v npm >/dev/null 2>&1; then
  echo "error: the editor needs Node.js 20+ with npm (Debian: apt-get install nodejs npm)" >&2
  exit 1
fi
lock=$(sha256sum web/package-lock.json | cut -d' ' -f1)
if [ ! -d web/node_modules ] || [ "$(cat web/node_modules/.betweener-installed 2>/dev/null)" != "$lock" ]; then
  (cd web && npm ci --no-audit --no-fund --loglevel=error)
  echo "$lock" > web/node_modules/.betweener-installed
fi
sources=$(find web -path web/node_modules -prune -o -type f -print | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -d' ' -f1)
if [ "$(cat src/betweener/static/.betweener-built 2>/dev/null)" != "$sources" ]; then
  (cd web && npm run --silent build)
  echo "$sources" > src/betweener/static/.betweener-built
  echo "built the editor into src/betweener/static"
fi

# ---- Debian's chromium, driven by playwright-core in the browser tests ----
if [ "${1:-}" = "--browser" ] && [ ! -x /usr/bin/chromium ]; then
  if [ "$(id -u)" != 0 ]; then
    echo "error: the browser tests need Debian's chromium: run 'apt-get install chromium' as root" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq chromium >/dev/null
  echo "installed chromium"
fi
