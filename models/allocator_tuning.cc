#include "models/allocator_tuning.h"

#include <malloc.h>

namespace gcvla {

bool KeepFreedMemoryForReuse() {
  // Blocks up to 32 MiB (glibc's largest mmap threshold on 64-bit) come from
  // the heap; freed memory stays there (trim only past 1 GiB), and the heap
  // grows in 256 MiB steps of address space (pages are touched lazily).
  const bool mmap_ok = mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1;
  const bool trim_ok = mallopt(M_TRIM_THRESHOLD, 1 << 30) == 1;
  const bool pad_ok = mallopt(M_TOP_PAD, 256 << 20) == 1;
  // One arena for every thread: tensors are allocated on the model worker
  // and freed on gRPC threads, and with an arena per thread each batch's
  // pages faulted in again (about 290 000 minor faults per 4 s under load,
  // issue #11).
  const bool arena_ok = mallopt(M_ARENA_MAX, 1) == 1;
  return mmap_ok && trim_ok && pad_ok && arena_ok;
}

}  // namespace gcvla
