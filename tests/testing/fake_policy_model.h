// FakePolicyModel: a PolicyModel for server tests: torch-free, instant, and
// scriptable. Each row's answer is a pure function of that row's seed, step
// and state (FakePolicyModel::ChunkFor), so a test can tell whose answer a
// response carries. Tests script failures per row, exceptions per batch,
// and hold batches inside Act() until released, so overload, deadline and
// drain behaviour is driven by the test, not by timers.
// Thread-safety: every method may be called from any thread; Act() from
// several model workers at once.
#ifndef GCVLA_TESTS_TESTING_FAKE_POLICY_MODEL_H_
#define GCVLA_TESTS_TESTING_FAKE_POLICY_MODEL_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "models/policy_model.h"
#include "models/precision.h"

namespace gcvla::testing_util {

class FakePolicyModel final : public PolicyModel {
 public:
  // What the next batches do instead of answering.
  enum class Fault { kNone, kThrowRuntimeError, kThrowBadAlloc };
  // A row for which this returns non-OK fails alone with that status.
  using RowRule = std::function<absl::Status(const ActInput&)>;
  // Edits a row's answer before it is returned (e.g. a NaN action).
  using AnswerRule = std::function<void(const ActInput&, ActResult&)>;

  // `precision`: what it reports (its answers do not depend on it).
  FakePolicyModel(ModelConfig config, std::string fingerprint,
                  Precision precision = Precision::kFp32);

  std::vector<absl::StatusOr<ActResult>> Act(
      absl::Span<const ActInput> batch) override;
  const ModelConfig& config() const override { return config_; }
  const std::string& fingerprint() const override { return fingerprint_; }
  Precision precision() const override { return precision_; }

  // The action chunk every row with this seed, step and state gets:
  // horizon x action_dim, zero on non-physical dims. The router fires
  // (p = 0.75) for odd seeds and not (p = 0.25) for even ones; intervened
  // follows the row's GcrfMode.
  static std::vector<float> ChunkFor(const ModelConfig& config, uint64_t seed,
                                     int64_t step, float state0);

  void set_row_rule(RowRule rule);
  void set_answer_rule(AnswerRule rule);
  // The next `batches` Act() calls fail with `fault`.
  void InjectFault(Fault fault, int batches = 1);

  // While held, Act() blocks until Release(); batches already inside stay
  // there until then.
  void Hold();
  void Release();
  // Waits until `count` batches are blocked inside a held Act() (false if
  // `timeout` passes first).
  bool AwaitHeldBatches(int count, absl::Duration timeout);

  // Sizes of the batches Act() was given, in order (faulted ones included).
  std::vector<int> batch_sizes() const;
  int64_t rows_seen() const;

 private:
  ActResult Answer(const ActInput& input) const;

  const ModelConfig config_;
  const std::string fingerprint_;
  const Precision precision_;
  mutable absl::Mutex mu_;
  RowRule row_rule_ ABSL_GUARDED_BY(mu_);
  AnswerRule answer_rule_ ABSL_GUARDED_BY(mu_);
  Fault fault_ ABSL_GUARDED_BY(mu_) = Fault::kNone;
  int fault_batches_ ABSL_GUARDED_BY(mu_) = 0;
  bool held_ ABSL_GUARDED_BY(mu_) = false;
  int batches_held_ ABSL_GUARDED_BY(mu_) = 0;
  std::vector<int> batch_sizes_ ABSL_GUARDED_BY(mu_);
};

}  // namespace gcvla::testing_util

#endif  // GCVLA_TESTS_TESTING_FAKE_POLICY_MODEL_H_
