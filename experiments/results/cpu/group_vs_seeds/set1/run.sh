out=${1:-/tmp/gap}; mkdir -p $out
cd "$(dirname "$0")/../../../../.."  # the repository root
c="env=pendulum arch=paper num_envs=16 total_steps=20000 eval_every=4000 warmup_steps=1000 --chunks 3"
for rep in 1 2 3 4 5; do  # (run as 1 2, then 3 4 5)
.venv/bin/python experiments/bench.py $c --seeds 4 algo=btd3 --out $out/btd3_s4_$rep.json > $out/btd3_s4_$rep.log 2>&1
.venv/bin/python experiments/bench.py $c --seeds 4 algo=td3 --out $out/td3_s4_$rep.json > $out/td3_s4_$rep.log 2>&1
.venv/bin/python experiments/bench.py $c --seeds 2 algo=btd3,td3 --out $out/group_s2_$rep.json > $out/group_s2_$rep.log 2>&1
done
echo done > $out/DONE
