#include "tests/testing/fake_policy_model.h"

#include <cmath>
#include <new>
#include <stdexcept>
#include <utility>

namespace gcvla::testing_util {

FakePolicyModel::FakePolicyModel(ModelConfig config, std::string fingerprint,
                                 Precision precision)
    : config_(std::move(config)),
      fingerprint_(std::move(fingerprint)),
      precision_(precision) {}

std::vector<float> FakePolicyModel::ChunkFor(const ModelConfig& config,
                                             uint64_t seed, int64_t step,
                                             float state0) {
  std::vector<float> chunk(size_t(config.action_horizon) * config.action_dim,
                           0.f);
  const double phase = double(seed % 1000003) * 1e-3 + double(step) * 0.1;
  for (int t = 0; t < config.action_horizon; ++t) {
    for (int d : config.physical_dims) {
      chunk[size_t(t) * config.action_dim + d] =
          float(0.5 * std::sin(phase + 0.3 * t + 0.7 * d) + 0.01 * state0);
    }
  }
  return chunk;
}

ActResult FakePolicyModel::Answer(const ActInput& input) const {
  ActResult r;
  r.action_chunk = ChunkFor(config_, input.options.seed, input.history.step,
                            input.state.empty() ? 0.f : input.state[0]);
  r.gc_tokens.assign(kGcSlots, 0);
  r.gc_confidence.assign(kGcSlots, 0.5f);
  r.gc_slot_valid.assign(kGcSlots, false);
  for (int slot = 0; slot < kGcSlots; ++slot) {
    r.gc_tokens[slot] = slot % config_.gc_codebook_size;
    r.gc_slot_valid[slot] = input.view_present[slot / kGcSlotsPerView];
  }
  r.router_probability = input.options.seed % 2 == 1 ? 0.75f : 0.25f;
  r.router_decision = r.router_probability >= config_.router_threshold;
  r.intervened =
      input.options.gcrf_mode == GcrfMode::kForcedOn ||
      (input.options.gcrf_mode == GcrfMode::kRouter && r.router_decision);
  r.q_mu = 0.5f;
  r.q_zero = 0.25f;
  r.mu_selected = true;
  r.correction_inf_norm =
      r.intervened ? 0.5f * config_.residual_scale_epsilon : 0.f;
  r.next_history.step = input.history.step + 1;
  r.next_history.h_flow.assign(config_.gcrf_context_part_dim,
                               0.01f * float(input.history.step + 1));
  // The chunk, normalized, on the physical dims: what the real model keeps.
  for (int t = 0; t < config_.action_horizon; ++t) {
    for (int d : config_.physical_dims) {
      r.next_history.previous_chunk.push_back(
          (r.action_chunk[size_t(t) * config_.action_dim + d] -
           config_.action_mean[d]) /
          config_.action_std[d]);
    }
  }
  return r;
}

std::vector<absl::StatusOr<ActResult>> FakePolicyModel::Act(
    absl::Span<const ActInput> batch) {
  RowRule rule;
  AnswerRule edit;
  Fault fault = Fault::kNone;
  {
    absl::MutexLock lock(&mu_);
    batch_sizes_.push_back(static_cast<int>(batch.size()));
    if (held_) {
      ++batches_held_;
      mu_.Await(absl::Condition(
          +[](bool* held) { return !*held; }, &held_));
      --batches_held_;
    }
    if (fault_batches_ > 0) {
      fault = fault_;
      --fault_batches_;
    }
    rule = row_rule_;
    edit = answer_rule_;
  }
  if (fault == Fault::kThrowRuntimeError) {
    throw std::runtime_error("injected fault");
  }
  if (fault == Fault::kThrowBadAlloc) throw std::bad_alloc();
  std::vector<absl::StatusOr<ActResult>> results;
  results.reserve(batch.size());
  for (const ActInput& input : batch) {
    absl::Status refused = rule ? rule(input) : absl::OkStatus();
    if (refused.ok()) {
      ActResult answer = Answer(input);
      if (edit) edit(input, answer);
      results.push_back(std::move(answer));
    } else {
      results.push_back(std::move(refused));
    }
  }
  return results;
}

void FakePolicyModel::set_row_rule(RowRule rule) {
  absl::MutexLock lock(&mu_);
  row_rule_ = std::move(rule);
}

void FakePolicyModel::set_answer_rule(AnswerRule rule) {
  absl::MutexLock lock(&mu_);
  answer_rule_ = std::move(rule);
}

void FakePolicyModel::InjectFault(Fault fault, int batches) {
  absl::MutexLock lock(&mu_);
  fault_ = fault;
  fault_batches_ = batches;
}

void FakePolicyModel::Hold() {
  absl::MutexLock lock(&mu_);
  held_ = true;
}

void FakePolicyModel::Release() {
  absl::MutexLock lock(&mu_);
  held_ = false;
}

bool FakePolicyModel::AwaitHeldBatches(int count, absl::Duration timeout) {
  struct Args {
    const int* held;
    int count;
  } args{&batches_held_, count};
  absl::MutexLock lock(&mu_);
  return mu_.AwaitWithTimeout(
      absl::Condition(
          +[](Args* a) { return *a->held >= a->count; }, &args),
      timeout);
}

std::vector<int> FakePolicyModel::batch_sizes() const {
  absl::MutexLock lock(&mu_);
  return batch_sizes_;
}

int64_t FakePolicyModel::rows_seen() const {
  absl::MutexLock lock(&mu_);
  int64_t rows = 0;
  for (int size : batch_sizes_) rows += size;
  return rows;
}

}  // namespace gcvla::testing_util
