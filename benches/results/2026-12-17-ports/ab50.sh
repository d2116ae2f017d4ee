#!/usr/bin/env bash
# Lockstep 50-agent circle (seed 1), two builds alternated: /tmp/before/murmur and
# /tmp/after/murmur (copy each build's target/release/{murmur,murmur-world,murmur-agent} there).
# Prints: build, wall s, user s, sys s (GNU time), ticking s (summary.json).
#   ab50.sh [REPS=4] [POLICY=orca-intent]
set -u
mkdir -p /tmp/ab
for rep in $(seq 1 ${1:-4}); do for v in before after; do
  /usr/bin/time -f "%e %U %S" -o /tmp/ab/t.txt /tmp/$v/murmur run --scenario circle --agents 50 --policy ${2:-orca-intent} --comm selective --mode lockstep --seed 1 --out /tmp/ab/x-$v >/dev/null 2>&1
  echo "$v $(cat /tmp/ab/t.txt) $(python3 -c "import json;s=json.load(open('/tmp/ab/x-$v/summary.json'));print(round(s['ticking_s'],2))")"
done; done
