#!/usr/bin/env bash
# The README's two commands: `app/setup.sh main` and `app/setup.sh test`.
# Installs the Debian 12 packages that are missing (as root, or through sudo), configures and
# builds VolRoam, then runs the main job (main) or every test (test).
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  cmake ninja-build g++ pkg-config git
  libglm-dev nlohmann-json3-dev libcli11-dev zlib1g-dev
  libteem-dev libnifti2-dev
  libgtest-dev libbenchmark-dev
  libpng-dev libstb-dev libtinygltf-dev libopencolorio-dev
  libvulkan-dev mesa-vulkan-drivers vulkan-validationlayers vulkan-tools glslang-tools spirv-tools
  libopenxr-dev libopenxr-loader1 libglfw3-dev libgl-dev xvfb xauth
  gnuplot-nox
)

install_missing() {
  local missing=()
  for p in "${PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  [ ${#missing[@]} -eq 0 ] && return 0
  local sudo=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "setup: missing packages (${missing[*]}) and not root; install them or run as root" >&2; exit 1; }
    sudo=(sudo)
  fi
  echo "setup: installing ${missing[*]}" >&2
  "${sudo[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

build() {
  local dir=$1; shift
  cmake -S . -B "$dir" -G Ninja "$@" >/dev/null
  cmake --build "$dir" -j "$(nproc)"
}

mode=${1:-}
case "$mode" in
  main)
    install_missing
    build build -DCMAKE_BUILD_TYPE=Release
    shift
    exec build/app/volroam replay scenes/default.json "$@"
    ;;
  test)
    install_missing
    # CI builds treat warnings as errors; tests run with invariant checks on.
    build build-test -DCMAKE_BUILD_TYPE=RelWithDebInfo -DVOLROAM_WERROR=ON -DVOLROAM_DEBUG_CHECKS=ON
    cd build-test
    # No display (a CI machine, ssh): a virtual X server, so the desktop window's tests run too.
    if [[ -z "${DISPLAY:-}" && -z "${WAYLAND_DISPLAY:-}" ]] && command -v xvfb-run >/dev/null; then
      exec xvfb-run -a -s "-screen 0 1280x1024x24" ctest --output-on-failure -j "$(nproc)" --timeout 900
    fi
    exec ctest --output-on-failure -j "$(nproc)" --timeout 900
    ;;
  *)
    echo "usage: app/setup.sh main|test" >&2
    exit 2
    ;;
esac
