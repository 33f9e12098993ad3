#!/usr/bin/env bash
# Builds the page's wasm into web/pkg (git-ignored): cargo -> wasm-bindgen -> wasm-opt.
# Usage: tools/build-web.sh        (from anywhere; needs wasm-bindgen 0.2.130 and `npm install`)
set -euo pipefail
cd "$(dirname "$0")/.."

WASM=target/wasm32-unknown-unknown/release/stylenet.wasm
OUT=web/pkg
OPT=node_modules/.bin/wasm-opt

size() { stat -c %s "$1" 2>/dev/null || stat -f %z "$1"; }

cargo build --release --target wasm32-unknown-unknown --lib

if ! command -v wasm-bindgen >/dev/null; then
  echo "error: wasm-bindgen not found: cargo install wasm-bindgen-cli --version 0.2.130" >&2
  exit 1
fi
rm -rf "$OUT"
wasm-bindgen --target web --out-dir "$OUT" "$WASM"

BG="$OUT/stylenet_bg.wasm"
before=$(size "$BG")
if [ -x "$OPT" ]; then
  # Rust's wasm32 target emits bulk-memory, non-trapping float-to-int, sign-ext, mutable-globals
  # and multivalue/reference-types ops by default; wasm-opt must be told it may keep them.
  "$OPT" -Oz \
    --enable-bulk-memory --enable-nontrapping-float-to-int --enable-sign-ext \
    --enable-mutable-globals --enable-reference-types --enable-multivalue \
    "$BG" -o "$BG.opt"
  mv "$BG.opt" "$BG"
else
  echo "warning: $OPT missing (run npm install); web/pkg is not size-optimized" >&2
fi
after=$(size "$BG")
echo "wasm: $before bytes after wasm-bindgen, $after bytes after wasm-opt -Oz ($((before / 1024)) KiB -> $((after / 1024)) KiB)"
