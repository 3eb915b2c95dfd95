# Sourced by the bench/gpu/*.sh batches: Warp from the staged parts, the environment, and `step`, which runs
# a step once per machine within the call's time budget, so a batch cut short by a call's limit goes on
# where it stopped when the same command runs again (on the same, still warm machine).
#   GPU_BUDGET_S: seconds this call may spend on steps (default 560; the call's limit is 600)
#   GPU_ONLY: space-separated step names: this call runs only those (the rest wait; for a short device budget)
#   step NAME LIMIT_S NEEDS CMD...: NEEDS is a space-separated list of files the step reads ('-': none); a
#     step whose files are not there yet waits for a later call, one done (any exit status) is not re-run.
#   GPU_DRY=1: the same batch on this CPU, to find what would fail there before a GPU call is spent on it (an import
#     the image lacks, a name, a path): device cpu, the image's missing packages blocked (bench/gpu/image/), every
#     step cut at DRY_LIMIT_S (default 150; rc=124 is a step cut while running), $OUT /tmp/gpu_dry_out, steps done
#     in /tmp/gpu_dry_steps_done (remove it to run them again).
export PYTHONUNBUFFERED=1
if [ "${GPU_DRY:-0}" = 1 ]; then
  DEV=cpu TEST_DEV=cpu GPU_DONE=/tmp/gpu_dry_steps_done
  export PYTHONPATH=$PWD/bench/gpu/image:$PWD OUT=${OUT:-/tmp/gpu_dry_out}
  mkdir -p "$OUT"
  : "${GPU_BUDGET_S:=36000}"
else
  DEV=cuda TEST_DEV=cuda:0 GPU_DONE=/tmp/gpu_steps_done
  [ -d /tmp/site/warp ] || { [ -f .warp-b/part.01 ] && cp .warp-b/part.* /tmp/warp-parts/ && mkdir -p /tmp/site \
    && cat /tmp/warp-parts/part.* | xz -d | tar x -C /tmp/site; }
  export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=$PWD/.cache/warp
fi
: "${GPU_DEADLINE:=$(( $(date +%s) + ${GPU_BUDGET_S:-560} ))}"
export GPU_DEADLINE
# The image's pytest where it has one (KINDS.md lists it), else bench/gpu/shim (on PYTHONPATH it would shadow the real one)
if python3 -c 'import pytest' 2>/dev/null; then PYTEST_SHIM=; else PYTEST_SHIM=:$PWD/bench/gpu/shim; fi
# files carried in this call, kept in /tmp/stage for later calls: scenes with their settings (.bench.json: without
# it a scene runs with the SolverOptions defaults), caches, the reference, Anny's body
mkdir -p /tmp/stage
for f in bench/scene_*_n1.npz bench/scene_ag4_n4.npz bench/scene_*.bench.json .plainref/plain_dense_mpm.py .survivegpu/*.tar.xz; do
  [ -f "$f" ] && [ ! -f "/tmp/stage/$(basename "$f")" ] && cp "$f" /tmp/stage/
done
[ -f .fitgpu/anny_fit_body.pt.xz ] && [ ! -f /tmp/stage/anny_fit_body.pt ] && xz -d -c .fitgpu/anny_fit_body.pt.xz > /tmp/stage/anny_fit_body.pt
for f in .fitgpu/cases/fitcase_*.npz; do [ -f "$f" ] && mkdir -p /tmp/fitcases && cp -n "$f" /tmp/fitcases/; done
step() {
  local name=$1 limit=$2 needs=$3 now f
  shift 3
  if grep -qxF "$name" "$GPU_DONE" 2>/dev/null; then echo "=== $name: done in an earlier call"; return 0; fi
  if [ -n "${GPU_ONLY:-}" ] && [[ " $GPU_ONLY " != *" $name "* ]]; then echo "=== $name: not in GPU_ONLY, waits"; return 0; fi
  for f in $needs; do [ "$f" = - ] || [ -e "$f" ] || { echo "=== $name: waits for $f (carry it)"; return 0; }; done
  now=$(date +%s)
  if [ $(( now + limit )) -gt "$GPU_DEADLINE" ]; then
    echo "=== $name: left for the next call (limit ${limit} s, $(( GPU_DEADLINE - now )) s left)"; return 0
  fi
  [ "${GPU_DRY:-0}" = 1 ] && limit=${DRY_LIMIT_S:-150}
  echo "=== $name (limit ${limit} s)"
  timeout "$limit" "$@"
  echo "=== $name: rc=$? in $(( $(date +%s) - now )) s"
  echo "$name" >> "$GPU_DONE"
}
[ "${GPU_DRY:-0}" = 1 ] || nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
