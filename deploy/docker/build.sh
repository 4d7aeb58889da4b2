#!/usr/bin/env bash
# Builds gcvla_server, gcvla_client and gcvla-model (Release, Ninja, only
# those three targets) and stages what the container image holds:
#
#   OUT/rootfs/usr/local/bin/   gcvla_server gcvla_client gcvla-model
#                               gcvla-healthcheck (deploy/docker/healthcheck.sh)
#   OUT/rootfs/opt/gcvla/models/tiny/
#                               the tiny package (gcvla-model init, seed 0:
#                               the embedded default's fingerprint), so the
#                               image serves with a read-only root filesystem
#                               (the embedded default writes its package to
#                               $TMPDIR first)
#   OUT/runtime-packages.txt    the Debian packages the runtime stage installs:
#                               the owner of every library the binaries link
#                               directly, and of what /etc/alternatives picks
#                               (libblas.so.3 -> libopenblas0-pthread)
#
# The Dockerfile's builder stage runs it; so can the host (tests/deploy/):
#
#   deploy/docker/build.sh --out /tmp/stage                  # configure + build build/
#   deploy/docker/build.sh --no-build --build-dir build --out /tmp/stage
#
# --no-build only stages from an existing build directory. Fails, naming the
# file, when a binary is missing, a library does not resolve (ldd "not
# found"), a library belongs to no Debian package, or BLAS resolves to the
# reference implementation instead of OpenBLAS.
set -euo pipefail

usage() {
  echo "usage: $0 --out DIR [--source DIR] [--build-dir DIR] [--no-build] [--jobs N]" >&2
  exit 2
}

source_dir=$(cd "$(dirname "$0")/../.." && pwd)
build_dir=""
out_dir=""
build=1
jobs=$(nproc)
while [ $# -gt 0 ]; do
  case $1 in
    --out) out_dir=${2:?}; shift 2 ;;
    --source) source_dir=${2:?}; shift 2 ;;
    --build-dir) build_dir=${2:?}; shift 2 ;;
    --no-build) build=0; shift ;;
    --jobs) jobs=${2:?}; shift 2 ;;
    *) usage ;;
  esac
done
[ -n "$out_dir" ] || usage
build_dir=${build_dir:-$source_dir/build}
targets=(gcvla_server gcvla_client gcvla-model)

fail() {
  echo "build.sh: $*" >&2
  exit 1
}

if [ "$build" -eq 1 ]; then
  if [ -f "$build_dir/CMakeCache.txt" ]; then
    # An existing build directory keeps its own settings (tests included).
    cmake "$build_dir" > /dev/null
  else
    cmake -S "$source_dir" -B "$build_dir" -G Ninja \
      -DCMAKE_BUILD_TYPE=Release -DGCVLA_BUILD_TESTS=OFF
  fi
  cmake --build "$build_dir" -j "$jobs" --target "${targets[@]}"
fi

declare -A binary_path=(
  [gcvla_server]=$build_dir/server/gcvla_server
  [gcvla_client]=$build_dir/client/gcvla_client
  [gcvla-model]=$build_dir/models/gcvla-model
)
for t in "${targets[@]}"; do
  [ -x "${binary_path[$t]}" ] || fail "${binary_path[$t]}: missing or not executable (build target $t first)"
done

umask 022
rootfs=$out_dir/rootfs
rm -rf "$rootfs" "$out_dir/runtime-packages.txt"
mkdir -p "$rootfs/usr/local/bin" "$rootfs/opt/gcvla/models"
for t in "${targets[@]}"; do
  install -m 0755 "${binary_path[$t]}" "$rootfs/usr/local/bin/$t"
done
install -m 0755 "$source_dir/deploy/docker/healthcheck.sh" \
  "$rootfs/usr/local/bin/gcvla-healthcheck"

# The package the image serves by default: deterministic, so its fingerprint
# is the embedded default's on every machine.
package=$rootfs/opt/gcvla/models/tiny
"$rootfs/usr/local/bin/gcvla-model" init --config "$source_dir/models/configs/tiny.json" \
  --seed 0 --out "$package" > /dev/null
"$rootfs/usr/local/bin/gcvla-model" verify "$package" > /dev/null \
  || fail "$package: gcvla-model verify refused the staged package"

# The libraries the image must provide: every one a binary links directly
# (its DT_NEEDED), and every one the system picks through /etc/alternatives
# (libblas.so.3, liblapack.so.3: whichever package provides them, apt could
# otherwise choose the reference BLAS).
declare -A wanted=()   # library path -> why
declare -A closure=()
for t in "${targets[@]}"; do
  bin=$rootfs/usr/local/bin/$t
  ldd_out=$(ldd "$bin") || fail "$bin: ldd failed"
  if grep -q 'not found' <<< "$ldd_out"; then
    fail "$bin: libraries that do not resolve: $(grep 'not found' <<< "$ldd_out" | tr -s ' \t' ' ')"
  fi
  needed=" $(readelf -d "$bin" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | tr '\n' ' ') "
  while read -r soname arrow path _; do
    [ "$arrow" = "=>" ] && [ -n "$path" ] || continue
    closure[$path]=1
    [[ $needed == *" $soname "* ]] && wanted[$path]="$soname, needed by $t"
  done <<< "$ldd_out"
done
while read -r path; do
  [ -n "$path" ] && wanted[$path]="$(basename "$path"), chosen by /etc/alternatives"
done < <(find "${!closure[@]}" -maxdepth 0 -lname '/etc/alternatives/*')

# Owner of each, in one dpkg-query per pass (a pass costs a database read):
# ldd's path first, then its target (with merged /usr, dpkg may list either).
declare -A owner=()
record_owners() {
  local line files
  while IFS= read -r line; do
    [[ $line == diversion* ]] && continue
    files=${line#*: }
    line=${line%%: *}        # "libc6:amd64, libc6-x:amd64" -> first owner
    line=${line%%,*}
    owner[$files]=${line%%:*}  # drop the architecture
  done < <(dpkg-query -S "$@" 2>/dev/null || true)
}
record_owners "${!wanted[@]}"
declare -A target_of=()
for path in "${!wanted[@]}"; do
  [ -n "${owner[$path]:-}" ] || target_of[$path]=$(readlink -f "$path")
done
[ ${#target_of[@]} -eq 0 ] || record_owners "${target_of[@]}"

declare -A packages=()
for path in "${!wanted[@]}"; do
  package_name=${owner[$path]:-${owner[${target_of[$path]:-}]:-}}
  [ -n "$package_name" ] \
    || fail "$path (${wanted[$path]}) belongs to no Debian package: the runtime stage could not install it"
  if [ "$package_name" = libblas3 ] || [ "$package_name" = liblapack3 ]; then
    fail "$path resolves to the reference BLAS/LAPACK ($(readlink -f "$path"), $package_name): install libopenblas0-pthread (deploy/install-deps.sh)"
  fi
  packages[$package_name]=1
done
printf '%s\n' "${!packages[@]}" | sort > "$out_dir/runtime-packages.txt"

# --helpfull exits 1 by design (absl); what it prints is the check.
help_text=$("$rootfs/usr/local/bin/gcvla_server" --helpfull 2>&1 || true)
grep -q -- '--listen (' <<< "$help_text" \
  || fail "staged gcvla_server does not start (--helpfull lists no --listen): $help_text"
echo "build.sh: staged ${targets[*]} gcvla-healthcheck and models/tiny under $rootfs;" \
  "$(wc -l < "$out_dir/runtime-packages.txt") runtime packages in $out_dir/runtime-packages.txt"
