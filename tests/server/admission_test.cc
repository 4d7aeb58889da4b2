// Admission: decode slots and queue room, checked before any decode.
#include "server/admission.h"

#include <gtest/gtest.h>

#include <optional>
#include <utility>
#include <vector>

namespace gcvla {
namespace {

TEST(AdmissionTest, AtMostMaxConcurrentDecodesSlotsAtOnce) {
  Admission admission(/*max_concurrent_decodes=*/2, /*max_queue_size=*/100);
  std::vector<Admission::Slot> held;
  for (int i = 0; i < 2; ++i) {
    absl::StatusOr<Admission::Slot> slot = admission.Admit(0);
    ASSERT_TRUE(slot.ok()) << slot.status();
    held.push_back(*std::move(slot));
  }
  EXPECT_EQ(admission.decoding(), 2);
  const absl::StatusOr<Admission::Slot> third = admission.Admit(0);
  EXPECT_EQ(third.status(),
            absl::ResourceExhaustedError(
                "server is decoding 2 requests already "
                "(max_concurrent_decodes = 2); retry with backoff"));
  held.pop_back();  // a decode finished
  EXPECT_EQ(admission.decoding(), 1);
  EXPECT_TRUE(admission.Admit(0).ok());
  EXPECT_EQ(admission.decoding(), 1);  // that slot was released at once
}

TEST(AdmissionTest, CountsRequestsBeingDecodedAgainstQueueRoom) {
  Admission admission(/*max_concurrent_decodes=*/8, /*max_queue_size=*/4);
  EXPECT_EQ(admission.Admit(4).status().code(),
            absl::StatusCode::kResourceExhausted);
  std::optional<absl::StatusOr<Admission::Slot>> decoding = admission.Admit(2);
  ASSERT_TRUE(decoding->ok());
  EXPECT_TRUE(admission.Admit(2).ok());  // 2 queued + 1 decoding < 4
  // 3 queued + 1 decoding leave no room.
  EXPECT_EQ(admission.Admit(3).status(),
            absl::ResourceExhaustedError(
                "batch queue is full: 3 tasks queued and 1 being decoded "
                "(max_queue_size = 4)"));
  decoding.reset();
  EXPECT_TRUE(admission.Admit(3).ok());
}

TEST(AdmissionTest, MovedSlotReleasesOnce) {
  Admission admission(1, 10);
  {
    absl::StatusOr<Admission::Slot> slot = admission.Admit(0);
    ASSERT_TRUE(slot.ok());
    Admission::Slot moved = *std::move(slot);
    EXPECT_EQ(admission.decoding(), 1);
  }
  EXPECT_EQ(admission.decoding(), 0);
}

}  // namespace
}  // namespace gcvla
