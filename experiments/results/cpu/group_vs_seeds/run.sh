#!/usr/bin/env bash
# Five interleaved rounds: btd3 and td3 alone at SEEDS seeds, then the group btd3,td3 at
# 2 seeds (4 members), each a bench.py row written to OUT.
#   bash run.sh 4 OUT   (set 1)      bash run.sh 2 OUT   (set 2)
set -eu
n=${1:?usage: run.sh SEEDS OUT}; out=$(realpath -m "${2:?usage: run.sh SEEDS OUT}")
mkdir -p "$out"
cd "$(dirname "$0")/../../../.."  # the repository root
c="env=pendulum arch=paper num_envs=16 total_steps=20000 eval_every=4000 warmup_steps=1000 --chunks 3"
for rep in 1 2 3 4 5; do
  for run in "btd3 $n btd3" "td3 $n td3" "btd3,td3 2 group"; do
    set -- $run  # algo, seeds, file name
    .venv/bin/python experiments/bench.py $c --seeds $2 algo=$1 --out "$out/${3}_s${2}_$rep.json" \
      > "$out/${3}_s${2}_$rep.log" 2>&1
  done
done
