// KeepFreedMemoryForReuse in a process of its own (the setting is global).
#include "models/allocator_tuning.h"

#include <gtest/gtest.h>
#include <malloc.h>

#include <cstdlib>
#include <cstring>

namespace gcvla {
namespace {

// Bytes of free memory glibc keeps in its heaps, not returned to the kernel.
size_t HeapFreeBytes() { return mallinfo2().fordblks; }

TEST(AllocatorTuningTest, FreedActivationSizedBlocksStayInTheHeap) {
  constexpr size_t kBlock = 8 << 20;  // a batch's attention scores, roughly
  ASSERT_TRUE(KeepFreedMemoryForReuse());
  const size_t before = HeapFreeBytes();
  void* block = std::malloc(kBlock);
  ASSERT_NE(block, nullptr);
  std::memset(block, 1, kBlock);  // touch it, as a tensor would
  std::free(block);
  // With glibc's defaults an 8 MiB block is a fresh mmap, unmapped on free,
  // and the heap's free bytes would not grow.
  EXPECT_GE(HeapFreeBytes(), before + kBlock);
}

}  // namespace
}  // namespace gcvla
