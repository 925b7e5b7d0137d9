#!/bin/bash
# compile time of the ant BTD3 program on the CPU, code 328d6ad vs HEAD, alternating
for i in 1 2; do
  for d in /tmp/wt328 /work/main; do
    cd $d
    rm -rf /tmp/ct_out
    /work/main/.venv/bin/python -m jbtd3.run env=ant seeds=2 num_envs=4 total_steps=15000 eval_every=5000 compile_cache=off checkpoint_every=0 progress=off out=/tmp/ct_out > /tmp/ct_log 2>&1
    echo "$d $i $(python3 -c "import json; s=json.load(open('/tmp/ct_out/summary.json')); print(s['compile_s'])")"
  done
done
