#!/usr/bin/env bash
# One GPU call after staging .warp-a (see ../shared/gpu/README.md): Warp + gsplat, then the
# benchmarks and evaluations whose numbers bench/NOTES.md quotes.
#   call 1: carry .warp-a + bench/scene_eval_walk{,_ground,_cmu}.npz; copy the scenes to /tmp/scenes
#   call 2: carry .warp-b .gsplat bench/table3_n1.npz bench/table3_n4.npz; bash bench/gpu/batch.sh
# (CODE=<folder> runs another copy of the code, e.g. a snapshot taken while the tree is being edited.) Each step has its own time limit
# so a slow one cannot take the others' output with it. Writes under $OUT.
set -u
cp .warp-b/part.* /tmp/warp-parts/ && mkdir -p /tmp/site && cat /tmp/warp-parts/part.* | xz -d | tar x -C /tmp/site
python3 -m pip install -q --no-index --no-deps --target /tmp/gs .gsplat/*.whl
export PYTHONPATH=/tmp/site:/tmp/gs:${CODE:-$PWD} TORCH_CUDA_ARCH_LIST=9.0 MAX_JOBS=16 WARP_CACHE_PATH=$PWD/.cache/warp
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
S=/tmp/scenes
step() { local limit=$1; shift; echo "=== $* (limit ${limit}s)"; local t0=$(date +%s); timeout "$limit" "$@"; echo "=== rc=$? in $(( $(date +%s) - t0 )) s"; }
step 75 python3 ${CODE:-.}/scripts/evaluate.py $S/scene_eval_walk.npz --no-ground --methods basic,decoupled --frames 100,200,300,400 --device cuda --out $OUT/eval_walk
step 40 python3 ${CODE:-.}/scripts/evaluate.py $S/scene_eval_walk_ground.npz --methods basic,decoupled --frames 100,200,300,400 --device cuda --out $OUT/eval_walk_ground
step 40 python3 ${CODE:-.}/scripts/evaluate.py $S/scene_eval_walk_cmu.npz --no-ground --methods basic,decoupled --frames 35,70,105,140 --device cuda --out $OUT/eval_walk_cmu
step 120 python3 ${CODE:-.}/scripts/benchmark.py 'bench/table3_n{n}.npz' --avatars 1,4 --device cuda --frames 8 --warmup 2 --repeats 20 --out $OUT/table3
step 45 bash -c "cd ${CODE:-.} && PYTHONPATH=$PYTHONPATH:$PWD/bench/gpu/shim python3 $PWD/bench/gpu/check_cuda.py"
step 40 python3 -c "from pipeline.benchmark import load_bench_scene as L, benchmark_simulation as B; s, st = L('bench/table3_n1.npz'); o = st['solver_options']; [print('active_region', a, B(s, device='cuda', frames=3, warmup_frames=1, options={**o, 'active_region': a})) for r in range(2) for a in (True, False)]"
step 30 python3 -m pipeline.render_bench --device cuda --gaussians 300000 --width 1920 --height 1080 --frames 20 --modes host8,full,rgb8,device
step 150 python3 -m pipeline.compare_gsplat --gaussians 300000 --width 1920 --height 1080 --frames 20 --out $OUT/gsplat_300k_1080p.json
step 40 python3 -m pipeline.compare_gsplat --scene bench/table3_n1.npz --width 512 --height 512 --frames 20 --out $OUT/gsplat_scene_512.json
