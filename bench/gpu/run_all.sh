#!/usr/bin/env bash
# Every GPU step of the open issues, in issue order, as one command that can be repeated: each call runs the
# steps that fit its time budget and whose files are there (bench/gpu/lib.sh), the next call goes on.
#   call 1: carry .warp-a and .fitgpu/anny_fit_body.pt.xz (62 MiB with the tree);
#           mkdir -p /tmp/warp-parts /tmp/stage && cp .warp-a/part.* /tmp/warp-parts/
#           && xz -d -c .fitgpu/anny_fit_body.pt.xz > /tmp/stage/anny_fit_body.pt
#   call 2: carry .warp-b, .fitgpu/cases, bench/scene_{default,smplx,kick75}_n1.npz, .plainref, .survivegpu
#           (7 paths, the run tool takes 8; 59 MiB); bash bench/gpu/run_all.sh
#   call 3: carry bench/scene_ag_n1.npz; bash bench/gpu/run_all.sh      (then again, carrying nothing, until every
#           step says done)
#   with little device time left, call 2 can carry only what resolves issues first: .warp-b,
#   .fitgpu/cases (or only its *_100000.npz), bench/scene_kick75_n1.npz and run
#   GPU_ONLY="fit_100000 check_cuda sh_device_tests kick75" GPU_BUDGET_S=... bash bench/gpu/run_all.sh
#   GPU_DRY=1 bash bench/gpu/run_all.sh: the same steps on this CPU first (bench/gpu/lib.sh), to find what would
#   fail there before a GPU call is spent on it
set -u
source bench/gpu/lib.sh  # the deadline of this call (the batches below keep it), $OUT, $GPU_DONE
# everything also into $OUT/run_all.log: a call's reply keeps only the tail of its output
exec > >(tee -a "$OUT/run_all.log") 2>&1
bash bench/gpu/fit.sh
bash bench/gpu/speed.sh
bash bench/gpu/survive.sh
echo "=== steps done on this machine: $(tr '\n' ' ' < "$GPU_DONE" 2>/dev/null)"
