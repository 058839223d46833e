#!/usr/bin/env bash
# Idempotent set-up for a fresh Debian 12 machine: installs the system packages
# skyframe builds and runs against, only when they are missing.
set -euo pipefail

PACKAGES=(
  build-essential pkg-config
  clang libclang-dev            # opencv's binding generator and iceoryx2's bindgen
  libopencv-dev libopencv-contrib-dev opencv-data
  opencv-doc                    # samples/data: vtest.avi and photos of people for the detector tests
  fonts-dejavu-core             # the font plots are labelled with
  python3 python3-pip           # the independent MCAP reader of the recording tests
)

missing=()
for pkg in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$pkg")
  fi
done

if ((${#missing[@]})); then
  echo "setup: installing ${missing[*]}" >&2
  SUDO=""
  if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

# node and npm for the node-bebop client test: the machine's own when it has
# them (a newer Node.js than Debian's is fine), otherwise Debian's.
if ! command -v npm >/dev/null 2>&1; then
  echo "setup: installing nodejs npm" >&2
  SUDO=""
  if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends nodejs npm
fi

# The independent MCAP reader the recording tests use (tests/mcap_reader.py), and the
# independent Foxglove WebSocket client of the live-view tests (tests/live_client.py).
if command -v python3 >/dev/null 2>&1 && ! python3 -c "import mcap, mcap_protobuf, google.protobuf, websockets" 2>/dev/null; then
  echo "setup: installing the Python mcap reader and websockets" >&2
  # Debian 12's own python3 is "externally managed" (PEP 668): a --user install
  # there needs --break-system-packages; it only touches ~/.local.
  python3 -m pip install --quiet --user mcap mcap-protobuf-support protobuf websockets 2>/dev/null ||
    python3 -m pip install --quiet --user --break-system-packages mcap mcap-protobuf-support protobuf websockets
fi

# A third-party Bebop 2 client the emulator test flies (tests/bebop_pyparrot.rs).
# 1.5.20 is the release whose XML still has FlatTrim (shared/bebop2-protocol.md §3.1).
if command -v python3 >/dev/null 2>&1 && ! python3 -c "import pyparrot.Bebop" 2>/dev/null; then
  echo "setup: installing pyparrot 1.5.20" >&2
  python3 -m pip install --quiet --user pyparrot==1.5.20 untangle zeroconf 2>/dev/null ||
    python3 -m pip install --quiet --user --break-system-packages pyparrot==1.5.20 untangle zeroconf
fi

# A second third-party client (tests/bebop_node.rs): node-bebop from npm, kept
# outside the repository (the test sets NODE_PATH there).
NODE_PREFIX="$HOME/.cache/skyframe/node"
if [[ ! -d "$NODE_PREFIX/node_modules/node-bebop" ]]; then
  echo "setup: installing node-bebop 0.6.0 into $NODE_PREFIX" >&2
  mkdir -p "$NODE_PREFIX"
  npm install --prefix "$NODE_PREFIX" --no-audit --no-fund --silent node-bebop@0.6.0
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo not found; install Rust with rustup (https://rustup.rs) first" >&2
  exit 1
fi
