#!/usr/bin/env bash
# One-command set-up on Debian 12: QGIS 3.22 and its GDAL-linked Python stack
# from Debian, the rest with pip into .venv under pinned constraints, and the
# plugin installed into the QGIS default profile and enabled.
# Idempotent: a second run checks, finds everything in place, and changes nothing.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
cd "$ROOT"
say() { printf '[setup] %s\n' "$*"; }

APT_PACKAGES="qgis python3-qgis qgis-providers python3-venv python3-pip python3-gdal \
python3-rasterio python3-shapely python3-pyproj python3-scipy python3-skimage \
gdal-bin proj-data xvfb"  # xvfb: the desktop test runs the real qgis under xvfb-run
missing=""
for p in $APT_PACKAGES; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  say "installing Debian packages:$missing"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends $missing
fi

# The venv sees Debian's rasterio/shapely/pyproj/GDAL (linked to QGIS's GDAL)
# and keeps numpy at Debian's 1.24 through constraints.txt.
if [ ! -x .venv/bin/python ]; then
  say "creating .venv (system site packages)"
  /usr/bin/python3 -m venv --system-site-packages .venv
fi
# Debian's pyproj looks for PROJ's data under sys.prefix, which in a venv is
# .venv: without this link every import warns "PROJ data directory not found".
if [ -d /usr/share/proj ] && [ ! -e .venv/share/proj ]; then
  mkdir -p .venv/share && ln -s /usr/share/proj .venv/share/proj
fi
stamp=.venv/.street2gis-requirements
want=$(cat requirements.txt constraints.txt | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "installing pip requirements"
  .venv/bin/pip install -q --disable-pip-version-check -c constraints.txt -r requirements.txt
  echo "$want" > "$stamp"
fi

# Scripts and tests import the checkout as the package "street2gis".
if [ "$(readlink -f .build/pkg/street2gis 2>/dev/null)" != "$ROOT" ]; then
  mkdir -p .build/pkg && rm -f .build/pkg/street2gis && ln -s "$ROOT" .build/pkg/street2gis
fi

# Install into the QGIS default profile (a link to this checkout) and enable.
# QGIS_PROFILE_DIR (optional, another <base>/profiles/default): a fresh profile, e.g. to prove setup
PROFILE="${QGIS_PROFILE_DIR:-$HOME/.local/share/QGIS/QGIS3/profiles/default}"
PLUGINS="$PROFILE/python/plugins"
mkdir -p "$PLUGINS"
if [ "$(readlink -f "$PLUGINS/street2gis" 2>/dev/null)" != "$ROOT" ]; then
  say "linking plugin into $PLUGINS/street2gis"
  rm -rf "$PLUGINS/street2gis"
  ln -s "$ROOT" "$PLUGINS/street2gis"
fi
INI="$PROFILE/QGIS/QGIS3.ini"
if ! grep -qs '^street2gis=true' "$INI"; then
  say "enabling the plugin in QGIS"
  # qgis_process reads the default profile under QGIS_CUSTOM_CONFIG_PATH (<base>/profiles/default)
  if [ -n "${QGIS_PROFILE_DIR:-}" ]; then export QGIS_CUSTOM_CONFIG_PATH="$(dirname "$(dirname "$PROFILE")")"; fi
  "$ROOT/scripts/qgis_process" plugins enable street2gis >/dev/null
fi
say "ready: $ROOT/scripts/qgis_process run street2gis:<algorithm> -- NAME=VALUE ..."
