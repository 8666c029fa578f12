#!/bin/sh
# Run from an empty directory with the bin/ of a venv that has only the seod wheel installed
# (make wheel-check). Every command must work without a checkout; outputs land in this directory.
set -eu
B="$1"
test -z "$(ls -A .)" || { echo "wheel_check: run me in an empty directory" >&2; exit 2; }
for cmd in seod seo-edge seo-plant seo-lut seo-record seo-replay seo-eval seo-demo seo-run seo-pki seo-service; do
    "$B/$cmd" --help > /dev/null
    "$B/$cmd" --version
done
"$B/seo-record" --scenario straight_2 --out rec
"$B/seo-replay" rec --out d.jsonl
test -s d.jsonl
printf 'r,xi,beta,v\n10,3.0,0.0,10\n' > q.csv
"$B/seo-lut" query q.csv
"$B/seo-eval" sensor-gating --json > gating.json
"$B/python" -c 'import json, sys; rows = json.load(open("gating.json")); sys.exit(not rows)'
"$B/seo-demo" > /dev/null
"$B/seod" --config shipped:inprocess.yaml \
    --no-offload --duration-s 1 --summary-json summary.json > /dev/null
test -s summary.json
# The training code (models/training/, torch) is not in the wheel: only the models' data ships.
"$B/python" -c 'import importlib.util as u, sys; sys.exit(any(u.find_spec(m) for m in ("seod.share.models.training", "seod.share.models.train_policy")))'
echo "wheel-check: ok"
