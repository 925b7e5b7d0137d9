#!/usr/bin/env bash
# Issue 12, stage 1 on one GPU, as two device calls (compiles take most of a call):
#   bash experiments/gpu/stage1.sh ours [RUN_STEPS_E1] [RUN_STEPS_E16]
#       the main job's rate at num_envs=1 and 16 (10 seeds), bench at 1/10/100 seeds
#   bash experiments/gpu/stage1.sh peer
#       rejax 0.1.3's TD3 (tuned brax/hopper) at 1 and 10 seeds, and our bench at 1 and 10
#       seeds in the same call, so the ratios come from one card
# Each stage packs /tmp/res into $OUT/results.tgz, so a time-out keeps what finished.
source "$(dirname "$0")/common.sh"
versions brax mujoco
pack
mode=${1:-ours}
if [ "$mode" = ours ]; then
  s1=${2:-10000}; s16=${3:-80000}
  for e in 1 16; do
    st=$s1; [ $e = 16 ] && st=$s16
    python3 -m jbtd3.run env=hopper seeds=10 total_steps=$st num_envs=$e progress=lines \
      tensorboard=false checkpoint_every=0 out=$R/hop_e$e 2>&1 | quiet | tee $R/hop_e$e.log | tail -20
    pack
  done
  python3 experiments/bench.py env=hopper num_envs=1 --seeds 1,10,100 --chunks 2 --out $R/bench_e1.json 2>&1 | quiet | tail -6
  pack
else
  # 10 seeds first (the main job's comparison), each peer row beside ours; then the
  # env-only cost of our iteration with 1 evaluation episode (no learning: warm-up covers the run)
  python3 experiments/peers/rejax_td3.py --seeds 10 --steps 32768 --out $R/rejax10.json 2>&1 | quiet | tail -3
  pack
  python3 experiments/bench.py env=hopper num_envs=1 --seeds 10 --chunks 2 --out $R/bench10_e1.json 2>&1 | quiet | tail -3
  pack
  python3 experiments/peers/rejax_td3.py --seeds 1 --steps 32768 --out $R/rejax1.json 2>&1 | quiet | tail -3
  pack
  python3 experiments/bench.py env=hopper num_envs=1 --seeds 1 --chunks 2 --out $R/bench1_e1.json 2>&1 | quiet | tail -3
  pack
  python3 experiments/bench.py env=hopper num_envs=1 warmup_steps=20000 total_steps=20000 eval_episodes=1 --seeds 10 --chunks 2 --out $R/bench10_e1_nolearn_ev1.json 2>&1 | quiet | tail -3
  pack
fi
