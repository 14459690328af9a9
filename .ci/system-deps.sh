#!/usr/bin/env bash
# System packages the project needs: a C compiler for the compiled per-step kernel
# (qprate/_native, built by `pip install`), and offscreen OpenGL for MuJoCo's cameras.
#   compiler:                           gcc
#   EGL (the default headless backend): libegl1 libegl-mesa0 libgl1-mesa-dri (Mesa's software rasteriser)
#   OSMesa (the fallback backend):      libosmesa6
#   browser tests of the operator page: chromium (headless, driven by Playwright; docs/operator.md)
# Idempotent and quiet: installs only the packages that are missing, after 'apt-get update'.
set -euo pipefail

PACKAGES=(gcc libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 chromium)

missing=()
for pkg in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$pkg")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  exit 0
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  SUDO="sudo"
fi
export DEBIAN_FRONTEND=noninteractive
log="$(mktemp)"
if ! { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"; } >"$log" 2>&1; then
  cat "$log" >&2
  rm -f "$log"
  echo "system-deps: could not install ${missing[*]}" >&2
  exit 1
fi
rm -f "$log"
echo "system-deps: installed ${missing[*]}"
