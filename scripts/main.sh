#!/usr/bin/env bash
# The main job: installs dependencies, builds, renders a synthetic sequence and writes
# pictures of it (out/main/). Later stages grow this into estimating poses with the bundled model.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release -j "$(nproc)"
bin=build/release/palmtree
out=out/main
rm -rf "$out" && mkdir -p "$out"
"$bin" synth --out "$out/synth" --frames 16 --seed 1
for i in 000000 000005 000010 000015; do
  "$bin" show --input "$out/synth/${i}_depth.bin" --out "$out/${i}.png"
done
echo "wrote $out/synth (MSRA layout) and pictures $out/*.png"
