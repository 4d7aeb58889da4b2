// The per-replan math of GcvlaPolicy on batched tensors: masks, the reader
// no-op, the GCRF bound, router and selection rules, residual placements
// against a hand-integrated analytic field, and call counts.
#include "models/gcvla_policy.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

#include "models/model_weights.h"
#include "models/policy_batch.h"
#include "models/synthetic_observation.h"
#include "tests/models/policy_test_util.h"

namespace gcvla {
namespace {

using testing_util::TinyConfig;

GcvlaPolicy MakePolicy(const ModelConfig& config) {
  GcvlaPolicy policy(config);
  InitializeWeights(/*seed=*/0, *policy);
  policy->eval();
  return policy;
}

// `rows` synthetic rows with seeds 7, 8, ...; `edit` adjusts each row.
PolicyBatch MakeBatch(const ModelConfig& config, int rows,
                      const std::function<void(int, ActInput&)>& edit = {}) {
  std::vector<ActInput> inputs;
  for (int i = 0; i < rows; ++i) {
    ActInput in = SyntheticActInput(config, i);
    in.options.seed = 7 + i;
    if (edit) edit(i, in);
    inputs.push_back(std::move(in));
  }
  return BuildPolicyBatch(config, inputs);
}

float MaxAbs(const torch::Tensor& t) { return t.abs().max().item<float>(); }

// Which comparisons are bitwise. Two rows of one batch go through different
// parts of a batched GEMM (OpenBLAS's Haswell and Zen kernels give them
// different float32 accumulation orders, so identical rows differ in the last
// bits), so rows are never compared with each other bit for bit. The same row
// of two batches of the same shape, built from the same inputs except for an
// option whose effect is supposed to be exactly zero, takes the same
// computation path on any kernel: that is what these tests compare, bit for
// bit, so that any effect at all (a reader adding 1e-9, a router applying d)
// fails them.
void ExpectRowBitwiseEqual(const torch::Tensor& a, const torch::Tensor& b,
                           int64_t row, const std::string& label) {
  EXPECT_TRUE(at::equal(a[row], b[row]))
      << label << ": row " << row << " differs by " << MaxAbs(a[row] - b[row]);
}

// Makes every row keep mu (Q(c, mu) == Q(c, 0) > Q(c, 0) + m for m < 0) and
// scales mu so that the correction is far from zero.
void ForceSelectionOfMu(GcvlaPolicy& policy, double mu_scale) {
  torch::NoGradGuard no_grad;
  policy->gcrf->value->fc2->weight.zero_();
  policy->gcrf->residual->fc2->weight.mul_(mu_scale);
}

ModelConfig NegativeMarginConfig() {
  ModelConfig config = TinyConfig();
  config.selection_margin = -1.0f;
  return config;
}

TEST(GcvlaPolicyTest, MissingViewPixelsChangeNothing) {
  GcvlaPolicy policy = MakePolicy(TinyConfig());
  PolicyBatch batch = MakeBatch(TinyConfig(), 2, [](int, ActInput& in) {
    in.view_present[1] = false;
    in.images[1].clear();
  });
  const PolicyOutput zeros = policy->Act(batch);
  PolicyBatch noisy = batch;
  noisy.images = batch.images.clone();
  noisy.images.select(1, 1).uniform_(-1.0, 1.0);
  const PolicyOutput changed = policy->Act(noisy);
  EXPECT_LE(MaxAbs(changed.final_x - zeros.final_x), 1e-6f);
  EXPECT_TRUE(at::equal(changed.gc.tokens, zeros.gc.tokens));
  EXPECT_LE(MaxAbs(changed.next_h_flow - zeros.next_h_flow), 1e-6f);

  // The same edit on a present view does change the result.
  PolicyBatch present = batch;
  present.images = batch.images.clone();
  present.images.select(1, 0).uniform_(-1.0, 1.0);
  EXPECT_GT(MaxAbs(policy->Act(present).final_x - zeros.final_x), 1e-4f);

  const torch::Tensor valid = zeros.gc_valid[0];
  EXPECT_EQ(valid.slice(0, 0, 100).sum().item<int64_t>(), 100);
  EXPECT_EQ(valid.slice(0, 100, 200).sum().item<int64_t>(), 0);
  EXPECT_EQ(valid.slice(0, 200, 300).sum().item<int64_t>(), 100);
}

TEST(GcvlaPolicyTest, FreshReaderIsExactNoOp) {
  GcvlaPolicy policy = MakePolicy(TinyConfig());
  // Four copies of one observation and seed, row r in reader mode r, against
  // the same four rows all in full mode: a fresh reader adds exactly zero, so
  // each row equals its full-mode twin bit for bit.
  const auto four_copies = [](bool vary_mode) {
    return MakeBatch(TinyConfig(), 4, [=](int i, ActInput& in) {
      in = SyntheticActInput(TinyConfig(), 0);
      in.options.seed = 7;
      in.options.reader_mode = vary_mode ? ReaderMode(i) : ReaderMode::kFull;
    });
  };
  const PolicyBatch modes = four_copies(/*vary_mode=*/true);
  const PolicyBatch all_full = four_copies(/*vary_mode=*/false);
  const torch::Tensor x = policy->Act(modes).final_x;
  const torch::Tensor x_full = policy->Act(all_full).final_x;
  for (int mode = 1; mode < 4; ++mode) {
    ExpectRowBitwiseEqual(x, x_full, mode, "reader mode vs full");
    // Rows of one batch: equal up to float32 accumulation order.
    EXPECT_LE(MaxAbs(x[mode] - x[0]), 1e-5f) << "reader mode " << mode;
  }
  // Once the reader's output projections are non-zero, the modes differ.
  {
    torch::NoGradGuard no_grad;
    for (auto& item : policy->reader->named_parameters()) {
      if (item.key().find("out_proj") != std::string::npos) {
        item.value().normal_(0.0, 0.5);
      }
    }
  }
  const torch::Tensor trained = policy->Act(modes).final_x;
  EXPECT_GT(MaxAbs(trained[0] - trained[1]), 1e-4f);  // full vs removed
  EXPECT_GT(MaxAbs(trained[2] - trained[3]), 1e-4f);  // head vs wrist
  ExpectRowBitwiseEqual(trained, x, 1, "removed never reads");
}

TEST(GcvlaPolicyTest, ResidualIsBoundedByEpsilonEvenForHugeMu) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 1e6);
  PolicyBatch batch = MakeBatch(config, 4, [](int, ActInput& in) {
    in.options.gcrf_mode = GcrfMode::kForcedOn;
  });
  const PolicyOutput out = policy->Act(batch);
  const float epsilon = config.residual_scale_epsilon;
  EXPECT_TRUE(out.gcrf.mu_selected.all().item<bool>());
  EXPECT_LE(MaxAbs(out.gcrf.correction), epsilon);
  EXPECT_NEAR(MaxAbs(out.gcrf.correction), epsilon, 1e-6);  // tanh saturates
  const torch::Tensor physical = policy->gcrf->physical_mask.to(torch::kBool);
  EXPECT_EQ(MaxAbs(out.gcrf.correction.index({"...", physical.logical_not()})),
            0.f);
  EXPECT_EQ(MaxAbs(out.action_chunk.index({"...", physical.logical_not()})),
            0.f);
  EXPECT_GT(MaxAbs(out.action_chunk.index({"...", physical})), 0.f);
}

TEST(GcvlaPolicyTest, RouterDecisionZeroGivesGcrfOffChunk) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  // Row 0 in `first_mode`, row 1 GCRF off; one observation and seed.
  const auto act = [&](double router_bias, GcrfMode first_mode) {
    torch::NoGradGuard no_grad;
    policy->gcrf->router->fc2->bias.fill_(router_bias);
    PolicyBatch batch = MakeBatch(config, 2, [=](int i, ActInput& in) {
      in = SyntheticActInput(TinyConfig(), 5);
      in.options.seed = 11;
      in.options.gcrf_mode = i == 0 ? first_mode : GcrfMode::kOff;
    });
    return policy->Act(batch);
  };
  // b_t = 0: row 0 under the router equals row 0 with GCRF off bit for bit
  // (same batch shape and row: the same computation, plus exactly 0 * d).
  const PolicyOutput closed = act(-50.0, GcrfMode::kRouter);
  const PolicyOutput off = act(-50.0, GcrfMode::kOff);
  EXPECT_FALSE(closed.intervened[0].item<bool>());
  ExpectRowBitwiseEqual(closed.action_chunk, off.action_chunk, 0,
                        "router closed vs GCRF off");
  ExpectRowBitwiseEqual(closed.next_h_flow, off.next_h_flow, 0,
                        "router closed vs GCRF off, h_flow");
  EXPECT_GT(MaxAbs(closed.gcrf.correction[0]), 0.01f);  // d existed, unused

  const PolicyOutput open = act(50.0, GcrfMode::kRouter);
  EXPECT_TRUE(open.intervened[0].item<bool>());
  EXPECT_GT(MaxAbs(open.action_chunk[0] - open.action_chunk[1]), 1e-4f);

  // The router's own b_t is reported whatever the mode; intervened follows
  // the mode.
  EXPECT_FALSE(closed.gcrf.router_decision[0].item<bool>());
  EXPECT_TRUE(open.gcrf.router_decision[0].item<bool>());
  const PolicyOutput open_off = act(50.0, GcrfMode::kOff);
  EXPECT_TRUE(open_off.gcrf.router_decision[0].item<bool>());
  EXPECT_FALSE(open_off.intervened[0].item<bool>());
  const PolicyOutput closed_forced = act(-50.0, GcrfMode::kForcedOn);
  EXPECT_FALSE(closed_forced.gcrf.router_decision[0].item<bool>());
  EXPECT_TRUE(closed_forced.intervened[0].item<bool>());
}

TEST(GcvlaPolicyTest, SelectionKeepsMuOnlyAboveMargin) {
  // Random weights: the rule holds row by row, whatever Q says.
  GcvlaPolicy policy = MakePolicy(TinyConfig());
  const PolicyOutput out = policy->Act(MakeBatch(TinyConfig(), 16));
  for (int r = 0; r < 16; ++r) {
    const bool expected =
        out.gcrf.q_mu[r].item<float>() >
        out.gcrf.q_zero[r].item<float>() + TinyConfig().selection_margin;
    EXPECT_EQ(out.gcrf.mu_selected[r].item<bool>(), expected) << r;
    if (!expected) {
      EXPECT_EQ(MaxAbs(out.gcrf.correction[r]), 0.f) << r;
    }
  }
  // Q(c, mu) == Q(c, 0) is not above a margin of 0: z = 0, so forcing GCRF
  // on changes nothing.
  // Row 0 forced on against row 0 with GCRF off, in batches of one shape.
  ForceSelectionOfMu(policy, 10.0);
  const auto act = [&](GcrfMode first_mode) {
    return policy->Act(MakeBatch(TinyConfig(), 2, [=](int i, ActInput& in) {
      in = SyntheticActInput(TinyConfig(), 2);
      in.options.gcrf_mode = i == 0 ? first_mode : GcrfMode::kOff;
    }));
  };
  const PolicyOutput tie = act(GcrfMode::kForcedOn);
  const PolicyOutput off = act(GcrfMode::kOff);
  EXPECT_TRUE(tie.intervened[0].item<bool>());
  EXPECT_FALSE(tie.gcrf.mu_selected[0].item<bool>());
  EXPECT_EQ(MaxAbs(tie.gcrf.correction), 0.f);
  ExpectRowBitwiseEqual(tie.final_x, off.final_x, 0, "tie vs GCRF off");
}

// v(x, tau) = a x + (0.3 + tau), integrated by hand in double precision.
constexpr double kFieldA = -0.7;
double Field(double x, double tau) { return kFieldA * x + 0.3 + tau; }

double HandIntegrate(double x0, double d, ResidualPlacement placement,
                     bool intervened, int steps) {
  const double dt = 1.0 / steps;
  const double bd = intervened ? d : 0.0;
  double x = x0;
  for (int k = 0; k < steps; ++k) {
    x += dt * Field(x, k * dt);
    if (placement == ResidualPlacement::kAllSteps) x += dt * bd;
    if (placement == ResidualPlacement::kFirstStepImpulse && k == 0) x += bd;
  }
  if (placement == ResidualPlacement::kTerminalImpulse) x += bd;
  return x;
}

TEST(GcvlaPolicyTest, PlacementsMatchHandIntegrationOfAnalyticField) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  // Rows: the three placements with GCRF forced on, then GCRF off.
  PolicyBatch batch = MakeBatch(config, 4, [](int i, ActInput& in) {
    in.options.gcrf_mode = i < 3 ? GcrfMode::kForcedOn : GcrfMode::kOff;
    in.options.placement = ResidualPlacement(i % 3);
  });
  const VelocityOverride field = [](const torch::Tensor& x, double tau) {
    return kFieldA * x + (0.3 + tau);
  };
  const PolicyOutput out = policy->Act(batch, field);
  const torch::Tensor x0 = batch.noise.to(torch::kFloat64);
  const torch::Tensor d = out.gcrf.correction.to(torch::kFloat64);
  EXPECT_GT(MaxAbs(out.gcrf.correction), 0.05f);
  for (int r = 0; r < 4; ++r) {
    SCOPED_TRACE(r);
    const auto placement = ResidualPlacement(r % 3);
    const bool intervened = r < 3;
    EXPECT_EQ(out.intervened[r].item<bool>(), intervened);
    double worst = 0.0;
    for (int64_t i = 0; i < x0[r].numel(); ++i) {
      const double expected = HandIntegrate(
          x0[r].flatten()[i].item<double>(), d[r].flatten()[i].item<double>(),
          placement, intervened, config.flow_steps);
      worst = std::max(
          worst,
          std::abs(expected - out.final_x[r].flatten()[i].item<double>()));
    }
    EXPECT_LE(worst, 1e-5);
  }
}

TEST(GcvlaPolicyTest, TerminalImpulseAddsExactlyTheIntegratedCorrection) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  PolicyBatch batch = MakeBatch(config, 2, [](int i, ActInput& in) {
    in = SyntheticActInput(TinyConfig(), 1);
    in.options.seed = 3;
    in.options.gcrf_mode = i == 0 ? GcrfMode::kForcedOn : GcrfMode::kOff;
    in.options.placement = ResidualPlacement::kTerminalImpulse;
  });
  const PolicyOutput out = policy->Act(batch);  // the real ActionExpert
  // sum_k delta_tau * d = d: the terminal action moves by d exactly.
  const torch::Tensor moved = out.final_x[0] - out.final_x[1];
  EXPECT_GT(MaxAbs(out.gcrf.correction[0]), 0.05f);
  EXPECT_LE(MaxAbs(moved - out.gcrf.correction[0]), 1e-6f);
}

TEST(GcvlaPolicyTest, ExplorationSamplesTheLatentAroundMu) {
  const ModelConfig config = TinyConfig();
  GcvlaPolicy policy = MakePolicy(config);
  const auto batch_with = [&](float sigma, uint64_t seed_offset,
                              GcrfMode mode) {
    return MakeBatch(config, 2, [&](int, ActInput& in) {
      in.options.seed += seed_offset;
      in.options.latent_sigma = sigma;
      in.options.gcrf_mode = mode;
    });
  };
  const PolicyBatch plain = batch_with(0.f, 0, GcrfMode::kForcedOn);
  const PolicyBatch explored = batch_with(0.5f, 0, GcrfMode::kForcedOn);
  const PolicyOutput a = policy->Act(plain);
  const PolicyOutput b = policy->Act(explored);

  // x_0 is the row seed's alone; eps has a stream of its own, fixed by it.
  EXPECT_TRUE(at::equal(plain.noise, explored.noise));
  EXPECT_TRUE(at::equal(explored.exploration,
                        batch_with(0.5f, 0, GcrfMode::kForcedOn).exploration));
  EXPECT_FALSE(at::equal(explored.exploration,
                         batch_with(0.5f, 1, GcrfMode::kForcedOn).exploration));
  const int64_t latent = int64_t{config.action_horizon} * config.action_dim;
  for (int64_t row = 0; row < 2; ++row) {
    SCOPED_TRACE(row);
    ASSERT_EQ(b.gcrf.latent[row].numel(), latent);
    // Without exploration z is the selection: mu or 0.
    const torch::Tensor selected = a.gcrf.mu_selected[row].item<bool>()
                                       ? a.gcrf.mu[row]
                                       : at::zeros_like(a.gcrf.mu[row]);
    EXPECT_TRUE(at::equal(a.gcrf.latent[row], selected));
    // With it, z - mu is sigma * N(0, I).
    const torch::Tensor eps = (b.gcrf.latent[row] - b.gcrf.mu[row]) / 0.5;
    EXPECT_LT(std::abs(eps.mean().item<float>()), 0.3f);
    EXPECT_NEAR(eps.std().item<float>(), 1.0f, 0.3f);
    // d_t comes from the sampled z.
    const torch::Tensor expected_d =
        (config.residual_scale_epsilon * b.gcrf.latent[row].tanh())
            .view({config.action_horizon, config.action_dim}) *
        policy->gcrf->physical_mask;
    EXPECT_TRUE(at::allclose(b.gcrf.correction[row], expected_d));
  }
  EXPECT_EQ(b.gcrf_context.size(1), config.gcrf_context_dim());
  // Not intervening, the sampled latent changes no action.
  const PolicyOutput off_plain =
      policy->Act(batch_with(0.f, 0, GcrfMode::kOff));
  const PolicyOutput off_explored =
      policy->Act(batch_with(0.5f, 0, GcrfMode::kOff));
  ExpectRowBitwiseEqual(off_plain.action_chunk, off_explored.action_chunk, 0,
                        "gcrf off, exploring");
}

TEST(GcvlaPolicyTest, NegativeOrNonFiniteLatentSigmaIsRefused) {
  const ModelConfig config = TinyConfig();
  for (float sigma : {-0.1f, std::nanf(""), INFINITY}) {
    ActInput in = SyntheticActInput(config, 0);
    in.options.latent_sigma = sigma;
    const absl::Status status = ValidateActInput(config, 3, in);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument) << sigma;
    EXPECT_THAT(std::string(status.message()),
                ::testing::HasSubstr("batch row 3: options.latent_sigma"));
  }
}

TEST(GcvlaPolicyTest, PrefixOncePerRequestAndVelocityOncePerStep) {
  GcvlaPolicy policy = MakePolicy(TinyConfig());
  const PolicyBatch batch = MakeBatch(TinyConfig(), 4);
  const int64_t prefix_before = policy->prefix_encodes();
  const int64_t velocity_before = policy->velocity_evaluations();
  policy->Act(batch);
  // One prefix encode serves the whole batch (each request once), and the
  // k = 0 velocity feeding the GCRF context is reused by the first step.
  EXPECT_EQ(policy->prefix_encodes() - prefix_before, 1);
  EXPECT_EQ(policy->velocity_evaluations() - velocity_before,
            TinyConfig().flow_steps);

  int override_calls = 0;
  policy->Act(batch, [&](const torch::Tensor& x, double tau) {
    EXPECT_NEAR(tau, override_calls * 0.1, 1e-12);
    ++override_calls;
    return at::zeros_like(x);
  });
  EXPECT_EQ(override_calls, TinyConfig().flow_steps);
}

}  // namespace
}  // namespace gcvla
