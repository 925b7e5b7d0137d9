#!/usr/bin/env bash
# Issue 13 on one GPU: MinAtar with MinAtar's DQN protocol (arch/preset minatar).
#   bash experiments/gpu/minatar.sh rate                 bench rows: bdqn at 1 and 10 seeds, breakout
#   bash experiments/gpu/minatar.sh run GAME STEPS       bdqn, cdqn, ddqn, dqn at 10 seeds for STEPS
#                                                        (size STEPS by the measured rate: one call
#                                                        must finish within ~9 min)
# The GPU machine has no gymnax: gymnax 1.1.0's wheel goes in .whl/alt (`pip download --no-deps
# gymnax==1.1.0 -d .whl/alt`), installed here over rejax's gymnax 0.0.9 from .whl; gymnax imports
# seaborn (and so pandas, pytz, tzdata), whose wheels must be in .whl (session 5 put them there).
# Packs /tmp/res into $OUT/results.tgz after every step.
source "$(dirname "$0")/common.sh"
python3 -m pip install -q --no-index --no-deps --upgrade --target /tmp/site .whl/alt/gymnax-1.1.0-py3-none-any.whl || exit 1
versions gymnax
mode=${1:-rate}
if [ "$mode" = rate ]; then
  python3 experiments/bench.py env=breakout_minatar algo=bdqn eval_every=20000 --seeds 1,10 --chunks 2 \
    --out $R/minatar_rate.json 2>&1 | quiet | tail -3 | tee $R/minatar_rate.log
  pack
else
  game=$2; steps=$3
  for a in bdqn cdqn ddqn dqn; do
    python3 -m jbtd3.run env=$game algo=$a seeds=10 total_steps=$steps progress=lines \
      tensorboard=false checkpoint_every=0 out=$R/$game-$a 2>&1 | quiet | tail -12 | tee $R/$game-$a.log
    rm -rf $R/$game-$a/checkpoint
    pack
  done
fi
