#!/usr/bin/env bash
# Runs a command with OpenBLAS forced to one kernel, so that a test whose
# result depends on the CPU's kernel fails wherever CI happens to run:
#   with_openblas_kernel.sh KERNEL COMMAND [ARGS...]
# Exits 77 (ctest's SKIP_RETURN_CODE) when this CPU cannot run KERNEL or
# OpenBLAS does not take it; otherwise prints the kernel OpenBLAS reports
# and execs COMMAND with OPENBLAS_CORETYPE=KERNEL in its environment (child
# processes such as test servers inherit it).
set -euo pipefail

kernel="$1"
shift

# The instruction-set flags each kernel's code needs (from /proc/cpuinfo).
case "${kernel}" in
  SkylakeX | Cooperlake) needs="avx512f avx512cd avx512bw avx512dq avx512vl" ;;
  Haswell | Zen) needs="avx2 fma" ;;
  Sandybridge) needs="avx" ;;
  Nehalem) needs="ssse3 sse4_2" ;;
  Prescott) needs="pni" ;;
  *)
    echo "with_openblas_kernel: unknown kernel ${kernel}" >&2
    exit 2
    ;;
esac
[[ "${kernel}" == Cooperlake ]] && needs="${needs} avx512_bf16"

flags=" $(grep -m1 '^flags' /proc/cpuinfo | cut -d: -f2) "
for flag in ${needs}; do
  if [[ "${flags}" != *" ${flag} "* ]]; then
    echo "skip: this CPU lacks ${flag}, which the ${kernel} kernel needs"
    exit 77
  fi
done

# The kernel OpenBLAS picks under a given OPENBLAS_CORETYPE (libtorch uses
# the libblas.so.3 alternative, Debian's OpenBLAS).
corename() {
  OPENBLAS_CORETYPE="$1" /usr/bin/python3 -c '
import ctypes
lib = ctypes.CDLL("libblas.so.3")
lib.openblas_get_corename.restype = ctypes.c_char_p
print(lib.openblas_get_corename().decode())'
}

host="$(corename "${OPENBLAS_CORETYPE:-}")"
forced="$(corename "${kernel}")"
if [[ "${forced,,}" != "${kernel,,}" ]]; then
  echo "skip: OpenBLAS runs ${forced} when asked for ${kernel}"
  exit 77
fi
echo "OpenBLAS kernel: ${forced} (forced; this environment runs ${host})"
export OPENBLAS_CORETYPE="${kernel}"
exec "$@"
