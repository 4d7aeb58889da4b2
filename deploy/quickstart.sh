#!/usr/bin/env bash
# The main job: install what is missing, build, create the tiny model
# package, describe it and run one batched replan on synthetic observations.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-deps.sh
cmake -S . -B build -G Ninja
cmake --build build -j2 --target gcvla-model
package=build/packages/tiny
build/models/gcvla-model init --config models/configs/tiny.json --seed 0 --out "$package"
build/models/gcvla-model verify "$package"
build/models/gcvla-model inspect "$package"
build/models/gcvla-model act "$package" --batch 4
