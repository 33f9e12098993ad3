#!/usr/bin/env bash
# Runs each fuzz target for RUNS executions (default 1M) or MAX_SECONDS (default 1800), seeded with the bad-input corpus that
# `cargo test --release --test bad_input` writes and a few small shared models and textures.
# Crashes land in fuzz/artifacts/<target>/; copy them to tests/fuzz_crashes/ once fixed.
# Usage: fuzz/run.sh [RUNS] [TARGET...]   (needs `cargo install cargo-fuzz`; RUSTC_BOOTSTRAP lets
# the stable toolchain build with the sanitizer flags cargo-fuzz passes)
set -uo pipefail
cd "$(dirname "$0")"
runs=${1:-1000000}
shift || true
targets=("${@:-load_glb load_gltf_files decode_image}")
assets=${STYLENET_ASSETS:-../../shared/assets/gltf}
corpus=../target/tmp/bad-input-cli
export RUSTC_BOOTSTRAP=1

mkdir -p seeds/glb seeds/gltf seeds/image
if [ -d "$corpus" ]; then
  find "$corpus" -name '*.glb' -exec cp {} seeds/glb/ \;
  find "$corpus" -name '*.gltf' -exec cp {} seeds/gltf/ \; -exec cp {} seeds/glb/ \;
  find "$corpus" -name '*.png' -exec cp {} seeds/image/ \;
fi
[ -f "$assets/KenneyAlien.glb" ] && cp "$assets/KenneyAlien.glb" seeds/glb/
[ -f "$assets/KenneyTruckRed/Textures/colormap.png" ] && cp "$assets/KenneyTruckRed/Textures/colormap.png" seeds/image/

status=0
for target in ${targets[@]}; do
  case $target in load_glb) s=glb ;; load_gltf_files) s=gltf ;; *) s=image ;; esac
  mkdir -p "corpus/$target"
  echo "== $target ($runs runs)"
  if ! cargo fuzz run -O "$target" "corpus/$target" "seeds/$s" -- \
      -runs="$runs" -max_total_time="${MAX_SECONDS:-1800}" -max_len=65536 -rss_limit_mb=2048 -timeout=10 -print_final_stats=1 2>&1 | tail -40; then
    status=1
  fi
done
exit $status
