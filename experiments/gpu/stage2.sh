#!/usr/bin/env bash
# Issue 12, stage 2 on one GPU, one device call: where an iteration's time goes
# and the first levers, all on hopper, 10 seeds, the paper's 400-300 nets.
#   bash experiments/gpu/stage2.sh split     base / command buffers / env only / 32 envs / 1 eval episode
#   bash experiments/gpu/stage2.sh withpeer  rejax's TD3 at 10 seeds first (stage 1's peer row),
#       then ours at num_envs=1 and the split rows, for a session with one call
#   bash experiments/gpu/stage2.sh second    rejax and ours at 1 seed, reset pool, 1 eval episode, 64 envs
#   bash experiments/gpu/stage2.sh profile   device time per loop body and source op (bench --dump,
#       then experiments/kernels.py on the device: the raw profile stays there) at num_envs 16,
#       a rerun from the compilation cache, Adam on flat vectors, and .base/prescan (make_base.sh)
#   bash experiments/gpu/stage2.sh bases     this code beside .base/s5start, presample, preflat
#   bash experiments/gpu/stage2.sh profile2  this code and the btd3,td3 group program at num_envs
#       32, the nets at float32 and bf16 (NOTES 18), the init unoptimized (NOTES 22), GEMM
#       autotuning off (NOTES 16)
#   bash experiments/gpu/stage2.sh faults    NOTES 32's cost: this code and .base/prefault, alternated
#   bash experiments/gpu/stage2.sh flags     XLA's GEMM-fusion flags on the update's kernels at
#       num_envs 32 (NOTES 34), this code's row first and last
#   bash experiments/gpu/stage2.sh profile3  unsafe_rbg keys, the overlapped compile (NOTES 13),
#       MinAtar's and num_envs=1's profiles
# Each bench row is one compile (~1 min on an H100) and 4 timed chunks. Packs
# /tmp/res into $OUT/results.tgz after every row, so a time-out keeps what finished.
source "$(dirname "$0")/common.sh"
versions
BA="env=hopper --seeds 10 --chunks 3"  # every row's bench arguments
B="python3 experiments/bench.py $BA"
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL --xla_gpu_graph_min_graph_size=1"
row() {  # name, then bench args
  local name=$1; shift
  $B "$@" --out $R/$name.json 2>&1 | quiet | tail -3 | tee $R/$name.log
  pack
}
prof() {  # name, then bench args ($B): timing, HLO and a profile, split on the device. Command
  # buffers off: inside one, kernels lose their HLO names (openxla/xprof#3070). Off, the
  # step is ~1.9x slower (prof_e16 against new_e16, session 27): time that row apart
  local name=$1; shift
  XLA_FLAGS=--xla_gpu_enable_command_buffer= $B "$@" --dump $R/dump_$name --out $R/prof_$name.json 2>&1 | quiet | tail -2 | tee $R/prof_$name.log
  python3 experiments/kernels.py $R/dump_$name --out $R/kernels_$name.md 2>&1 | tail -60 | tee $R/kernels_$name.log
  rm -rf $R/dump_$name/profile_s*
  pack
}
mode=${1:-split}
if [ "$mode" = withpeer ]; then
  python3 experiments/peers/rejax_td3.py --seeds 10 --steps 32768 --out $R/rejax10.json 2>&1 | quiet | tail -3 | tee $R/rejax10.log
  pack
  row e16_base num_envs=16 --hlo
  row e1_base num_envs=1 eval_every=2000 --chunks 2
  XLA_FLAGS="$CB" row e16_cmdbuf num_envs=16
  row e16_envonly num_envs=16 warmup_steps=20000 total_steps=20000
  row e32_base num_envs=32
fi
if [ "$mode" = second ]; then  # the rest of stage 1's peer rows, then more of the split
  python3 experiments/peers/rejax_td3.py --seeds 1 --steps 32768 --out $R/rejax1.json 2>&1 | quiet | tail -3 | tee $R/rejax1.log
  pack
  python3 experiments/bench.py env=hopper --seeds 1 --chunks 2 num_envs=1 eval_every=2000 --out $R/e1_seed1.json 2>&1 | quiet | tail -3 | tee $R/e1_seed1.log
  pack
  row e1_pool num_envs=1 eval_every=2000 reset_pool=1000 --chunks 2
  row e16_pool num_envs=16 reset_pool=1000
  row e16_ev1 num_envs=16 eval_episodes=1
  row e64_base num_envs=64
fi
if [ "$mode" = profile ] || [ "$mode" = bases ]; then  # short chunks (eval_every 800)
  P="num_envs=16 eval_every=800 --chunks 2"
  base() {  # the package of an older commit (.base/NAME/jbtd3: `bash
    # experiments/gpu/make_base.sh COMMIT NAME`, carried as ".base"), same rows
    local d=.base/$1
    [ -f "$d/experiments/bench.py" ] || { echo "no $d/experiments/bench.py: skipped"; return; }
    cp "$d/COMMIT" $R/base_$1.commit
    B="python3 $d/experiments/bench.py $BA" \
      PYTHONPATH=/tmp/site:$PWD/$d row base_$1 $P  # its own bench: today's needs today's jbtd3
  }
fi
if [ "$mode" = profile ]; then  # ~9 minutes: a profile of ~50 iterations, then timing rows
  prof e16 $P
  # (new_e16 fills a persistent compilation cache; new_e16_warm reruns it from there)
  JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache $B $P --out $R/new_e16.json 2>&1 | quiet | tail -2 | tee $R/new_e16.log; pack
  JAX_COMPILATION_CACHE_DIR=/tmp/xla_cache $B $P --out $R/new_e16_warm.json 2>&1 | quiet | tail -2 | tee $R/new_e16_warm.log; pack
  base prescan  # 3ce612d: before NOTES 19 and 21
  $B $P optimizer=adam_flat --out $R/flat_e16.json 2>&1 | quiet | tail -2 | tee $R/flat_e16.log; pack
fi
if [ "$mode" = bases ]; then  # the older baselines beside this code (NOTES 7, 8, 10)
  $B $P --out $R/new_e16.json 2>&1 | quiet | tail -2 | tee $R/new_e16.log; pack
  base s5start; base presample; base preflat
fi
if [ "$mode" = faults ]; then  # NOTES 32's cost on one machine: this code beside .base/prefault
  # (`make_base.sh d9885c5 prefault`, the code before it), halfcheetah DDPG at num_envs=32,
  # alternated (new, old, new, old) so that a drift of the machine shows; ~6 minutes
  BA="env=halfcheetah algo=ddpg --seeds 10 --chunks 6"; B="python3 experiments/bench.py $BA"
  [ -f .base/prefault/experiments/bench.py ] && cp .base/prefault/COMMIT $R/base_prefault.commit
  for i in 1 2; do
    row new_e32_$i num_envs=32
    [ -f .base/prefault/experiments/bench.py ] || { echo "no .base/prefault: skipped"; continue; }
    B="python3 .base/prefault/experiments/bench.py $BA" \
      PYTHONPATH=/tmp/site:$PWD/.base/prefault row prefault_e32_$i num_envs=32
  done
fi
if [ "$mode" = profile2 ]; then  # the group program (NOTES 9) beside this code at num_envs=32,
  # the nets' precision (18), the init unoptimized (22), autotuning off (16)
  P="eval_every=800 --chunks 2"
  # (--init-o0: the init program compiled a second time, unoptimized, after the timed
  # compile: its XLA time beside init_xla_s, NOTES 22)
  $B $P num_envs=32 --init-o0 --out $R/new_e32.json 2>&1 | quiet | tail -2 | tee $R/new_e32.log; pack
  $B $P num_envs=32 algo=btd3,td3 --out $R/group_e32.json 2>&1 | quiet | tail -2 | tee $R/group_e32.log; pack
  # the nets at full float32 instead of TF32 (NOTES 18), beside new_e32
  $B $P num_envs=32 matmul_precision=float32 --out $R/f32_e32.json 2>&1 | quiet | tail -2 | tee $R/f32_e32.log; pack
  $B $P num_envs=32 matmul_precision=bf16 --out $R/bf16_e32.json 2>&1 | quiet | tail -2 | tee $R/bf16_e32.log; pack
  # XLA's GEMM autotuning off (NOTES 16): compile time against step time
  XLA_FLAGS=--xla_gpu_autotune_level=0 $B $P num_envs=16 --out $R/noautotune_e16.json 2>&1 | quiet | tail -2 | tee $R/noautotune_e16.log; pack
fi
if [ "$mode" = flags ]; then  # NOTES 34: GEMM-fusion flags, each a row beside new_e32
  # (first and last, so a drift of the machine shows); ~8 minutes on an H100
  P="num_envs=32 eval_every=800 --chunks 2"
  row new_e32_1 $P
  XLA_FLAGS=--xla_gpu_triton_gemm_any=true row tritonany_e32 $P
  XLA_FLAGS=--xla_gpu_enable_cublaslt=true row cublaslt_e32 $P
  XLA_FLAGS=--xla_gpu_enable_triton_gemm=false row cublas_e32 $P
  XLA_FLAGS=--xla_gpu_cudnn_gemm_fusion_level=2 row cudnn2_e32 $P
  row new_e32_2 $P
fi
if [ "$mode" = profile3 ]; then  # what did not fit in profile2's ~9 minutes
  P="eval_every=800 --chunks 2"
  JAX_DEFAULT_PRNG_IMPL=unsafe_rbg $B $P num_envs=16 --out $R/rbg_e16.json 2>&1 | quiet | tail -2 | tee $R/rbg_e16.log
  pack
  $B $P num_envs=16 --overlap --out $R/overlap_e16.json 2>&1 | quiet | tail -2 | tee $R/overlap_e16.log; pack
  # MinAtar (issue 13): gymnax 1.1.0 replaces rejax's 0.0.9 (.whl/alt; seaborn and pandas in .whl)
  if ls .whl/gymnax-*.whl .whl/alt/gymnax-1.1.0-py3-none-any.whl > /dev/null 2>&1; then
    python3 -m pip install -q --no-index --no-deps --upgrade --target /tmp/site .whl/alt/gymnax-1.1.0-py3-none-any.whl
    B="python3 experiments/bench.py env=breakout_minatar algo=bdqn --seeds 10 --chunks 2"
    prof minatar eval_every=2000
  else
    echo "no gymnax wheels in .whl (common.sh says how to fetch them): MinAtar skipped" | tee $R/minatar.log
  fi
  B="python3 experiments/bench.py env=hopper --seeds 10 --chunks 2"
  prof e1 num_envs=1 eval_every=800
fi
if [ "$mode" = split ]; then
  row e16_base num_envs=16 --hlo
  XLA_FLAGS="$CB" row e16_cmdbuf num_envs=16
  row e16_envonly num_envs=16 warmup_steps=20000 total_steps=20000
  row e32_base num_envs=32
  row e16_ev1 num_envs=16 eval_episodes=1
fi
