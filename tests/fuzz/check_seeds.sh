#!/usr/bin/env bash
# check_seeds.sh <make_fuzz_seeds> <checked-in corpus> <scratch dir>: the
# checked-in seeds equal what make_fuzz_seeds writes today.
set -euo pipefail
make_seeds=$1 checked_in=$2 fresh=$3
rm -rf "$fresh"
"$make_seeds" "$fresh"
if ! diff -r -q "$checked_in" "$fresh"; then
  echo "tests/fuzz/corpus is stale: regenerate it with" >&2
  echo "  $make_seeds $checked_in" >&2
  exit 1
fi
echo "check_seeds: $(find "$fresh" -type f | wc -l) seeds current"
