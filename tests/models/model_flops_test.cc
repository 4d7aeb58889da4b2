// CountRequestFlops against an independent count: the real GcvlaPolicy's
// modules are walked, each Linear/Conv2d weight contributes 2 * in * out per
// row it processes (rows derived from the module path and the parameters'
// own shapes, not from the config's helpers), each Attention its two
// products; plus hand-computed figures for single parts of the tiny config.
#include "models/model_flops.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <fstream>
#include <optional>
#include <set>
#include <sstream>
#include <string>

#include "absl/strings/match.h"
#include "models/gcvla_policy.h"

namespace gcvla {
namespace {

ModelConfig ShippedConfig(const std::string& name) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                   ".json");
  std::ostringstream text;
  text << in.rdbuf();
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(text.str());
  EXPECT_TRUE(config.ok()) << name << ": " << config.status();
  return config.ok() ? *config : ModelConfig();
}

enum class Phase { kPrefix, kGcHead, kFlowStep, kGcrf };

// Row counts per request, read off the policy's own parameters.
struct Rows {
  double sequence;  // VLM tokens: text + state + view patches + GC queries
  double gc_slots;  // GC query tokens
  double horizon;   // action tokens
  double queries;   // reader pooling queries
  double patches;   // conv output positions, all views
};

Rows RowsOf(GcvlaPolicyImpl& policy, const ModelConfig& config) {
  const VlmImpl& vlm = *policy.vlm;
  const auto& conv = policy.vlm->patch_embed->options;
  const int64_t side =
      (config.image_size - conv.kernel_size()->at(0)) / conv.stride()->at(0) +
      1;
  Rows rows;
  rows.gc_slots = vlm.gc_queries.size(0);
  rows.sequence = vlm.text_pos.size(0) + 1 +
                  vlm.view_embed.size(0) * vlm.patch_pos.size(0) +
                  rows.gc_slots;
  rows.horizon = policy.action_expert->pos_embed.size(0);
  rows.queries = policy.reader->queries.size(0);
  rows.patches = double(vlm.view_embed.size(0) * side * side);
  return rows;
}

struct Usage {
  Phase phase;
  double rows;
};

bool IsKeyValue(const std::string& path) {
  return absl::EndsWith(path, ".k_proj") || absl::EndsWith(path, ".v_proj");
}

// Which part of a request runs Linear `path`, on how many rows.
std::optional<Usage> LinearUsage(const std::string& path, const Rows& r) {
  if (path == "vlm.state_proj" || path == "action_expert.state_proj") {
    return Usage{Phase::kPrefix, 1};
  }
  if (absl::StartsWith(path, "vlm.blocks.") ||
      absl::StartsWith(path, "vlm.gc_blocks.")) {
    return Usage{Phase::kPrefix, r.sequence};
  }
  if (path == "gc_head.proj") return Usage{Phase::kGcHead, r.gc_slots};
  if (absl::StartsWith(path, "reader.pool.")) {
    return Usage{Phase::kPrefix, IsKeyValue(path) ? r.gc_slots : r.queries};
  }
  if (absl::StartsWith(path, "reader.blocks.")) {
    return IsKeyValue(path) ? Usage{Phase::kPrefix, r.queries}
                            : Usage{Phase::kFlowStep, r.horizon};
  }
  if (absl::StartsWith(path, "action_expert.time_mlp.")) {
    return Usage{Phase::kFlowStep, 1};
  }
  if (absl::StartsWith(path, "action_expert.blocks.") &&
      absl::StrContains(path, ".cross_attn.") && IsKeyValue(path)) {
    return Usage{Phase::kPrefix, r.sequence};
  }
  if (absl::StartsWith(path, "action_expert.")) {
    return Usage{Phase::kFlowStep, r.horizon};
  }
  if (absl::StartsWith(path, "gcrf.value.")) return Usage{Phase::kGcrf, 2};
  if (absl::StartsWith(path, "gcrf.")) return Usage{Phase::kGcrf, 1};
  return std::nullopt;
}

// Query and key rows of the attention products of Attention `path`.
std::optional<std::pair<Usage, double>> AttentionUsage(const std::string& path,
                                                       const Rows& r) {
  if (absl::StartsWith(path, "vlm.")) {
    return std::make_pair(Usage{Phase::kPrefix, r.sequence}, r.sequence);
  }
  if (path == "reader.pool") {
    return std::make_pair(Usage{Phase::kPrefix, r.queries}, r.gc_slots);
  }
  if (absl::StartsWith(path, "reader.blocks.")) {
    return std::make_pair(Usage{Phase::kFlowStep, r.horizon}, r.queries);
  }
  if (absl::EndsWith(path, ".self_attn")) {
    return std::make_pair(Usage{Phase::kFlowStep, r.horizon}, r.horizon);
  }
  if (absl::EndsWith(path, ".cross_attn")) {
    return std::make_pair(Usage{Phase::kFlowStep, r.horizon}, r.sequence);
  }
  return std::nullopt;
}

// Parameters that are neither a module's weight/bias nor a GEMM operand:
// added embeddings and learned query tokens.
const std::set<std::string>& AddedParameters() {
  static const auto* names = new std::set<std::string>{
      "vlm.text_pos",   "vlm.patch_pos",  "vlm.view_embed",
      "vlm.gc_queries", "reader.queries", "action_expert.pos_embed"};
  return *names;
}

struct WalkedFlops {
  double by_phase[4] = {0, 0, 0, 0};
  double& operator[](Phase p) { return by_phase[static_cast<int>(p)]; }
  std::set<std::string> counted_parameters;
};

void WalkModule(const std::string& path, torch::nn::Module& module,
                const Rows& rows, WalkedFlops& out) {
  const auto count_weights = [&] {
    out.counted_parameters.insert(path + ".weight");
    out.counted_parameters.insert(path + ".bias");
  };
  if (auto* linear = module.as<torch::nn::LinearImpl>()) {
    const std::optional<Usage> use = LinearUsage(path, rows);
    ASSERT_TRUE(use.has_value()) << "no row count for Linear " << path;
    out[use->phase] +=
        2.0 * use->rows * linear->weight.size(0) * linear->weight.size(1);
    count_weights();
  } else if (auto* conv = module.as<torch::nn::Conv2dImpl>()) {
    ASSERT_EQ(path, "vlm.patch_embed");
    // As a GEMM: one row per output position, K = in_channels * kh * kw.
    const torch::Tensor& w = conv->weight;
    out[Phase::kPrefix] +=
        2.0 * rows.patches * w.size(0) * (w.size(1) * w.size(2) * w.size(3));
    count_weights();
  } else if (auto* attn = module.as<AttentionImpl>()) {
    const auto use = AttentionUsage(path, rows);
    ASSERT_TRUE(use.has_value()) << "no row count for Attention " << path;
    const double width = attn->q_proj->weight.size(0);
    // Q K^T and softmax(.) V, each 2 * queries * keys * width over heads.
    out[use->first.phase] +=
        2.0 * (2.0 * use->first.rows * use->second * width);
  } else if (module.as<torch::nn::LayerNormImpl>() != nullptr ||
             module.as<torch::nn::EmbeddingImpl>() != nullptr) {
    count_weights();  // elementwise / lookup: no matmul work
  }
}

WalkedFlops Walk(GcvlaPolicyImpl& policy, const ModelConfig& config) {
  const Rows rows = RowsOf(policy, config);
  WalkedFlops out;
  for (const auto& item : policy.named_modules()) {
    WalkModule(item.key(), *item.value(), rows, out);
  }
  if (policy.gc_head->codebook.defined()) {
    const torch::Tensor& codebook = policy.gc_head->codebook;
    out[Phase::kGcHead] +=
        2.0 * rows.gc_slots * codebook.size(0) * codebook.size(1);
    out.counted_parameters.insert("gc_head.codebook");
  }
  return out;
}

int64_t Exact(double flops) {
  EXPECT_EQ(flops, std::floor(flops)) << "not an integer count";
  return static_cast<int64_t>(flops);
}

class ModelFlopsWalkTest : public ::testing::TestWithParam<const char*> {};

TEST_P(ModelFlopsWalkTest, PartsMatchTheModulesGemmShapes) {
  const ModelConfig config = ShippedConfig(GetParam());
  GcvlaPolicy policy(config);
  WalkedFlops walked = Walk(*policy, config);
  // Every parameter is a counted GEMM operand or known to add no matmul.
  for (const auto& item : policy->named_parameters()) {
    EXPECT_TRUE(walked.counted_parameters.count(item.key()) > 0 ||
                AddedParameters().count(item.key()) > 0)
        << "parameter " << item.key() << " is not accounted for";
  }

  // Compared as integers (every count is one, far below 2^53) so that a
  // mismatch prints the exact FLOPs rather than 6 significant digits.
  const RequestFlops flops = CountRequestFlops(config);
  EXPECT_EQ(Exact(flops.gc_head), Exact(walked[Phase::kGcHead]));
  EXPECT_EQ(Exact(flops.prefix),
            Exact(walked[Phase::kPrefix] + walked[Phase::kGcHead]));
  EXPECT_EQ(Exact(flops.flow_step), Exact(walked[Phase::kFlowStep]));
  EXPECT_EQ(flops.flow_steps, config.flow_steps);
  EXPECT_EQ(Exact(flops.gcrf), Exact(walked[Phase::kGcrf]));
  EXPECT_EQ(Exact(flops.total()),
            Exact(walked[Phase::kPrefix] + walked[Phase::kGcHead] +
                  config.flow_steps * walked[Phase::kFlowStep] +
                  walked[Phase::kGcrf]));
  EXPECT_GT(flops.flow_step, 0);
}

INSTANTIATE_TEST_SUITE_P(ShippedConfigs, ModelFlopsWalkTest,
                         ::testing::Values("tiny", "small", "base"),
                         [](const auto& info) {
                           return std::string(info.param);
                         });

TEST(ModelFlopsTest, TinyVlmBlockMatchesHandCount) {
  // tiny: L = 32 text + 1 state + 3 views x (32/8)^2 patches + 300 GC = 381,
  // d = 64, mlp = 256.
  //   q, k, v, out: 4 x 2 x 381 x 64 x 64        = 12,484,608
  //   QK^T and AV:  2 x 2 x 381 x 381 x 64       = 37,161,216
  //   fc1 and fc2:  2 x 2 x 381 x 64 x 256       = 24,969,216
  EXPECT_EQ(Exact(VlmBlockFlops(ShippedConfig("tiny"))), 74615040);
}

TEST(ModelFlopsTest, TinyGcrfMatchesHandCount) {
  // tiny: A = 32, H_A = 10 (latent 320), part = 32, context 96, hidden 64.
  //   base_proj 2*32*32 + gc_proj 2*64*32 + flow_proj 2*64*32 = 10,240
  //   router 2*96*64 + 2*64*1                                 = 12,416
  //   residual 2*96*64 + 2*64*320                             = 53,248
  //   value, twice: 2 x (2*416*64 + 2*64*1)                   = 106,752
  EXPECT_EQ(Exact(CountRequestFlops(ShippedConfig("tiny")).gcrf), 182656);
}

TEST(ModelFlopsTest, TotalIsPrefixPlusStepsPlusGcrf) {
  RequestFlops flops;
  flops.prefix = 100;
  flops.flow_step = 7;
  flops.flow_steps = 10;
  flops.gcrf = 3;
  EXPECT_EQ(flops.total(), 173.0);
}

}  // namespace
}  // namespace gcvla
