#!/usr/bin/env bash
# Installs the named Debian packages if they are missing. `--runtime` names the libraries that the open3d and
# torch wheels load and do not ship (tests/deploy/test_system_libraries.py derives them with readelf and checks
# this list and the Dockerfile's): libOpen3D needs libusb, libudev, libidn2, libGL, libEGL and libX11; libgomp
# is for a torch wheel that does not bundle its own. Browser tests pass `chromium`.
set -euo pipefail
RUNTIME_PACKAGES=(libusb-1.0-0 libudev1 libidn2-0 libgl1 libegl1 libx11-6 libgomp1)
packages=()
for arg in "$@"; do
  if [ "$arg" = "--runtime" ]; then packages+=("${RUNTIME_PACKAGES[@]}"); else packages+=("$arg"); fi
done
missing=()
for pkg in "${packages[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -ne 0 ] && ! command -v sudo >/dev/null; then
  echo "missing Debian packages: ${missing[*]}; install them as root (apt-get install ${missing[*]})" >&2
  exit 1
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO=sudo
echo "installing Debian packages: ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
