#!/usr/bin/env bash
# Issue 15's stress map and resume on CUDA, issue 13's paper scenes at full size, and issue 14's skip_idle end
# to end on CUDA. Run while Warp is staged (bench/gpu/lib.sh):
#   prepare here: python scripts/stress_test.py --cache-dir .stresscache --prepare-only
#                 python bench/gpu/paper_scenes.py prepare .papercache    (+ configs/default.yaml's full-size scene:
#                   python -c "from pipeline.config import load_config; from pipeline.cache import prepare_scene_cached;
#                              prepare_scene_cached(load_config('configs/default.yaml'), '.papercache')")
#                 mkdir -p .survivegpu && tar cf - .stresscache | xz -9 > .survivegpu/stresscache.tar.xz
#                 && tar cf - .papercache | xz -9 -T2 > .survivegpu/papercache.tar.xz     (all git-ignored)
#   call: carry .survivegpu; bash bench/gpu/survive.sh      SKIP_ROUNDS (default 2): skip_idle on/off pairs
set -u
source bench/gpu/lib.sh
S=/tmp/stage
quiet="grep -v '^Warp\|^   \|Module .* load on device'"
[ -d /tmp/stresscache ] || { [ -f $S/stresscache.tar.xz ] && mkdir -p /tmp/stresscache && tar xJf $S/stresscache.tar.xz -C /tmp/stresscache --strip-components 1; }
[ -d /tmp/papercache ] || { [ -f $S/papercache.tar.xz ] && mkdir -p /tmp/papercache && tar xJf $S/papercache.tar.xz -C /tmp/papercache --strip-components 1; }
# simulate_and_render.py's cache (the resume's SIGKILL run, the skip_idle runs); a dry run adds the scenes to this
# checkout's own cache instead of replacing it
mkdir -p outputs
if [ "${GPU_DRY:-0}" = 1 ]; then mkdir -p outputs/cache && cp -n /tmp/papercache/* outputs/cache/; else ln -sfn /tmp/papercache outputs/cache; fi
step stress 200 /tmp/stresscache bash -c "python3 scripts/stress_test.py --device $DEV --cache-dir /tmp/stresscache --out /tmp/stress --quiet 2>&1 | $quiet; cp /tmp/stress/stress.csv /tmp/stress/stress.md /tmp/stress/stress_heatmap.png $OUT/"
step resume 150 /tmp/papercache bash -c "python3 bench/gpu/resume_cuda.py --device $DEV --cache-dir outputs/cache --out /tmp/resume 2>&1 | $quiet | grep -v stderr_tail; cp /tmp/resume/resume_cuda.json $OUT/"
step paper 240 /tmp/papercache bash -c "python3 bench/gpu/paper_scenes.py run /tmp/papercache --device $DEV --out /tmp/paper 2>&1 | $quiet; cp /tmp/paper/claims.json $OUT/; cd /tmp/paper && tar czf $OUT/paper_metrics.tar.gz */metrics.json"
for r in $(seq "${SKIP_ROUNDS:-2}"); do for s in true false; do
  step "skip_idle_${s}_$r" 60 /tmp/papercache bash -c "python3 scripts/simulate_and_render.py configs/default.yaml --device $DEV --no-render --quiet --set sim.skip_idle=$s --out /tmp/skip_${s}_$r > /dev/null 2>&1; python3 -c \"import json; m = json.load(open('/tmp/skip_${s}_$r/metrics.json')); t = m['timing']; print('skip_idle=$s', 'total_s', round(t['total_s'], 2), 'sim_s', round(t['sim_s'], 2), 'substeps', t['substeps'], 'mean75', m['per_frame'][-1]['mean_m'])\""
done; done
