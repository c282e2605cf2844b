#!/usr/bin/env bash
# The CPU benchmark protocol behind reports/benchmark: record, ingest, train 4 methods x 3
# seeds, evaluate, report. About 48 to 62 minutes on 2 cores (training 41 to 55), by the
# day's machine; see reports/benchmark/README.md. Usage: bench/protocol.sh [DATA_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
data="${1:-data/benchmark}"
unic=".venv/bin/unic"
stage() { local name=$1; shift; local t0=$SECONDS; "$@"; echo "[$name] $((SECONDS - t0)) s"; }
stage record   "$unic" record --preset bench --out "$data/recording" --seed 0
stage ingest   "$unic" ingest "$data/recording" --store "$data/store"
stage train    "$unic" train --store "$data/store" --out "$data/runs" --preset bench \
                 --seed 0 --seed 1 --seed 2 --no-progress
stage evaluate "$unic" evaluate "$data/runs" --out reports/benchmark/results
stage report   "$unic" report reports/benchmark/results --out reports/benchmark
stage gap      .venv/bin/python -m bench.generalisation_gap "$data/runs" \
                 --json reports/benchmark/generalisation_gap.json
