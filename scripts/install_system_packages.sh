#!/usr/bin/env bash
# The system libraries rcp needs on a fresh Debian machine (run as root): Mesa's EGL for headless
# MuJoCo rendering (MUJOCO_GL=egl). Most images have them already; then this installs nothing.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_packages=(libegl1 libgl1 libgl1-mesa-dri)
missing=()
for pkg in "${apt_packages[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing system packages: ${missing[*]}"
  apt-get update -q && apt-get install -y -q "${missing[@]}"
fi
