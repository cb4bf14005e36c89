#!/usr/bin/env bash
# The main job: installs dependencies, builds, renders a synthetic sequence, estimates the hand
# pose of every frame with the bundled default model (models/default.ptm), and writes
# pictures of the estimates next to the ground truth, plus the accuracy figures (out/main/);
# then runs the live app on the synthetic camera source (JSON lines + latency table).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)"
bin=build/release/palmtree
out=out/main
rm -rf "$out" && mkdir -p "$out"
"$bin" synth --out "$out/synth" --frames 24 --seed 2026
"$bin" eval --dataset "$out/synth" --json "$out/eval.json" --plots "$out/plots"
for i in 000000 000006 000012 000018; do
  "$bin" estimate --input "$out/synth/${i}_depth.bin" --json --png "$out/${i}_estimate.png" \
    > "$out/${i}_estimate.json" || echo "frame $i: no hand found"
  "$bin" show --input "$out/synth/${i}_depth.bin" --out "$out/${i}_truth.png" >/dev/null
done
"$bin" run --source "synth?speed=fast&seed=2026" --frames 60 --threads 2 --json \
  --show "$out/run_last.png" > "$out/run.jsonl"
echo "wrote $out: synth/ (MSRA layout), eval.json, plots/*.svg, *_estimate.png|json, *_truth.png, run.jsonl, run_last.png"
