#!/usr/bin/env bash
# Issue 12, stage 3 on one GPU, one device call: Table 1 cells on MJX, 10 seeds,
# the paper's 400-300 nets, UTD 1, the paper's evaluations (every 5,000 steps, 10
# episodes). btd3 and td3 run as ONE program (table1.py --together btd3,td3):
#   bash experiments/gpu/stage3.sh ENV NUM_ENVS TIME_LIMIT_S [ALGOS] [key=value ...]
# TIME_LIMIT_S bounds the training loop (compile excluded): a cell it cuts is
# written as stopped (summary "complete": false, the steps it reached).
# Checkpoints (replay buffers, GBs) are deleted before packing.
source "$(dirname "$0")/common.sh"
versions
env=${1:-hopper}; ne=${2:-32}; tl=${3:-420}; algos=${4:-btd3,td3}
shift $(( $# < 4 ? $# : 4 ))
( while sleep 45; do pack > /dev/null; done ) &  # a time-out keeps the curves so far
python3 experiments/table1.py --envs $env --algos $algos --together btd3,td3 --out $R/table1 seeds=10 \
  num_envs=$ne time_limit=$tl checkpoint_every=0 progress=lines "$@" 2>&1 | quiet | tee $R/table1.log | tail -60
kill %1 2>/dev/null
find $R -type d -name 'checkpoint*' -prune -exec rm -rf {} +
pack
