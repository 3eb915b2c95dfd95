# Sourced by the bench/gpu/*.sh batches: Warp from the staged parts, the environment, and `step`, which runs
# a step once per machine within the call's time budget, so a batch cut short by a call's limit goes on
# where it stopped when the same command runs again (on the same, still warm machine).
#   GPU_BUDGET_S: seconds this call may spend on steps (default 560; the call's limit is 600)
#   GPU_ONLY: space-separated step names: this call runs only those (the rest wait; for a short device budget)
#   step NAME LIMIT_S NEEDS CMD...: NEEDS is a space-separated list of files the step reads ('-': none); a
#     step whose files are not there yet waits for a later call, one done (any exit status) is not re-run.
[ -d /tmp/site/warp ] || { [ -f .warp-b/part.01 ] && cp .warp-b/part.* /tmp/warp-parts/ && mkdir -p /tmp/site \
  && cat /tmp/warp-parts/part.* | xz -d | tar x -C /tmp/site; }
export PYTHONPATH=/tmp/site:$PWD WARP_CACHE_PATH=$PWD/.cache/warp PYTHONUNBUFFERED=1
: "${GPU_DEADLINE:=$(( $(date +%s) + ${GPU_BUDGET_S:-560} ))}"
export GPU_DEADLINE
GPU_DONE=/tmp/gpu_steps_done
# files carried in this call, kept in /tmp/stage for later calls: scenes, caches, the reference, Anny's body
mkdir -p /tmp/stage
for f in bench/scene_*_n1.npz .plainref/plain_dense_mpm.py .survivegpu/*.tar.xz; do
  [ -f "$f" ] && [ ! -f "/tmp/stage/$(basename "$f")" ] && cp "$f" /tmp/stage/
done
[ -f .fitgpu/anny_fit_body.pt.xz ] && [ ! -f /tmp/stage/anny_fit_body.pt ] && xz -d -c .fitgpu/anny_fit_body.pt.xz > /tmp/stage/anny_fit_body.pt
for f in .fitgpu/fitcase_*.npz; do [ -f "$f" ] && mkdir -p /tmp/fitcases && cp -n "$f" /tmp/fitcases/; done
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
  echo "=== $name (limit ${limit} s)"
  timeout "$limit" "$@"
  echo "=== $name: rc=$? in $(( $(date +%s) - now )) s"
  echo "$name" >> "$GPU_DONE"
}
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
