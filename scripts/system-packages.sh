#!/usr/bin/env bash
# System packages, installed only when missing (a no-op when everything is present): the libraries the wheels
# need (libOpen3D.so links libEGL, libGL and libusb-1.0; libgomp for OpenMP; the Dockerfile installs the same) and
# Debian's docker-compose, with which tests/test_compose.py validates the compose files (`docker-compose config`
# needs no Docker daemon). A Docker Compose v2 plugin (`docker compose`) does as well.
set -euo pipefail
need=()
for pkg in libusb-1.0-0 libgl1 libegl1 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if ! command -v docker-compose >/dev/null 2>&1 && ! docker compose version >/dev/null 2>&1; then
  need+=(docker-compose)
fi
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then SUDO=sudo; else SUDO=; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
