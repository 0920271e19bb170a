#!/usr/bin/env bash
# One run of the GPU measurements on a machine with an NVIDIA GPU, in a few minutes:
#   1. the GPU library: built there with nvcc when it has one, else the one built here
#      (scripts/gpu_build.sh cuda target/gpu);
#   2. hits: the bunny and the dragon (sweep_sah trees, diffuse and shadow rays at 1024x768),
#      the CPU scalar kernel's hit files against `bvhq gpu trace --check-hits` (every ray equal);
#   3. speed: `bvhq gpu trace` on the dragon's diffuse rays (ns/ray, Grays/s, both modes);
#   4. the study's GPU cells (gpu_scalar, gpu_simd) on a few scenes x every builder, its
#      results.csv and report.md.
# Everything goes to $OUT (default out-gpu): log.txt, nvidia-smi.txt, the JSON of each
# `bvhq gpu trace`, and study/ (rows and report).
#
# Needs the bvhq executable built elsewhere (no Rust toolchain is needed here):
# BVHQ=path/to/bvhq (default target/release/bvhq), and the real scenes in
# ${BVHQ_SHARED:-../shared}/scenes. BVHQ_GPU_DRYRUN=1 runs the same steps small, e.g. with the
# host build of the kernels (BVHQ_GPU_LIB=.../libbvhq_gpu_host.so) on a machine without a GPU,
# to check the script itself.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-out-gpu}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
BVHQ=${BVHQ:-target/release/bvhq}
SCENES=${BVHQ_SHARED:-../shared}/scenes
WORK=$(mktemp -d)
LOG="$OUT/log.txt"
failures=0
log() { echo "[$(date -u +%T)] $*" | tee -a "$LOG"; }
step() {  # step NAME CMD...: runs CMD, its output to the log; a failure is counted, not fatal
  local name=$1; shift
  log "== $name: $*"
  if "$@" >>"$LOG" 2>&1; then log "   $name: ok"; else log "   $name: FAILED (exit $?)"; failures=$((failures + 1)); fi
}
if [ "${BVHQ_GPU_DRYRUN:-0}" = 1 ]; then
  RES=64x48; STUDY_RES=32x24; GPU_RES=64x48; SCENE_SET="zoo:scanned:3000:1,zoo:conference:4000:1"
  CHECK="zoo:scanned:3000:1"; SPEED="zoo:scanned:3000:1"; REPS=2
else
  RES=1024x768; STUDY_RES=96x72; GPU_RES=1024x768; REPS=7
  SCENE_SET="$SCENES/tinybvh-bunny.ply,zoo:conference:100000:1,zoo:scanned:100000:1"
  CHECK="$SCENES/tinybvh-bunny.ply $SCENES/stanford-dragon.ply"; SPEED="$SCENES/stanford-dragon.ply"
fi
log "bvhq GPU run: $(git rev-parse --short HEAD 2>/dev/null || echo '?'), $($BVHQ --version), $(nproc) CPUs"
nvidia-smi >"$OUT/nvidia-smi.txt" 2>&1 || log "no nvidia-smi"

# 1. The library.
if [ -z "${BVHQ_GPU_LIB:-}" ]; then
  if command -v nvcc >/dev/null && bash scripts/gpu_build.sh cuda "$WORK/gpu" >>"$LOG" 2>&1; then
    export BVHQ_GPU_LIB="$WORK/gpu/libbvhq_gpu.so"; log "library built here with $(nvcc --version | tail -1)"
  else
    export BVHQ_GPU_LIB="$PWD/target/gpu/libbvhq_gpu.so"; log "library carried: $BVHQ_GPU_LIB"
  fi
fi
step "gpu info" "$BVHQ" gpu info

# 2. Hits: CPU scalar kernel against the GPU, every ray.
for spec in $CHECK; do
  name=$(basename "$spec" .ply | tr ':' '_')
  step "build $name" "$BVHQ" build "$spec" --builder sweep_sah --out "$WORK/$name.bvhq"
  for kind in diffuse shadow; do
    step "rays $name $kind" "$BVHQ" rays "$spec" --kind "$kind" --res "$RES" --spp 1 --out "$WORK/$name-$kind.rays"
    step "cpu hits $name $kind" "$BVHQ" trace "$WORK/$name.bvhq" --rays "$WORK/$name-$kind.rays" --kernel scalar \
      --reps 1 --warmup 0 --hits "$WORK/$name-$kind.hits"
    step "gpu check $name $kind" "$BVHQ" gpu trace "$WORK/$name.bvhq" --rays "$WORK/$name-$kind.rays" --mode both \
      --reps 3 --check-hits "$WORK/$name-$kind.hits" --json "$OUT/check-$name-$kind.json"
  done
done

# 3. Speed on the dragon's diffuse rays (the tree and rays of step 2), both variants.
for spec in $SPEED; do
  name=$(basename "$spec" .ply | tr ':' '_')
  for variant in speculative while_while; do
    step "speed $name $variant" "$BVHQ" gpu trace "$WORK/$name.bvhq" --rays "$WORK/$name-diffuse.rays" --mode both \
      --variant "$variant" --reps "$REPS" --json "$OUT/speed-$name-$variant.json"
  done
done

# 4. The study's GPU cells.
step "study" "$BVHQ" study --scenes "$SCENE_SET" --kernels gpu_scalar,gpu_simd --res "$STUDY_RES" --gpu-res "$GPU_RES" \
  --rays-per-pixel 1 --reps "$REPS" --no-rotated --no-layout-test --out "$WORK/study"
mkdir -p "$OUT/study"
cp "$WORK"/study/{results.csv,report.md,validation.csv,config.json} "$OUT/study/" 2>>"$LOG"
log "done: $failures failed steps"
rm -rf "$WORK"
[ "$failures" = 0 ]
