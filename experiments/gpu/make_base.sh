#!/usr/bin/env bash
# Baseline packages for a device call that measures changes against the code before
# them in the same call: writes .base/NAME/jbtd3 (ignored) from COMMIT, and
# .base/NAME/COMMIT; pass carry [".whl", ".base"]. stage2.sh profile times each.
#   bash experiments/gpu/make_base.sh b1031c4 s5start     (rm -rf .base to start over)
set -eu
commit=$(git rev-parse "${1:?usage: make_base.sh COMMIT NAME}")
name=${2:?usage: make_base.sh COMMIT NAME}
rm -rf ".base/$name" && mkdir -p ".base/$name"
git archive "$commit" jbtd3 | tar -x -C ".base/$name"
echo "$commit" > ".base/$name/COMMIT"
echo "make_base: .base/$name/jbtd3 from $commit"
