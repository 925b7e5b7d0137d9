#!/usr/bin/env bash
# Issue 12, stage 3 on one GPU, one device call: Table 1 cells on MJX, the paper's
# trials (10 seeds; humanoid 5, 2M steps: jbtd3's env presets; seeds=N after ALGOS overrides),
# the paper's 400-300 nets, UTD 1, the paper's evaluations (every 5,000 steps, 10
# episodes). btd3 and td3 run as ONE program (table1.py --together btd3,td3):
#   bash experiments/gpu/stage3.sh ENV NUM_ENVS TIME_LIMIT_S [ALGOS] [key=value ...]
# TIME_LIMIT_S bounds the training loop (compile excluded): a cell it cuts is
# written as stopped (summary "complete": false, the steps it reached).
# Checkpoints (replay buffers, GBs) are deleted before packing. PHYSICS_CHECK_S=N (env)
# first runs experiments/physics_check.py on each trained run, cut at N seconds each.
source "$(dirname "$0")/common.sh"
versions
env=${1:-hopper}; ne=${2:-32}; tl=${3:-420}; algos=${4:-btd3,td3}
shift $(( $# < 4 ? $# : 4 ))
( while sleep 45; do pack > /dev/null; done ) &  # a time-out keeps the curves so far
python3 experiments/table1.py --envs $env --algos $algos --together btd3,td3 --out $R/table1 \
  num_envs=$ne time_limit=$tl checkpoint_every=0 progress=lines "$@" 2>&1 | quiet | tee $R/table1.log | tail -60
kill %1 2>/dev/null
if [ "${PHYSICS_CHECK_S:-0}" != 0 ]; then  # opt-in: each trained policy re-evaluated under
  # Brax's accurate solver beside physics=fast (docs/algorithm.md 5), before the checkpoints
  # go; each check cut at PHYSICS_CHECK_S seconds, so the cells are packed first
  pack
  for d in $(find $R/table1 -name metrics.jsonl -printf '%h\n' | sort); do
    name=$(echo ${d#$R/table1/} | tr / _)
    # its JSON grows part by part ("complete": false until the last), so a cut check keeps
    # the policies' returns under both solvers; physics.log: its one line per part
    timeout $PHYSICS_CHECK_S python3 experiments/physics_check.py $d --out $R/physics_$name.json \
      2>&1 | quiet > $R/physics_$name.log
    { echo "$name:"; grep "^physics_check.py: \|Error" $R/physics_$name.log; } | tee -a $R/physics.log
  done
fi
find $R -type d -name 'checkpoint*' -prune -exec rm -rf {} +
pack
