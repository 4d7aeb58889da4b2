// ModelConfig::ParameterCount (torch-free, used to refuse a config before
// any module is built) against the real module tree's parameters, for the
// shipped configs and variants that move every size it reads.
#include <gtest/gtest.h>

#include <fstream>
#include <sstream>
#include <string>

#include "models/gcvla_policy.h"
#include "models/model_config.h"

namespace gcvla {
namespace {

ModelConfig ShippedConfig(const std::string& name) {
  std::ifstream in(std::string(GCVLA_SOURCE_DIR) + "/models/configs/" + name +
                   ".json");
  std::stringstream text;
  text << in.rdbuf();
  absl::StatusOr<ModelConfig> config = ModelConfig::FromJson(text.str());
  EXPECT_TRUE(config.ok()) << name << ": " << config.status();
  return config.value_or(ModelConfig());
}

uint64_t ModuleParameters(const ModelConfig& config) {
  GcvlaPolicy policy(config);
  uint64_t count = 0;
  for (const auto& item : policy->named_parameters(/*recurse=*/true)) {
    count += static_cast<uint64_t>(item.value().numel());
  }
  return count;
}

TEST(ParameterCountTest, ShippedConfigsMatchTheirModuleTrees) {
  for (const char* name : {"tiny", "small", "base"}) {
    const ModelConfig config = ShippedConfig(name);
    EXPECT_EQ(config.ParameterCount(), ModuleParameters(config)) << name;
  }
}

TEST(ParameterCountTest, EverySizeItReadsMovesItLikeTheModules) {
  const ModelConfig tiny = ShippedConfig("tiny");
  std::vector<ModelConfig> variants(12, tiny);
  variants[0].gc_codebook_dim = 0;  // no codebook
  variants[1].max_text_tokens = 40;
  variants[2].state_dim = 5;
  variants[3].patch_size = 4;
  variants[4].gc_layers = 0;
  variants[5].reader_blocks = {1};
  variants[6].reader_num_queries = 3;
  variants[7].action_horizon = 7;
  variants[8].action_dim = 14;
  variants[8].physical_dims = {0, 1};
  variants[8].dim_names = {"a", "b"};
  variants[9].gcrf_context_part_dim = 16;
  variants[10].gcrf_hidden_dim = 24;
  variants[11].vlm_mlp_dim = 100;
  variants[11].action_mlp_dim = 120;
  for (size_t i = 0; i < variants.size(); ++i) {
    const uint64_t counted = variants[i].ParameterCount();
    EXPECT_NE(counted, tiny.ParameterCount()) << "variant " << i;
    EXPECT_EQ(counted, ModuleParameters(variants[i])) << "variant " << i;
  }
}

}  // namespace
}  // namespace gcvla
