#!/usr/bin/env bash
# One entry point for a fresh Debian machine: installs what is missing, builds, then
#   tools/dev.sh serve   builds native + page, serves it on 127.0.0.1 (opens on the demo pair)
#   tools/dev.sh demo    writes the built-in demo pair's result to out/demo.glb
#   tools/dev.sh test    the whole test suite (native on lavapipe, then headless Chromium)
#   tools/dev.sh setup   only the installs
# Set STYLENET_ASSETS to the shared glTF models (default ../shared/assets/gltf).
set -euo pipefail
cd "$(dirname "$0")/.."

# Mesa's Vulkan loader warns on every device creation without it.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"

log() { printf '\033[1m== %s\033[0m\n' "$*" >&2; }

as_root() {
  if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
    echo "need root for: $*" >&2; return 1; fi
}

setup() {
  # python3-venv: tools/weights.sh converts the style network's weights in a venv of its own.
  local pkgs=(mesa-vulkan-drivers libvulkan1 chromium chromium-driver python3-venv) missing=()
  for p in "${pkgs[@]}"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if [ ${#missing[@]} -gt 0 ]; then
    log "apt: installing ${missing[*]}"
    as_root apt-get update -qq
    as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  fi
  if ! rustup target list --installed | grep -q wasm32-unknown-unknown; then
    log "rustup: adding wasm32-unknown-unknown"
    rustup target add wasm32-unknown-unknown
  fi
  # wasm-bindgen-cli must equal the wasm-bindgen crate in Cargo.lock (the ABI is versioned).
  local want have
  want=$(awk '/^name = "wasm-bindgen"$/{getline; gsub(/version = |"/,""); print; exit}' Cargo.lock)
  have=$(wasm-bindgen --version 2>/dev/null | awk '{print $2}' || true)
  if [ "$have" != "$want" ]; then
    log "cargo: installing wasm-bindgen-cli $want (have: ${have:-none}; takes a few minutes once)"
    cargo install -q wasm-bindgen-cli --version "$want"
  fi
  if [ ! -d node_modules/playwright-core ] || [ package-lock.json -nt node_modules/.package-lock.json ]; then
    log "npm: installing test tools"
    npm ci --no-audit --no-fund --silent
  fi
}

build() {
  log "cargo: building the native CLI"
  cargo build --release --locked
  log "building the page (wasm)"
  bash tools/build-web.sh
}

case "${1:-}" in
  setup) setup ;;
  serve)
    setup; tools/weights.sh; build
    exec target/release/stylenet serve --port "${PORT:-8080}" --root . ;;
  demo)
    setup
    tools/weights.sh
    cargo build --release --locked
    mkdir -p out
    exec target/release/stylenet demo -o out/demo.glb ;;
  test)
    start=$(date +%s)
    setup; build
    log "style network weights and onnxruntime reference fixtures"
    tools/weights.sh fixtures
    log "native tests (lavapipe)"
    cargo test --release --locked
    log "browser tests (headless Chromium)"
    npm run --silent test:browser
    log "all tests passed in $(( $(date +%s) - start )) s" ;;
  *)
    echo "usage: tools/dev.sh serve|demo|test|setup" >&2; exit 2 ;;
esac
