// OpenpiMapping: which openpi observation keys feed which camera slot, the
// state (an optional index map and padding) and the prompt, and which
// transport-row dims the answer returns, read from a JSON file
// (deploy/openpi/*.json; docs in that folder's files). Parse() checks the
// file's own shape, Check() its fit to a served model's ModelInfo; every
// error names the file and the field. Immutable; safe from any thread.
#ifndef GCVLA_SERVER_OPENPI_OPENPI_MAPPING_H_
#define GCVLA_SERVER_OPENPI_OPENPI_MAPPING_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "gcvla/v1/policy.pb.h"

namespace gcvla::openpi {

// A top-level key ("observation/image": "/" is part of the name) or a path
// into nested maps (["images", "cam_high"]).
using KeyPath = std::vector<std::string>;
// The path joined with "/", for error messages.
std::string KeyName(const KeyPath& key);

struct ImageMapping {
  KeyPath key;
  v1::CameraSlot slot = v1::CAMERA_SLOT_HEAD;
  bool chw = false;       // "layout": "chw" (3 x H x W); else H x W x 3
  bool optional = false;  // missing: the slot is masked
};

struct PromptMapping {
  KeyPath key;
  std::optional<std::string> default_value;  // unset: the key is required
};

struct StateMapping {
  KeyPath key;
  std::optional<std::vector<int>> index;  // model state i = input[index[i]]
  std::optional<float> pad_value;
};

class OpenpiMapping {
 public:
  // Reads and parses `path`; errors start with the path.
  static absl::StatusOr<OpenpiMapping> Load(const std::string& path);
  // `file` names the source in errors ("<file>: <field>: ...").
  static absl::StatusOr<OpenpiMapping> Parse(absl::string_view json,
                                             const std::string& file);

  // FAILED_PRECONDITION "<file>: <field>: ..." when the mapping does not fit
  // `info`: an index longer than state_dim, an action dim outside the
  // transport row, a slot the model lacks.
  absl::Status Check(const v1::ModelInfo& info) const;
  // The transport-row dims returned, in order: actions.dims, else the
  // model's physical dims.
  std::vector<uint32_t> ActionDims(const v1::ModelInfo& info) const;

  const std::string& name() const { return name_; }
  const std::string& file() const { return file_; }
  const std::vector<ImageMapping>& images() const { return images_; }
  const PromptMapping& prompt() const { return prompt_; }
  const StateMapping& state() const { return state_; }

 private:
  std::string name_;
  std::string file_;
  std::vector<ImageMapping> images_;
  PromptMapping prompt_;
  StateMapping state_;
  std::optional<std::vector<uint32_t>> action_dims_;
};

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_OPENPI_MAPPING_H_
