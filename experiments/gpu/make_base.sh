#!/usr/bin/env bash
# Baseline packages for a device call that measures changes against the code before
# them in the same call: writes .base/NAME/jbtd3 (ignored) from COMMIT, with that
# commit's own experiments/bench.py (and kernels.py where it has one: today's bench
# needs today's jbtd3), and .base/NAME/COMMIT; pass carry [".whl", ".base"].
# stage2.sh profile and bases time each with its own bench.
#   bash experiments/gpu/make_base.sh b1031c4 s5start     (rm -rf .base to start over)
set -eu
commit=$(git rev-parse "${1:?usage: make_base.sh COMMIT NAME}")
name=${2:?usage: make_base.sh COMMIT NAME}
paths=$(git ls-tree --name-only "$commit" jbtd3 experiments/bench.py experiments/kernels.py)
case "$paths" in *experiments/bench.py*) ;; *) echo "make_base: $commit has no experiments/bench.py" >&2; exit 2;; esac
rm -rf ".base/$name" && mkdir -p ".base/$name"
git archive "$commit" $paths | tar -x -C ".base/$name"
echo "$commit" > ".base/$name/COMMIT"
echo "make_base: .base/$name/jbtd3 and its bench.py from $commit"
