#!/usr/bin/env bash
# Installs the Debian 12 packages the build needs, if missing (apt-get update first).
set -euo pipefail
need=()
for pkg in cmake g++ make libeigen3-dev catch2 nlohmann-json3-dev libstb-dev "$@"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ "${#need[@]}" -gt 0 ]; then
  echo "coprou: installing ${need[*]}" >&2
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi
