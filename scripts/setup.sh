#!/usr/bin/env bash
# One-command set-up for acevis on Debian 12 (bookworm), CPU only.
#   scripts/setup.sh            system packages when missing + .venv with everything
#   scripts/setup.sh --browser  also Chromium (for the viewer's browser tests)
# Idempotent: a second run checks and returns in a few seconds.
set -euo pipefail

cd "$(dirname "$0")/.."
ROOT=$(pwd)
VENV="$ROOT/.venv"
WANT_BROWSER=0
for arg in "$@"; do
  case "$arg" in
    --browser) WANT_BROWSER=1 ;;
    -h|--help) sed -n '2,6p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown option $arg" >&2; exit 2 ;;
  esac
done

say() { printf '\033[1;34m[setup]\033[0m %s\n' "$*"; }

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else SUDO="none"; fi
fi
apt_install() {
  if [ "$SUDO" = "none" ]; then
    say "not root and no sudo: please install these yourself: $*"; return 0
  fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q "$@" >/tmp/acevis-apt.log 2>&1 \
    || { cat /tmp/acevis-apt.log >&2; exit 1; }
}
APT_UPDATED=0
apt_update() {
  if [ "$APT_UPDATED" = 0 ] && [ "$SUDO" != "none" ]; then
    $SUDO apt-get update -q >/tmp/acevis-apt-update.log 2>&1 || { cat /tmp/acevis-apt-update.log >&2; exit 1; }
    APT_UPDATED=1
  fi
}

# --- 1. Vulkan for SAPIEN's renderer: Mesa lavapipe >= 24.3 (bookworm has 22.3; backports has 25.x)
mesa_version() { dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true; }
mesa_ok() {
  local v; v=$(mesa_version)
  [ -n "$v" ] && dpkg --compare-versions "$v" ge "24.3" && dpkg-query -W libvulkan1 >/dev/null 2>&1
}
if command -v dpkg-query >/dev/null 2>&1; then
  if mesa_ok; then
    say "Mesa Vulkan $(mesa_version) present"
  else
    say "Mesa Vulkan '$(mesa_version)' is missing or older than 24.3: installing from bookworm-backports"
    if [ "$SUDO" != "none" ] && ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
      mirror=$(grep -rhs "^URIs:.*debian\(/\)\?$" /etc/apt/sources.list.d/*.sources | head -n1 | awk '{print $2}')
      mirror=${mirror:-http://deb.debian.org/debian}
      printf 'Types: deb\nURIs: %s\nSuites: bookworm-backports\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
        "$mirror" | $SUDO tee /etc/apt/sources.list.d/acevis-bookworm-backports.sources >/dev/null
    fi
    apt_update
    apt_install -t bookworm-backports mesa-vulkan-drivers libvulkan1
    say "Mesa Vulkan now $(mesa_version)"
  fi
  # runtime libraries the wheels link against (open3d: libusb, GL, X11, glib; sapien: udev, vulkan).
  # A fresh Debian 12 lacks some of them; scripts/check_system_libs.py proves the list complete.
  # gcc + libc6-dev: acevis.core.ckernel compiles its C kernels (ray march, TSDF, imagination) on first
  # use; without a compiler the torch code runs instead (the same results, slower).
  RUNTIME_PKGS="libusb-1.0-0 libgl1 libegl1 libglx0 libopengl0 libglib2.0-0 libx11-6 libxext6 libsm6 libice6 libudev1 libgomp1 gcc libc6-dev"
  missing=""
  for pkg in $RUNTIME_PKGS; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing="$missing $pkg"
  done
  if [ -n "$missing" ]; then
    say "installing runtime libraries:$missing"
    apt_update
    # shellcheck disable=SC2086
    apt_install $missing
  else
    say "runtime libraries present"
  fi
  if [ "$WANT_BROWSER" = 1 ] && ! command -v chromium >/dev/null 2>&1; then
    say "installing Chromium (Debian) for the browser tests"
    apt_update
    apt_install chromium
  fi
else
  say "not a Debian system: make sure a Vulkan driver is installed (SAPIEN falls back to a CPU ray caster otherwise)"
fi

# --- 2. Python environment: torch CPU first, then the project with every user extra and the dev tools
PY=${PYTHON:-python3}
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.acevis-setup-stamp"
want=$(cat pyproject.toml | sha256sum | cut -c1-16)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && "$VENV/bin/python" -c "import acevis" 2>/dev/null; then
  say "Python environment up to date ($VENV)"
else
  export PIP_DISABLE_PIP_VERSION_CHECK=1
  if ! "$VENV/bin/python" -c "import torch" 2>/dev/null; then
    say "installing torch (CPU build) first (from the local file: seconds)"
    "$VENV/bin/pip" install "torch==2.13.0" 2>&1 | grep --line-buffered -E "^(Collecting|Installing|Successfully|ERROR)" || true
    "$VENV/bin/python" -c "import torch" || { echo "torch install failed" >&2; exit 1; }
  fi
  say "installing acevis and its extras (sim, record, eval, viewer, ray, dev): ~100 packages, 5-7 min on 2 cores"
  "$VENV/bin/pip" install -e ".[all,dev]" 2>&1 \
    | grep --line-buffered -E "^(Collecting|Building|Installing|Successfully|ERROR)" \
    | awk '{ n++; if ($1 == "Collecting") printf "[setup]   %3d  %s\n", n, $2; else print "[setup]   " $0; fflush() }' || true
  "$VENV/bin/python" -c "import acevis, sapien, rerun, viser, open3d, ray, pytest" || { echo "acevis install failed" >&2; exit 1; }
  say "checking the system libraries every installed shared object needs"
  "$VENV/bin/python" scripts/check_system_libs.py "$VENV" || exit 1
  echo "$want" > "$STAMP"
fi
say "ready: $VENV/bin/acevis --help"
