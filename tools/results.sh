#!/usr/bin/env bash
# Produces every row of docs/results.md (the paper's Table 1 on our data).
#
#   tools/results.sh TEST_DATASET OUT_DIR [oracle|model|all]
#
# TEST_DATASET: a generated dataset never used for training, e.g.
#   target/release/motfront-gen generate --out /work/data/test --scenes 60 --seed 3
# Each row runs `mot track` then `mot eval` and prints one markdown table row
# with the commands; the tracks CSVs and eval JSONs stay in OUT_DIR.
set -euo pipefail
data=${1:?usage: tools/results.sh TEST_DATASET OUT_DIR [oracle|model|all]}
out=${2:?usage: tools/results.sh TEST_DATASET OUT_DIR [oracle|model|all]}
which=${3:-all}
mot=${MOT:-target/release/mot}
mkdir -p "$out"

row() { # name, tag, mot track flags...
    local name=$1 tag=$2
    shift 2
    local csv="$out/$tag.csv"
    local t0 t1
    t0=$(date +%s.%N)
    "$mot" track "$data" "$@" --out "$csv" 2>"$out/$tag.log"
    t1=$(date +%s.%N)
    "$mot" eval --gt "$data" --pred "$csv" --json "$out/$tag.json" >/dev/null
    python3 - "$out/$tag.json" "$name" "$(echo "$t1 - $t0" | bc)" "mot track $data $* --out $tag.csv && mot eval --gt $data --pred $tag.csv" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))["overall"]
print(f"| {sys.argv[2]} | {r['misses']} | {r['false_positives']} | {r['id_switches']} | "
      f"{r['f1']:.3f} | {r['precision']:.3f} | {r['recall']:.3f} | {100 * r['mota']:.2f} | "
      f"{float(sys.argv[3]):.1f} | `{sys.argv[4]}` |")
EOF
}

header() {
    echo
    echo "### $1"
    echo
    echo "| tracker | m ↓ | fp ↓ | mme ↓ | F1 ↑ | precision ↑ | recall ↑ | MOTA (%) ↑ | wall s | command |"
    echo "|---|---|---|---|---|---|---|---|---|---|"
}

table() { # title, tag suffix, source flags...
    local title=$1 sfx=$2
    shift 2
    header "$title"
    row "graph" "graph_$sfx" --tracker graph "$@"
    row "graph --no-geometry" "graph-no-geometry_$sfx" --tracker graph --no-geometry "$@"
    row "graph --no-pose" "graph-no-pose_$sfx" --tracker graph --no-pose "$@"
    row "graph --no-fill-gaps" "graph-no-fill_$sfx" --tracker graph --no-fill-gaps "$@"
    row "l2 (no graph)" "l2_$sfx" --tracker l2 "$@"
    row "l2 --fill-gaps" "l2-fill_$sfx" --tracker l2 --fill-gaps "$@"
    row "f2f" "f2f_$sfx" --tracker f2f "$@"
    row "kalman" "kalman_$sfx" --tracker kalman "$@"
}

if [[ $which == oracle || $which == all ]]; then
    table "Oracle detections, --oracle-noise moderate" moderate --detections oracle --oracle-noise moderate
    table "Oracle detections, --oracle-noise none" none --detections oracle --oracle-noise none
fi
if [[ $which == model || $which == all ]]; then
    # One detector pass shared by every row: `mot demo --data`.
    echo
    echo "### Model detections (default detector, ν = 0.35, upright poses)"
    echo
    echo '```'
    echo "\$ mot demo --data $data --detections model"
    "$mot" demo --data "$data" --detections model 2>"$out/model_demo.log"
    echo '```'
    tail -n 3 "$out/model_demo.log"
fi
