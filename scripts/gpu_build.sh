#!/usr/bin/env bash
# Builds bvhq's GPU library (gpu/include/bvhq_gpu.h, gpu/src/):
#
#   scripts/gpu_build.sh host OUTDIR          OUTDIR/libbvhq_gpu_host.so: the kernels' traversal
#                                             code on the CPU (one-lane warp), with c++; no GPU
#                                             or CUDA needed; and libbvhq_gpu_host_warp32.so,
#                                             32-lane warps emulated in lockstep (for tests)
#   scripts/gpu_build.sh cuda OUTDIR [ARCHS]  OUTDIR/libbvhq_gpu.so with nvcc; ARCHS is a
#                                             comma-separated list of SM versions
#                                             (default 90,80: H100/H200 and A100)
#
# nvcc comes from PATH, else from $CUDA_VENV (default target/cuda-venv): a Python virtual
# environment with NVIDIA's wheels nvidia-cuda-nvcc and nvidia-cuda-runtime, created here with
# pip when it does not exist. Compiling needs no GPU. Both builds forbid fused multiply-add
# (-ffp-contract=off, -fmad=false) so that hits are bit-identical to bvhq's scalar kernel.
# Environment: CXX (host compiler, default c++), NVCC (an nvcc to use), CUDA_VENV, PYTHON.
set -euo pipefail

die() {
    echo "gpu_build.sh: $*" >&2
    exit 1
}

usage() {
    sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="$root/gpu/src"
inc="$root/gpu/include"

[ $# -ge 2 ] || usage
what="$1"
out="$2"
mkdir -p "$out" || die "cannot create $out"
out="$(cd "$out" && pwd)"

case "$what" in
host)
    [ $# -eq 2 ] || usage
    cxx="${CXX:-c++}"
    command -v "$cxx" >/dev/null 2>&1 || die "no C++ compiler: '$cxx' is not on PATH (set CXX)"
    for lanes in 1 32; do
        lib="$out/libbvhq_gpu_host.so"
        [ "$lanes" = 1 ] || lib="$out/libbvhq_gpu_host_warp$lanes.so"
        "$cxx" -std=c++17 -O2 -fPIC -shared -ffp-contract=off -fno-fast-math \
            -Wall -Wextra -Werror -DBVHQ_GPU_HOST_WARP="$lanes" \
            -I"$inc" -o "$lib" "$src/host.cpp" ||
            die "the host build failed (compiler: $cxx, BVHQ_GPU_HOST_WARP=$lanes)"
        echo "$lib"
    done
    ;;
cuda)
    [ $# -le 3 ] || usage
    archs="${3:-90,80}"
    nvcc="${NVCC:-}"
    if [ -z "$nvcc" ] && command -v nvcc >/dev/null 2>&1; then
        nvcc="$(command -v nvcc)"
    fi
    if [ -z "$nvcc" ]; then
        venv="${CUDA_VENV:-$root/target/cuda-venv}"
        find_venv_nvcc() {
            [ -d "$venv" ] || return 0
            { find "$venv" -path '*/site-packages/nvidia/*/bin/nvcc' -type f 2>/dev/null || true; } | sort | tail -n 1
        }
        nvcc="$(find_venv_nvcc)"
        if [ -z "$nvcc" ]; then
            python="${PYTHON:-python3}"
            command -v "$python" >/dev/null 2>&1 || die "no nvcc on PATH and no $python to install one"
            echo "gpu_build.sh: no nvcc on PATH; installing nvidia-cuda-nvcc and nvidia-cuda-runtime into $venv" >&2
            [ -x "$venv/bin/pip" ] || "$python" -m venv "$venv" || die "cannot create the virtual environment $venv"
            "$venv/bin/pip" install --quiet nvidia-cuda-nvcc nvidia-cuda-runtime ||
                die "pip install nvidia-cuda-nvcc nvidia-cuda-runtime failed in $venv"
            nvcc="$(find_venv_nvcc)"
            [ -n "$nvcc" ] || die "the wheels installed, but no nvcc was found under $venv"
        fi
    fi
    [ -x "$nvcc" ] || die "nvcc '$nvcc' is not executable"
    # The wheels keep the runtime's headers and static library beside nvcc's own (nvidia/cuXX/
    # include, lib); pass them explicitly, as nvcc's defaults may not point there.
    cuda_home="$(cd "$(dirname "$nvcc")/.." && pwd)"
    extra=()
    [ -d "$cuda_home/include" ] && extra+=(-I"$cuda_home/include")
    [ -d "$cuda_home/lib" ] && extra+=(-L"$cuda_home/lib")
    [ -d "$cuda_home/lib64" ] && extra+=(-L"$cuda_home/lib64")
    gencode=()
    IFS=',' read -r -a arch_list <<<"$archs"
    for a in "${arch_list[@]}"; do
        [[ "$a" =~ ^[0-9]+[a-z]?$ ]] || die "bad architecture '$a' (expected e.g. 90 or 80)"
        gencode+=(-gencode "arch=compute_$a,code=sm_$a")
    done
    # PTX of the first architecture too, so newer GPUs can JIT it.
    gencode+=(-gencode "arch=compute_${arch_list[0]},code=compute_${arch_list[0]}")
    "$nvcc" -std=c++17 -O3 -fmad=false -prec-div=true -prec-sqrt=true -ftz=false \
        -cudart static -Xcompiler -fPIC,-ffp-contract=off -shared \
        "${gencode[@]}" "${extra[@]}" -I"$inc" \
        -o "$out/libbvhq_gpu.so" "$src/kernels.cu" ||
        die "the CUDA build failed (nvcc: $nvcc)"
    echo "$out/libbvhq_gpu.so"
    ;;
*)
    usage
    ;;
esac
