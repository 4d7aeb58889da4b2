// ModelRunner alone, on a FakePolicyModel: whatever throws while a batch is
// served completes every task of the batch, each exactly once.
#include "server/model_runner.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <memory>
#include <new>
#include <string>
#include <vector>

#include "models/synthetic_observation.h"
#include "tests/server/serving_test_util.h"

namespace gcvla {
namespace {

using ::testing::HasSubstr;

struct Answer {
  int calls = 0;
  absl::Status status;
};

// A batch of `size` tasks whose completions record into `answers`; the
// first completion throws bad_alloc, as a response that cannot be encoded
// would.
std::vector<std::unique_ptr<ActTask>> MakeBatch(int size,
                                                std::vector<Answer>* answers,
                                                bool first_throws) {
  const ModelConfig config = testing_util::TinyConfig();
  answers->assign(size, Answer());
  std::vector<std::unique_ptr<ActTask>> batch;
  for (int i = 0; i < size; ++i) {
    DecodedRequest request;
    request.episode_id = "ep-" + std::to_string(i);
    request.input = SyntheticActInput(config, i);
    batch.push_back(std::make_unique<ActTask>(
        std::move(request), absl::InfiniteFuture(), Priority::kNormal,
        DefaultTenant(), nullptr,
        [answers, i, first_throws](const ActTask&,
                                   absl::StatusOr<ActResult> result,
                                   const BatchTiming&) {
          Answer& answer = (*answers)[i];
          ++answer.calls;
          answer.status = result.status();
          if (first_throws && i == 0 && answer.calls == 1) {
            throw std::bad_alloc();
          }
        }));
  }
  return batch;
}

TEST(ModelRunnerTest, CompletesEveryTaskWithItsRow) {
  std::unique_ptr<testing_util::FakePolicyModel> model =
      testing_util::MakeFakeModel();
  ModelRunner runner(model.get(), ModelRunner::Options());
  std::vector<Answer> answers;
  runner.RunBatch(MakeBatch(3, &answers, /*first_throws=*/false));
  for (const Answer& answer : answers) {
    EXPECT_EQ(answer.calls, 1);
    EXPECT_TRUE(answer.status.ok()) << answer.status;
  }
}

TEST(ModelRunnerTest, ThrowWhileServingCompletesTheRestInternalOnce) {
  std::unique_ptr<testing_util::FakePolicyModel> model =
      testing_util::MakeFakeModel();
  ModelRunner runner(model.get(), ModelRunner::Options());
  std::vector<Answer> answers;
  runner.RunBatch(MakeBatch(3, &answers, /*first_throws=*/true));  // no throw
  EXPECT_EQ(answers[0].calls, 1);  // its callback threw; never called again
  for (int i = 1; i < 3; ++i) {
    EXPECT_EQ(answers[i].calls, 1) << i;
    EXPECT_EQ(answers[i].status.code(), absl::StatusCode::kInternal) << i;
    EXPECT_THAT(answers[i].status.message(),
                HasSubstr("serving the batch failed"));
  }
}

TEST(ModelRunnerTest, ModelThatThrowsFailsEveryRowInternal) {
  std::unique_ptr<testing_util::FakePolicyModel> model =
      testing_util::MakeFakeModel();
  model->InjectFault(testing_util::FakePolicyModel::Fault::kThrowBadAlloc);
  ModelRunner runner(model.get(), ModelRunner::Options());
  std::vector<Answer> answers;
  runner.RunBatch(MakeBatch(2, &answers, /*first_throws=*/false));
  for (const Answer& answer : answers) {
    EXPECT_EQ(answer.calls, 1);
    EXPECT_EQ(answer.status.code(), absl::StatusCode::kInternal);
  }
}

}  // namespace
}  // namespace gcvla
