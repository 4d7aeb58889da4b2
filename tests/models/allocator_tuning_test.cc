// KeepFreedMemoryForReuse in a process of its own (the setting is global).
#include "models/allocator_tuning.h"

#include <gtest/gtest.h>
#include <malloc.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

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

// How many arenas (heaps) glibc's malloc_info reports.
int ArenaCount() {
  char* text = nullptr;
  size_t size = 0;
  FILE* out = open_memstream(&text, &size);
  malloc_info(0, out);
  std::fclose(out);
  const std::string info(text, size);
  std::free(text);
  int count = 0;
  for (size_t at = info.find("<heap nr="); at != std::string::npos;
       at = info.find("<heap nr=", at + 1)) {
    ++count;
  }
  return count;
}

TEST(AllocatorTuningTest, OtherThreadsShareTheMainArena) {
  ASSERT_TRUE(KeepFreedMemoryForReuse());
  // With glibc's defaults each of these threads, allocating while the others
  // hold their blocks, gets an arena of its own.
  std::vector<std::thread> threads;
  for (int i = 0; i < 4; ++i) {
    threads.emplace_back([] {
      void* block = std::malloc(1 << 20);
      std::memset(block, 1, 1 << 20);
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      std::free(block);
    });
  }
  for (std::thread& thread : threads) thread.join();
  EXPECT_EQ(ArenaCount(), 1);
}

}  // namespace
}  // namespace gcvla
