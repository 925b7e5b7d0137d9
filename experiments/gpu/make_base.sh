#!/usr/bin/env bash
# The baseline package for a device call that measures a change against the code
# before it in the same call: writes .base/jbtd3 (ignored) from COMMIT and
# .base/COMMIT; pass carry [".whl", ".base"]. stage2.sh profile runs it first.
#   bash experiments/gpu/make_base.sh b1031c4
set -eu
commit=$(git rev-parse "${1:?usage: make_base.sh COMMIT}")
rm -rf .base && mkdir -p .base
git archive "$commit" jbtd3 | tar -x -C .base
echo "$commit" > .base/COMMIT
echo "make_base: .base/jbtd3 from $commit"
