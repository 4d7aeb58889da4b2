#include "models/default_model.h"

#include <cstdlib>
#include <filesystem>
#include <string>

#include "absl/strings/str_cat.h"
#include "models/embedded_tiny_config.h"
#include "models/init_package.h"

namespace gcvla {

absl::StatusOr<std::unique_ptr<TorchPolicyModel>> LoadDefaultModel(
    const TorchPolicyModel::Options& options) {
  absl::StatusOr<ModelConfig> config =
      ModelConfig::FromJson(kEmbeddedTinyConfigJson);
  if (!config.ok()) return config.status();
  std::string dir_template =
      (std::filesystem::temp_directory_path() / "gcvla-default-XXXXXX")
          .string();
  if (::mkdtemp(dir_template.data()) == nullptr) {
    return absl::InternalError(
        absl::StrCat("cannot create a temporary directory ", dir_template));
  }
  const std::string package_dir = dir_template + "/tiny";
  absl::Status written = InitPackage(*config, /*seed=*/0, package_dir);
  absl::StatusOr<std::unique_ptr<TorchPolicyModel>> model =
      written.ok() ? TorchPolicyModel::Load(package_dir, options)
                   : absl::StatusOr<std::unique_ptr<TorchPolicyModel>>(written);
  std::error_code ignored;
  std::filesystem::remove_all(dir_template, ignored);
  return model;
}

}  // namespace gcvla
