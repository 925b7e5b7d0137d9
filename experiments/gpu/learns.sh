#!/usr/bin/env bash
# Issue 12, stage 2's check, one device call: does the fast setting (num_envs=E, UTD 1
# kept) learn as well as the paper's one env per seed? BTD3 on MJX hopper, 10 seeds,
# the paper's 400-300 nets and evaluations, both runs of STEPS env steps per seed:
#   bash experiments/gpu/learns.sh [STEPS] [E] [TIME_LIMIT_E1_S]
# The fast run goes first (~1.5 min with compile at E=32); num_envs=1 (3.4 ms per env
# step of 10 seeds on an H100: 100k steps ~5.6 min + ~1.7 min compile) is cut by
# TIME_LIMIT_E1_S (training loop only) so the call ends in time; then jbtd3.compare at the
# steps both reached, and jbtd3.plot of both. A 10-minute call holds ~100k steps of
# num_envs=1, not the issue's 200k: that needs a faster num_envs=1 program or two calls.
source "$(dirname "$0")/common.sh"
versions
steps=${1:-100000}; ne=${2:-32}; tl=${3:-330}
common="env=hopper seeds=10 total_steps=$steps checkpoint_every=0 tensorboard=false progress=lines"
( while sleep 45; do pack > /dev/null; done ) &  # a time-out keeps the curves so far
python3 -m jbtd3.run $common num_envs=$ne out=$R/hopper-e$ne 2>&1 | quiet | tail -20 | tee $R/e$ne.log
rm -rf $R/hopper-e$ne/checkpoint*; pack
python3 -m jbtd3.run $common num_envs=1 time_limit=$tl out=$R/hopper-e1 2>&1 | quiet | tail -20 | tee $R/e1.log
rm -rf $R/hopper-e1/checkpoint*; pack
kill %1 2>/dev/null
python3 -m jbtd3.compare $R/hopper-e$ne $R/hopper-e1 2>&1 | tee $R/compare.txt
python3 -m jbtd3.compare $R/hopper-e$ne $R/hopper-e1 --json > $R/compare.json 2>&1
python3 -m jbtd3.plot $R/hopper-e$ne $R/hopper-e1 --out $R/plots --smooth 3 2>&1 | tail -3
pack
