#!/usr/bin/env bash
# One-shot GPU check: on a machine with an NVIDIA or AMD OpenCL platform, first run the offline
# GPU compile check (benchmarks/gpu_compile.py: clang-15 + libclc, ptxas; skipped where those
# tools are missing), say whether a GPU platform is found, record the driver's own register
# counts for every GPU-profile kernel variant (benchmarks/driver_registers.py; NVIDIA:
# -cl-nv-verbose build logs), run the OpenCL core of the test suite on it and the two
# host-to-host benchmarks, and write everything into one results file.  Sized to finish in
# under 10 minutes.
#
#   bash benchmarks/device_check.sh [OUTDIR]          # OUTDIR default: $OUT, else benchmarks/results
#   DEVICE_CHECK_DRY_RUN=1 bash benchmarks/device_check.sh /tmp/x   # any OpenCL device (PoCL), small sizes
#
# Python packages missing on the machine can travel as wheels in .whl/ (installed into
# /tmp/site first).  The package runs from a copy of the checkout with kernels/ placed where
# an installed wheel has them (defocus_cl/kernels), so nothing is built or downloaded.
# The GPU is chosen through PYOPENCL_CTX (its platform index); set PYOPENCL_CTX yourself to
# pick another device.
set -uo pipefail
top="$(cd "$(dirname "$0")/.." && pwd)"
outdir="${1:-${OUT:-$top/benchmarks/results}}"
mkdir -p "$outdir"
report="$outdir/device_check.md"
dry="${DEVICE_CHECK_DRY_RUN:-0}"
export PYTHONUNBUFFERED=1
py="${PYTHON:-python3}"

if [ -d "$top/.whl" ] && ls "$top"/.whl/*.whl >/dev/null 2>&1; then
    "$py" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site \
        "$top"/.whl/*.whl || { echo "device_check: installing .whl/ failed"; exit 1; }
    export PYTHONPATH="/tmp/site${PYTHONPATH:+:$PYTHONPATH}"
fi
site="$(mktemp -d)"
trap 'rm -rf "$site"' EXIT
cp -r "$top/defocus_cl" "$site/defocus_cl"
rm -rf "$site/defocus_cl/kernels"
cp -r "$top/kernels" "$site/defocus_cl/kernels"
export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"

# run_step LIMIT CMD...: CMD under a LIMIT-second timeout; sets step_out (stdout and stderr),
# step_rc and step_s (wall seconds), and prints the output's last lines
run_step() {
    local t0; t0=$(date +%s)
    step_out="$(timeout "$1" "${@:2}" 2>&1)"
    step_rc=$?
    step_s=$(( $(date +%s) - t0 ))
    echo "$step_out" | tail -3
}

{
    echo "# Device check"
    echo
    echo "- date: $(date -u +%Y-%m-%dT%H:%MZ); commit $(git -C "$top" rev-parse --short HEAD 2>/dev/null || echo '?')"
    echo "- host: $(uname -srm), $(nproc) cores; dry run: $dry"
    command -v nvidia-smi >/dev/null 2>&1 && echo "- nvidia-smi: $(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>&1 | head -1)"
} > "$report"

# 0. the offline compile check (no GPU needed), the same as CI's .ci/gpu_compile: exit 2 when
#    clang-15 / libclc / ptxas are not on this machine (skipped), 1 on a compile error
run_step 240 "$py" "$top/benchmarks/gpu_compile.py" --check --out "$outdir/device_gpu_compile.md" \
    --json "$outdir/device_gpu_compile.json"
gc_out="$step_out" gc_rc=$step_rc
{
    echo
    echo "## Offline GPU compile check ($step_s s, exit $gc_rc)"
    echo
    if [ "$gc_rc" = 2 ]; then
        echo "Skipped: $(echo "$gc_out" | grep 'missing tools' | head -1)"
    elif [ -s "$outdir/device_gpu_compile.md" ]; then
        grep -E '^- (clang|libclc|ptxas):' "$outdir/device_gpu_compile.md"
        echo
        grep -E '^Compile failures' "$outdir/device_gpu_compile.md"
        echo
        sed -n '/^## Per kernel/,/^## Every/p' "$outdir/device_gpu_compile.md" | sed '$d' | sed 's/^## /### /'
        echo "Every variant: \`device_gpu_compile.md\`."
    fi
    if [ "$gc_rc" = 1 ]; then echo '```'; echo "$gc_out" | grep -v '^ *#[0-9]' | tail -40; echo '```'; fi
} >> "$report"

# 1. which OpenCL platforms exist, and pick the GPU one
platforms="$("$py" - <<'PY' 2>&1
import pyopencl as cl
try:
    plats = cl.get_platforms()
except cl.Error as exc:
    print(f"NO PLATFORM ({exc})")
    raise SystemExit(0)
gpu = None
for i, p in enumerate(plats):
    for d in p.get_devices():
        kind = cl.device_type.to_string(d.type)
        print(f"platform {i}: {p.name.strip()} | device: {d.name.strip()} | {kind} | "
              f"{d.global_mem_size / 2**30:.1f} GiB | OpenCL {d.version.strip()}")
        if gpu is None and d.type & cl.device_type.GPU and any(v in p.name for v in ("NVIDIA", "AMD")):
            gpu = i
print(f"GPU_PLATFORM={'' if gpu is None else gpu}")
PY
)"
echo "$platforms"
gpu_platform="$(echo "$platforms" | sed -n 's/^GPU_PLATFORM=//p')"
{
    echo
    echo "## OpenCL platforms"
    echo
    echo '```'
    echo "$platforms" | grep -v '^GPU_PLATFORM='
    echo '```'
    echo
    if [ -n "$gpu_platform" ]; then
        echo "NVIDIA/AMD OpenCL platform found: **yes** (platform $gpu_platform)."
    else
        echo "NVIDIA/AMD OpenCL platform found: **no**$([ "$dry" = 1 ] && echo ' (dry run: using the default device)')."
    fi
} >> "$report"
if [ -z "$gpu_platform" ] && [ "$dry" != 1 ]; then
    echo "device_check: no NVIDIA/AMD OpenCL platform; nothing ran on a GPU (see $report)"
    exit 2
fi
[ -n "$gpu_platform" ] && export PYOPENCL_CTX="${PYOPENCL_CTX:-$gpu_platform:0}"

# 2. the driver's own counts: every GPU-profile variant built on that device (NVIDIA: with
#    -cl-nv-verbose, its log's "Used N registers" lines), beside the offline ptxas counts of step 0
run_step 180 "$py" -P "$top/benchmarks/driver_registers.py" --out "$outdir/device_driver_registers.md" \
    --offline "$outdir/device_gpu_compile.json"
dr_out="$step_out" dr_rc=$step_rc
{
    echo
    echo "## Driver register counts ($step_s s, exit $dr_rc)"
    echo
    if [ -s "$outdir/device_driver_registers.md" ]; then
        sed '1,2d; s/^## /### /' "$outdir/device_driver_registers.md"
        echo "Build logs: \`device_driver_registers.md.logs.txt\`."
    else
        echo '```'; echo "$dr_out" | tail -20; echo '```'
    fi
} >> "$report"

# 3. the OpenCL core of the suite (every model, every kernel) on that device
tests=(tests/test_models.py tests/test_cl_convolve.py tests/test_plan.py tests/test_ray_shortcut.py
       tests/test_zero_copy.py tests/test_opencl_backend.py tests/test_properties.py tests/test_kernel_sources.py)
cd "$top"
run_step 300 "$py" -P -m pytest -q -p no:cacheprovider -k opencl "${tests[@]}"
test_out="$step_out" rc=$step_rc
{
    echo
    echo "## OpenCL tests ($step_s s, exit $rc)"
    echo
    echo "\`python -m pytest -q -k opencl ${tests[*]}\`"
    echo
    echo '```'
    echo "$test_out" | grep -E "passed|failed|error|FAILED|ERROR|OpenCL device" | tail -25
    echo '```'
} >> "$report"

# 4. the benchmarks, host arrays in and out (the device is whatever PYOPENCL_CTX names)
if [ "$dry" = 1 ]; then size=256; repeat=2; else size=4096; repeat=5; fi
for bench in "bench_blur.py --size $size --repeat $repeat --no-fft --out $outdir/device_bench_blur.md" \
             "bench_render.py --size $size --repeat $repeat --out $outdir/device_bench_render.md"; do
    t0=$(date +%s)
    timeout 240 "$py" -P "$top"/benchmarks/$bench > "$outdir/bench.log" 2>&1
    brc=$?
    name="${bench%% *}"
    md="$(echo "$bench" | sed -n 's/.*--out \([^ ]*\).*/\1/p')"
    {
        echo
        echo "## $name ($(( $(date +%s) - t0 )) s, exit $brc)"
        echo
        if [ -s "$md" ]; then sed 's/^# /### /' "$md"; else echo '```'; tail -20 "$outdir/bench.log"; echo '```'; fi
    } >> "$report"
done
rm -f "$outdir/bench.log"
echo "device_check: wrote $report"
[ "$rc" = 0 ] && [ "$gc_rc" != 1 ] && [ "$dr_rc" = 0 ]
