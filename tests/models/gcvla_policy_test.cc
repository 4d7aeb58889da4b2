// The per-replan math of GcvlaPolicy on batched tensors: masks, the reader
// no-op, the GCRF bound, router and selection rules, residual placements
// against a hand-integrated analytic field, call counts, and real-time
// chunking (the paper's weights, the guided step in closed form, the exact
// zeros, the clean prefix, row independence).
#include "models/gcvla_policy.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>

#include "models/model_weights.h"
#include "models/policy_batch.h"
#include "models/rtc.h"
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

// ---------------------------------------------------------------------------
// Real-time chunking. The expectations below are computed here, by formulas
// written independently of models/rtc.cc and gcvla_policy.cc.

// Eq. 5 of Black et al. 2025, as the paper states it.
double PaperWeight(int horizon, int s, int d, int i) {
  if (i < d) return 1.0;
  if (i >= horizon - s) return 0.0;
  const double c = double(horizon - s - i) / double(horizon - s - d + 1);
  return c * (std::exp(c) - 1.0) / (std::exp(1.0) - 1.0);
}

// min(beta, (1 - tau) / (tau r^2)) with r^2 = (1 - tau)^2 / (tau^2 +
// (1 - tau)^2), simplified: (tau^2 + (1 - tau)^2) / (tau (1 - tau)).
double PaperGuidanceWeight(double tau, double beta) {
  if (tau == 0.0) return beta;
  return std::min(beta,
                  (tau * tau + (1 - tau) * (1 - tau)) / (tau * (1 - tau)));
}

TEST(RtcWeightsTest, ReproduceThePapersWorkedExample) {
  // H = 50, s = 25, d = 5: five 1s, then 0.88, 0.78, 0.68, ..., and zeros
  // from index 25, as issue 26 quotes the paper. By eq. 5 the three are
  // 0.8824, 0.7747 and 0.6767: the quote's 0.78 is 0.7747 rounded up, so
  // the quoted values are checked to their two digits (0.01), and every
  // weight to 1e-12 against PaperWeight.
  const std::vector<double> w =
      RtcPrefixWeights(RtcMode::kGuided, 50, /*executed_steps=*/25,
                       /*delay_steps=*/5);
  ASSERT_EQ(w.size(), 50u);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(w[i], 1.0) << i;
  EXPECT_NEAR(w[5], 0.88, 0.01);
  EXPECT_NEAR(w[6], 0.78, 0.01);
  EXPECT_NEAR(w[7], 0.68, 0.01);
  EXPECT_NEAR(w[6], 0.7747, 5e-5);
  for (int i = 5; i < 25; ++i) {
    EXPECT_NEAR(w[i], PaperWeight(50, 25, 5, i), 1e-12) << i;
    EXPECT_LT(w[i], w[i - 1]) << i;  // strictly decaying over the overlap
    EXPECT_GT(w[i], 0.0) << i;
  }
  for (int i = 25; i < 50; ++i) EXPECT_EQ(w[i], 0.0) << i;
}

TEST(RtcWeightsTest, MatchThePaperOnEveryValidDelayOfOurHorizon) {
  for (int s = 0; s <= 10; ++s) {
    for (int d = 0; d <= std::min(s, 10 - s); ++d) {
      const std::vector<double> soft =
          RtcPrefixWeights(RtcMode::kGuided, 10, s, d);
      const std::vector<double> hard =
          RtcPrefixWeights(RtcMode::kGuidedHard, 10, s, d);
      for (int i = 0; i < 10; ++i) {
        SCOPED_TRACE(::testing::Message()
                     << "s " << s << " d " << d << " i " << i);
        EXPECT_NEAR(soft[i], PaperWeight(10, s, d, i), 1e-12);
        EXPECT_EQ(hard[i], i < d ? 1.0 : 0.0);
      }
    }
  }
  for (RtcMode mode : {RtcMode::kOff, RtcMode::kPrefix}) {
    for (double w : RtcPrefixWeights(mode, 10, 4, 2)) EXPECT_EQ(w, 0.0);
  }
}

TEST(RtcWeightsTest, GuidanceWeightIsThePapersClippedSchedule) {
  EXPECT_EQ(RtcGuidanceWeight(0.0, 10.0), 10.0);
  EXPECT_NEAR(RtcGuidanceWeight(0.5, 10.0), 2.0, 1e-12);
  EXPECT_EQ(RtcGuidanceWeight(0.5, 1.5), 1.5);
  for (int k = 0; k < 10; ++k) {
    for (double beta : {0.5, 5.0, 10.0, 100.0}) {
      EXPECT_NEAR(RtcGuidanceWeight(k / 10.0, beta),
                  PaperGuidanceWeight(k / 10.0, beta), 1e-12)
          << k << " " << beta;
    }
  }
}

ModelConfig PrefixTrainedConfig(int max_delay_steps = 3) {
  ModelConfig config = NegativeMarginConfig();
  config.rtc = RtcConfig{/*max_guidance_weight=*/10.f,
                         /*prefix_trained=*/true, max_delay_steps};
  return config;
}

// A previous chunk (normalized, H_A x P) that differs from row to row.
std::vector<float> PreviousChunk(const ModelConfig& config, int row) {
  const int physical = int(config.physical_dims.size());
  std::vector<float> chunk;
  for (int t = 0; t < config.action_horizon; ++t) {
    for (int p = 0; p < physical; ++p) {
      chunk.push_back(float(0.8 * std::sin(0.7 * t + 1.3 * p + row)));
    }
  }
  return chunk;
}

void SetRtc(ActInput& in, RtcMode mode, int s, int d, float beta,
            const std::vector<float>& previous_chunk) {
  in.options.rtc = {mode, s, d, beta};
  in.history.previous_chunk = previous_chunk;
}

// Y of element (i, j) of one row: the previous chunk's action s + i, i <
// H - s, on physical dim j; else 0.
double Target(const ModelConfig& config, const std::vector<float>& previous,
              int s, int i, int j) {
  const auto p =
      std::find(config.physical_dims.begin(), config.physical_dims.end(), j);
  if (i >= config.action_horizon - s || p == config.physical_dims.end()) {
    return 0.0;
  }
  const int physical = int(config.physical_dims.size());
  return previous[size_t(s + i) * physical +
                  (p - config.physical_dims.begin())];
}

struct GuidedRow {
  RtcMode mode;
  int s, d;
  double beta;  // as applied (the package default where 0 was asked)
  GcrfMode gcrf_mode;
  ResidualPlacement placement;
  bool has_previous_chunk;
};

// The guided Euler integration of one element under v = a x + 0.3 + tau,
// in double: x_hat = x + (1 - tau)(v + rate b d), e = W m (Y - x_hat),
// g = e dx_hat/dx = e (1 + (1 - tau) a), x += dt v + (step's b d) + dt w g.
double HandIntegrateGuided(double x0, double bd, double w_i, double y,
                           bool physical, const GuidedRow& row, int steps) {
  const double dt = 1.0 / steps;
  double x = x0;
  for (int k = 0; k < steps; ++k) {
    const double tau = k * dt;
    const double v = Field(x, tau);
    double rate = 0.0, impulse = 0.0;
    if (row.placement == ResidualPlacement::kAllSteps) rate = 1.0;
    if (row.placement == ResidualPlacement::kFirstStepImpulse && k == 0) {
      rate = steps;
    }
    impulse = rate * dt * bd;
    const double x_hat = x + (1 - tau) * (v + rate * bd);
    const double e = physical ? w_i * (y - x_hat) : 0.0;
    const double g = e * (1 + (1 - tau) * kFieldA);
    x += dt * v + impulse + dt * PaperGuidanceWeight(tau, row.beta) * g;
  }
  if (row.placement == ResidualPlacement::kTerminalImpulse) x += bd;
  return x;
}

TEST(GcvlaPolicyRtcTest, GuidedStepsMatchTheirClosedFormOnAnalyticField) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const std::vector<GuidedRow> rows = {
      {RtcMode::kGuided, 3, 2, 5.0, GcrfMode::kOff,
       ResidualPlacement::kAllSteps, true},
      {RtcMode::kGuidedHard, 2, 2, 10.0, GcrfMode::kForcedOn,
       ResidualPlacement::kAllSteps, true},
      {RtcMode::kGuided, 4, 1, 3.0, GcrfMode::kForcedOn,
       ResidualPlacement::kFirstStepImpulse, true},
      {RtcMode::kGuided, 3, 3, 10.0, GcrfMode::kForcedOn,
       ResidualPlacement::kTerminalImpulse, true},
      {RtcMode::kGuided, 0, 0, 1.0, GcrfMode::kOff,
       ResidualPlacement::kAllSteps, true},
      {RtcMode::kOff, 0, 0, 0.0, GcrfMode::kForcedOn,
       ResidualPlacement::kAllSteps, true},
      {RtcMode::kGuided, 3, 2, 0.0, GcrfMode::kOff,
       ResidualPlacement::kAllSteps, false},  // a first step: unguided
  };
  PolicyBatch batch = MakeBatch(config, rows.size(), [&](int r, ActInput& in) {
    const GuidedRow& row = rows[r];
    in.options.gcrf_mode = row.gcrf_mode;
    in.options.placement = row.placement;
    // beta 10 is asked as 0 (the package default) on row 1.
    SetRtc(in, row.mode, row.s, row.d, r == 1 ? 0.f : float(row.beta),
           row.has_previous_chunk ? PreviousChunk(config, r)
                                  : std::vector<float>());
  });
  const PolicyOutput out =
      policy->Act(batch, [](const torch::Tensor& x, double tau) {
        return kFieldA * x + (0.3 + tau);
      });
  const torch::Tensor x0 = batch.noise.to(torch::kFloat64);
  const torch::Tensor bd = (out.gcrf.correction *
                            out.intervened.to(torch::kFloat32).view({-1, 1, 1}))
                               .to(torch::kFloat64);
  EXPECT_GT(MaxAbs(out.gcrf.correction), 0.05f);
  for (size_t r = 0; r < rows.size(); ++r) {
    SCOPED_TRACE(r);
    GuidedRow row = rows[r];
    const bool applied = row.mode != RtcMode::kOff && row.has_previous_chunk;
    if (!applied) row.beta = 0.0;  // no guidance at all
    const std::vector<float> previous = PreviousChunk(config, r);
    double worst = 0.0, moved = 0.0;
    for (int i = 0; i < config.action_horizon; ++i) {
      const double w_i =
          applied ? (row.mode == RtcMode::kGuidedHard
                         ? (i < row.d ? 1.0 : 0.0)
                         : PaperWeight(config.action_horizon, row.s, row.d, i))
                  : 0.0;
      for (int j = 0; j < config.action_dim; ++j) {
        const bool physical = j < 7;  // tiny: dims 0..6
        const double expected = HandIntegrateGuided(
            x0[r][i][j].item<double>(), bd[r][i][j].item<double>(), w_i,
            Target(config, previous, row.s, i, j), physical, row,
            config.flow_steps);
        const double unguided = HandIntegrate(
            x0[r][i][j].item<double>(), bd[r][i][j].item<double>(),
            row.placement, out.intervened[r].item<bool>(), config.flow_steps);
        worst = std::max(
            worst, std::abs(expected - out.final_x[r][i][j].item<double>()));
        moved = std::max(moved, std::abs(expected - unguided));
      }
    }
    EXPECT_LE(worst, 1e-5);
    // The rows with guidance are far from their unguided integration.
    if (applied) {
      EXPECT_GT(moved, 0.1);
    } else {
      EXPECT_LE(moved, 1e-12);
    }
    EXPECT_EQ(out.rtc.applied[r].item<bool>(), applied);
    EXPECT_FLOAT_EQ(out.rtc.guidance_weight_max[r].item<float>(),
                    float(row.beta));
  }
}

// W = 0 on every row, with the rows still GUIDED: the whole guided path runs
// (autograd, the vector-Jacobian product, the out-of-place forward) and adds
// exactly 0, so each row equals the same batch with RTC off bit for bit.
TEST(GcvlaPolicyRtcTest, ZeroWeightsThroughTheGuidedPathAreBitwiseModeOff) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const auto batch_with = [&](RtcMode mode) {
    return MakeBatch(config, 4, [&](int r, ActInput& in) {
      in.options.gcrf_mode = r == 0 ? GcrfMode::kRouter : GcrfMode::kForcedOn;
      in.options.placement = ResidualPlacement(r % 3);
      SetRtc(in, mode, 3, 2, 5.f, PreviousChunk(config, r));
    });
  };
  PolicyBatch zero = batch_with(RtcMode::kGuided);
  ASSERT_GT(MaxAbs(zero.rtc.weight), 0.5f);
  zero.rtc.weight = at::zeros_like(zero.rtc.weight);
  const PolicyBatch off = batch_with(RtcMode::kOff);
  const PolicyOutput a = policy->Act(zero);
  const PolicyOutput b = policy->Act(off);
  EXPECT_FALSE(a.final_x.is_inference());  // it took the recorded path
  EXPECT_TRUE(b.final_x.is_inference());
  for (int r = 0; r < 4; ++r) {
    ExpectRowBitwiseEqual(a.final_x, b.final_x, r, "W = 0 vs off, x_N");
    ExpectRowBitwiseEqual(a.action_chunk, b.action_chunk, r, "chunk");
    ExpectRowBitwiseEqual(a.next_h_flow, b.next_h_flow, r, "h_flow");
    ExpectRowBitwiseEqual(a.gcrf.correction, b.gcrf.correction, r, "d_t");
    EXPECT_EQ(a.rtc.guidance_weight_max[r].item<float>(), 5.f);
  }
  // With its weights, the same batch moves.
  const PolicyOutput guided = policy->Act(batch_with(RtcMode::kGuided));
  EXPECT_GT(MaxAbs(guided.final_x - b.final_x), 1e-2f);
}

// The prefix error of guided rows against the unguided answer, by beta:
// a stronger guidance pulls the executed-while-in-flight actions closer to
// the previous chunk.
TEST(GcvlaPolicyRtcTest, LargerBetaPullsThePrefixCloserToTheTarget) {
  const ModelConfig config = TinyConfig();
  GcvlaPolicy policy = MakePolicy(config);
  // The previous chunk is the model's own answer to the previous step.
  const PolicyOutput first = policy->Act(MakeBatch(config, 1));
  const std::vector<float> previous(
      first.next_previous_chunk[0].contiguous().data_ptr<float>(),
      first.next_previous_chunk[0].contiguous().data_ptr<float>() +
          first.next_previous_chunk[0].numel());
  const std::vector<float> betas = {0.f, 0.5f, 2.f, 10.f};
  PolicyBatch batch = MakeBatch(config, betas.size(), [&](int r, ActInput& in) {
    in = SyntheticActInput(config, 1);
    in.options.seed = 8;
    in.options.gcrf_mode = GcrfMode::kOff;
    // beta 0 would mean the package default: that row runs RTC off.
    SetRtc(in, r == 0 ? RtcMode::kOff : RtcMode::kGuided, 3, 2, betas[r],
           previous);
  });
  const PolicyOutput out = policy->Act(batch);
  const int s = 3, d = 2, physical = 7;
  std::vector<double> prefix_error(betas.size(), 0.0);
  for (size_t r = 0; r < betas.size(); ++r) {
    for (int i = 0; i < d; ++i) {
      for (int p = 0; p < physical; ++p) {
        prefix_error[r] = std::max(
            prefix_error[r], std::abs(out.final_x[r][i][p].item<double>() -
                                      previous[size_t(s + i) * physical + p]) *
                                 config.action_std[p]);
      }
    }
    if (r > 0) {
      EXPECT_NEAR(out.rtc.prefix_max_abs_error[r].item<float>(),
                  prefix_error[r], 1e-6);
    }
  }
  for (size_t r = 1; r < betas.size(); ++r) {
    EXPECT_LT(prefix_error[r], prefix_error[r - 1]) << "beta " << betas[r];
  }
  EXPECT_LT(prefix_error.back(), 0.25 * prefix_error.front());
}

TEST(GcvlaPolicyRtcTest, PrefixRowsHoldTheirFirstActionsAtTheTargetExactly) {
  const ModelConfig config = PrefixTrainedConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const std::vector<float> previous = PreviousChunk(config, 0);
  const int s = 4, d = 3, physical = 7;
  // Rows: PREFIX under each placement with GCRF forced on, then RTC off.
  const auto batch_with = [&](RtcMode mode) {
    return MakeBatch(config, 4, [&](int r, ActInput& in) {
      in = SyntheticActInput(config, 2);
      in.options.seed = 9;
      in.options.gcrf_mode = GcrfMode::kForcedOn;
      in.options.placement = ResidualPlacement(r % 3);
      SetRtc(in, r < 3 ? mode : RtcMode::kOff, s, d, 0.f, previous);
    });
  };
  const PolicyOutput out = policy->Act(batch_with(RtcMode::kPrefix));
  const PolicyOutput off = policy->Act(batch_with(RtcMode::kOff));
  EXPECT_TRUE(out.final_x.is_inference());  // no autograd for PREFIX
  for (int r = 0; r < 3; ++r) {
    SCOPED_TRACE(r);
    for (int i = 0; i < d; ++i) {
      for (int p = 0; p < physical; ++p) {
        const float y = previous[size_t(s + i) * physical + p];
        EXPECT_EQ(out.final_x[r][i][p].item<float>(), y);
        EXPECT_EQ(out.action_chunk[r][i][p].item<float>(),
                  y * config.action_std[p] + config.action_mean[p]);
      }
    }
    EXPECT_EQ(out.rtc.prefix_max_abs_error[r].item<float>(), 0.f);
    EXPECT_EQ(out.rtc.guidance_weight_max[r].item<float>(), 0.f);
    EXPECT_GT(out.rtc.overlap_rms_error[r].item<float>(), 0.f);
    // The clean prefix conditions the rest of the chunk through attention.
    EXPECT_GT(MaxAbs(out.final_x[r].slice(0, d) - off.final_x[r].slice(0, d)),
              1e-4f);
  }
  // The RTC-off row of the same batch is untouched.
  ExpectRowBitwiseEqual(out.final_x, off.final_x, 3, "off row beside PREFIX");
}

// With every token at the step's flow time, the per-token path is today's:
// PREFIX with d = 0 holds nothing clean and equals RTC off bit for bit.
TEST(GcvlaPolicyRtcTest, PrefixWithZeroDelayIsBitwiseModeOff) {
  const ModelConfig config = PrefixTrainedConfig();
  GcvlaPolicy policy = MakePolicy(config);
  const auto batch_with = [&](RtcMode mode) {
    return MakeBatch(config, 3, [&](int r, ActInput& in) {
      SetRtc(in, mode, r, 0, 0.f, PreviousChunk(config, r));
    });
  };
  const PolicyOutput prefix = policy->Act(batch_with(RtcMode::kPrefix));
  const PolicyOutput off = policy->Act(batch_with(RtcMode::kOff));
  for (int r = 0; r < 3; ++r) {
    EXPECT_TRUE(prefix.rtc.applied[r].item<bool>());
    ExpectRowBitwiseEqual(prefix.final_x, off.final_x, r, "d = 0 vs off");
  }
}

// A row's answer does not depend on its batch mates, RTC or not.
TEST(GcvlaPolicyRtcTest, RowAloneAndInAMixedRtcBatchAgree) {
  const ModelConfig config = PrefixTrainedConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const auto row = [&](int r, ActInput& in) {
    in.options.gcrf_mode = GcrfMode(r % 3);
    in.options.placement = ResidualPlacement((r / 3) % 3);
    const RtcMode modes[] = {RtcMode::kGuided, RtcMode::kOff, RtcMode::kPrefix,
                             RtcMode::kGuidedHard};
    SetRtc(in, modes[r % 4], 4, 2, r % 2 ? 2.f : 0.f, PreviousChunk(config, r));
  };
  const int rows = 8;
  const PolicyOutput mixed = policy->Act(MakeBatch(config, rows, row));
  for (int r = 0; r < rows; ++r) {
    SCOPED_TRACE(r);
    const PolicyOutput alone =
        policy->Act(MakeBatch(config, 1, [&](int, ActInput& in) {
          in.options.seed = 7 + r;
          in = SyntheticActInput(config, r);
          in.options.seed = 7 + r;
          row(r, in);
        }));
    EXPECT_LE(MaxAbs(alone.final_x[0] - mixed.final_x[r]), 1e-5f);
    EXPECT_LE(MaxAbs(alone.next_h_flow[0] - mixed.next_h_flow[r]), 1e-5f);
    EXPECT_LE(std::abs(alone.rtc.overlap_rms_error[0].item<float>() -
                       mixed.rtc.overlap_rms_error[r].item<float>()),
              1e-5f);
  }
}

// One guided row among four is recorded apart (three of four are recorded
// together): its batch mates run the unrecorded path and come out bit for
// bit as in the same batch with the guided row off
// (RowAloneAndInAMixedRtcBatchAgree checks guided rows, half of their
// batch, against themselves alone).
TEST(GcvlaPolicyRtcTest, FewGuidedRowsLeaveTheirBatchMatesUnrecorded) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const auto batch_with = [&](RtcMode first_row) {
    return MakeBatch(config, 4, [&](int r, ActInput& in) {
      in.options.gcrf_mode = GcrfMode(r % 3);
      in.options.placement = ResidualPlacement(r % 3);
      SetRtc(in, r == 0 ? first_row : RtcMode::kOff, 4, 2, 0.f,
             PreviousChunk(config, r));
    });
  };
  const int64_t recorded_before = policy->recorded_rows();
  const PolicyOutput a = policy->Act(batch_with(RtcMode::kGuided));
  const int64_t recorded_a = policy->recorded_rows() - recorded_before;
  const PolicyOutput b = policy->Act(batch_with(RtcMode::kOff));
  // Three guided rows of four are more than half: recorded together.
  const int64_t recorded_before_many = policy->recorded_rows();
  policy->Act(MakeBatch(config, 4, [&](int r, ActInput& in) {
    SetRtc(in, r < 3 ? RtcMode::kGuided : RtcMode::kOff, 4, 2, 0.f,
           PreviousChunk(config, r));
  }));
  const int64_t recorded_many = policy->recorded_rows() - recorded_before_many;

  EXPECT_EQ(recorded_a, config.flow_steps);  // one row at each step
  EXPECT_EQ(recorded_many, 4 * config.flow_steps);
  EXPECT_FALSE(a.final_x.is_inference());  // a guided batch
  for (int r = 1; r < 4; ++r) {
    ExpectRowBitwiseEqual(a.final_x, b.final_x, r, "batch mate, x_N");
    ExpectRowBitwiseEqual(a.next_h_flow, b.next_h_flow, r, "h_flow");
    EXPECT_EQ(a.rtc.guidance_weight_max[r].item<float>(), 0.f);
  }
  EXPECT_GT(MaxAbs(a.final_x[0] - b.final_x[0]), 1e-3f);  // it was guided
  EXPECT_EQ(a.rtc.guidance_weight_max[0].item<float>(),
            config.rtc_settings().max_guidance_weight);
}

TEST(GcvlaPolicyRtcTest, NoPreviousChunkRunsUnguidedAndSaysSo) {
  const ModelConfig config = PrefixTrainedConfig();
  GcvlaPolicy policy = MakePolicy(config);
  const auto batch_with = [&](RtcMode mode) {
    return MakeBatch(config, 3, [&](int r, ActInput& in) {
      SetRtc(in, r == 0 ? mode : RtcMode::kOff, 3, 2, 0.f, {});
    });
  };
  for (RtcMode mode :
       {RtcMode::kGuided, RtcMode::kGuidedHard, RtcMode::kPrefix}) {
    const PolicyOutput out = policy->Act(batch_with(mode));
    const PolicyOutput off = policy->Act(batch_with(RtcMode::kOff));
    EXPECT_FALSE(out.rtc.applied[0].item<bool>());
    EXPECT_EQ(out.rtc.prefix_max_abs_error[0].item<float>(), 0.f);
    EXPECT_TRUE(out.final_x.is_inference());  // nothing recorded
    ExpectRowBitwiseEqual(out.final_x, off.final_x, 0, "first step");
  }
}

TEST(GcvlaPolicyRtcTest, WeightsNeverRequireGrad) {
  GcvlaPolicy policy = MakePolicy(TinyConfig());
  int parameters = 0;
  for (const torch::Tensor& p : policy->parameters()) {
    EXPECT_FALSE(p.requires_grad());
    ++parameters;
  }
  EXPECT_GT(parameters, 50);
}

TEST(GcvlaPolicyRtcTest, NextPreviousChunkIsXNOnThePhysicalDims) {
  const ModelConfig config = NegativeMarginConfig();
  GcvlaPolicy policy = MakePolicy(config);
  ForceSelectionOfMu(policy, 10.0);
  const PolicyOutput out =
      policy->Act(MakeBatch(config, 2, [](int, ActInput& in) {
        in.options.gcrf_mode = GcrfMode::kForcedOn;
        in.options.placement = ResidualPlacement::kTerminalImpulse;
      }));
  ASSERT_EQ(out.next_previous_chunk.size(2), 7);
  // After the terminal impulse: x_N itself.
  EXPECT_TRUE(at::equal(out.next_previous_chunk, out.final_x.slice(2, 0, 7)));
}

TEST(GcvlaPolicyRtcTest, BadRtcOptionsAreRefusedNamingTheFieldAndValue) {
  const ModelConfig config = TinyConfig();
  const ModelConfig trained = PrefixTrainedConfig(/*max_delay_steps=*/2);
  struct Case {
    const ModelConfig* config;
    RtcOptions rtc;
    size_t previous_floats;
    const char* message;
  };
  const float nan = std::nanf("");
  const std::vector<Case> cases = {
      {&config,
       {RtcMode::kGuided, 11, 0, 0.f},
       70,
       "options.rtc.executed_steps: 11 is outside [0, 10]"},
      {&config,
       {RtcMode::kGuided, 2, 3, 0.f},
       70,
       "options.rtc.delay_steps: 3 is more than executed_steps = 2"},
      {&config,
       {RtcMode::kGuided, 8, 3, 0.f},
       70,
       "options.rtc.delay_steps: 3 is more than H - executed_steps = 2"},
      {&config,
       {RtcMode::kGuided, 2, 1, -1.f},
       70,
       "options.rtc.max_guidance_weight: -1 must be finite and >= 0"},
      {&config,
       {RtcMode::kGuided, 2, 1, nan},
       70,
       "options.rtc.max_guidance_weight: nan must be finite and >= 0"},
      {&config,
       {RtcMode::kPrefix, 2, 1, 0.f},
       70,
       "options.rtc.mode: prefix (training-time RTC) needs a package trained "
       "for it, and package tiny is not"},
      {&trained,
       {RtcMode::kPrefix, 4, 3, 0.f},
       70,
       "options.rtc.delay_steps: 3 is more than the 2 package tiny was "
       "trained for"},
      {&config,
       {RtcMode::kGuided, 2, 1, 0.f},
       69,
       "history.previous_chunk must be empty or 70 finite floats, got 69"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.message);
    ActInput in = SyntheticActInput(*c.config, 0);
    in.options.rtc = c.rtc;
    in.history.previous_chunk.assign(c.previous_floats, 0.25f);
    const absl::Status status = ValidateActInput(*c.config, 5, in);
    EXPECT_EQ(status.code(), absl::StatusCode::kInvalidArgument);
    EXPECT_THAT(std::string(status.message()),
                ::testing::HasSubstr(std::string("batch row 5: ") + c.message));
  }
  ActInput good = SyntheticActInput(trained, 0);
  SetRtc(good, RtcMode::kPrefix, 4, 2, 0.f, PreviousChunk(trained, 0));
  EXPECT_TRUE(ValidateActInput(trained, 0, good).ok());
}

}  // namespace
}  // namespace gcvla
