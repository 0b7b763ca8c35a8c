#!/usr/bin/env bash
# Installs what is missing (Debian 12 packages only), configures and builds isoneedle into build/.
# Usage: bash scripts/bootstrap.sh [extra cmake args]   (as root, or with sudo available)
# The build it makes is the README's test command's and CI's (.ci/run): compiler warnings are errors
# there (ISONEEDLE_WARNINGS_AS_ERRORS); pass -DISONEEDLE_WARNINGS_AS_ERRORS=OFF to build anyway.
set -euo pipefail
cd "$(dirname "$0")/.."

packages=(
  build-essential cmake ninja-build pkg-config
  libeigen3-dev libsuitesparse-dev libopenblas0-pthread
  libcli11-dev nlohmann-json3-dev libfmt-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libvulkan-dev glslang-tools mesa-vulkan-drivers vulkan-validationlayers
  python3 python3-dev pybind11-dev python3-numpy python3-scipy python3-matplotlib python3-meshio
  python3-dask python3-distributed python3-tqdm python3-mypy
  gmsh
)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  echo "bootstrap: installing ${missing[*]}"
  SUDO=""; [[ $(id -u) -eq 0 ]] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DISONEEDLE_WARNINGS_AS_ERRORS=ON "$@"
cmake --build build -j"$(nproc)"
