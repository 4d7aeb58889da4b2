#include "server/openpi/openpi_mapping.h"

#include <cmath>
#include <nlohmann/json.hpp>
#include <set>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "server/read_file.h"

namespace gcvla::openpi {
namespace {

using Json = nlohmann::json;

// Parses one mapping file; every error is "<file>: <field>: ...".
class Parser {
 public:
  explicit Parser(const std::string& file) : file_(file) {}

  absl::Status Error(absl::string_view field, absl::string_view what) const {
    return absl::InvalidArgumentError(
        absl::StrCat(file_, ": ", field, ": ", what));
  }

  absl::Status OnlyKeys(const Json& object, absl::string_view field,
                        std::initializer_list<const char*> known) const {
    if (!object.is_object()) return Error(field, "must be an object");
    for (const auto& item : object.items()) {
      bool ok = false;
      for (const char* k : known) ok = ok || item.key() == k;
      if (!ok) {
        return Error(absl::StrCat(field, ".", item.key()), "unknown field");
      }
    }
    return absl::OkStatus();
  }

  absl::StatusOr<KeyPath> Key(const Json& object,
                              const std::string& field) const {
    const std::string f = field + ".key";
    if (!object.contains("key")) return Error(f, "is required");
    const Json& key = object["key"];
    KeyPath path;
    if (key.is_string()) {
      path.push_back(key.get<std::string>());
    } else if (key.is_array() && !key.empty() && key.size() <= 8) {
      for (const Json& part : key) {
        if (!part.is_string()) return Error(f, "list items must be strings");
        path.push_back(part.get<std::string>());
      }
    } else {
      return Error(f, "must be a string or a list of 1..8 strings");
    }
    for (const std::string& part : path) {
      if (part.empty() || part.size() > 256) {
        return Error(f, "each name must be 1..256 bytes");
      }
    }
    return path;
  }

  absl::StatusOr<ImageMapping> Image(const Json& j,
                                     const std::string& field) const {
    if (absl::Status s =
            OnlyKeys(j, field, {"key", "slot", "layout", "optional"});
        !s.ok()) {
      return s;
    }
    ImageMapping image;
    absl::StatusOr<KeyPath> key = Key(j, field);
    if (!key.ok()) return key.status();
    image.key = *std::move(key);
    const Json slot = j.value("slot", Json());
    if (slot == "head") {
      image.slot = v1::CAMERA_SLOT_HEAD;
    } else if (slot == "wrist_left") {
      image.slot = v1::CAMERA_SLOT_WRIST_LEFT;
    } else if (slot == "wrist_right") {
      image.slot = v1::CAMERA_SLOT_WRIST_RIGHT;
    } else {
      return Error(field + ".slot",
                   absl::StrCat("must be head, wrist_left or wrist_right, got ",
                                slot.dump()));
    }
    const Json layout = j.value("layout", Json("hwc"));
    if (layout != "hwc" && layout != "chw") {
      return Error(field + ".layout",
                   absl::StrCat("must be hwc or chw, got ", layout.dump()));
    }
    image.chw = layout == "chw";
    const Json optional = j.value("optional", Json(false));
    if (!optional.is_boolean()) return Error(field + ".optional", "not a bool");
    image.optional = optional.get<bool>();
    return image;
  }

  absl::StatusOr<PromptMapping> Prompt(const Json& j) const {
    if (absl::Status s = OnlyKeys(j, "prompt", {"key", "default"}); !s.ok()) {
      return s;
    }
    PromptMapping prompt;
    absl::StatusOr<KeyPath> key = Key(j, "prompt");
    if (!key.ok()) return key.status();
    prompt.key = *std::move(key);
    if (j.contains("default")) {
      if (!j["default"].is_string()) {
        return Error("prompt.default", "must be a string");
      }
      prompt.default_value = j["default"].get<std::string>();
    }
    return prompt;
  }

  absl::StatusOr<StateMapping> State(const Json& j) const {
    if (absl::Status s = OnlyKeys(j, "state", {"key", "index", "pad_value"});
        !s.ok()) {
      return s;
    }
    StateMapping state;
    absl::StatusOr<KeyPath> key = Key(j, "state");
    if (!key.ok()) return key.status();
    state.key = *std::move(key);
    if (j.contains("index")) {
      absl::StatusOr<std::vector<int>> index = Ints(j["index"], "state.index");
      if (!index.ok()) return index.status();
      state.index = *std::move(index);
    }
    if (j.contains("pad_value")) {
      const Json& pad = j["pad_value"];
      if (!pad.is_number() || !std::isfinite(pad.get<double>())) {
        return Error("state.pad_value", "must be a finite number");
      }
      state.pad_value = pad.get<float>();
    }
    return state;
  }

  absl::StatusOr<std::vector<int>> Ints(const Json& j,
                                        const std::string& field) const {
    if (!j.is_array() || j.size() > 4096) {
      return Error(field, "must be a list of at most 4096 ints");
    }
    std::vector<int> out;
    for (size_t i = 0; i < j.size(); ++i) {
      if (!j[i].is_number_integer() || j[i].get<int64_t>() < 0 ||
          j[i].get<int64_t>() > 1 << 20) {
        return Error(
            absl::StrCat(field, "[", i, "]"),
            absl::StrCat("must be an int in 0..2^20, got ", j[i].dump()));
      }
      out.push_back(j[i].get<int>());
    }
    return out;
  }

 private:
  const std::string& file_;
};

absl::Status ParseImages(const Parser& p, const Json& images,
                         std::vector<ImageMapping>* out) {
  if (!images.is_array() || images.empty() || images.size() > 3) {
    return p.Error("images", "must be a list of 1..3 images");
  }
  std::set<int> slots;
  for (size_t i = 0; i < images.size(); ++i) {
    const std::string field = absl::StrCat("images[", i, "]");
    absl::StatusOr<ImageMapping> image = p.Image(images[i], field);
    if (!image.ok()) return image.status();
    if (!slots.insert(image->slot).second) {
      return p.Error(field + ".slot", "names a slot an earlier image has");
    }
    out->push_back(*std::move(image));
  }
  return absl::OkStatus();
}

}  // namespace

std::string KeyName(const KeyPath& key) { return absl::StrJoin(key, "/"); }

absl::StatusOr<OpenpiMapping> OpenpiMapping::Load(const std::string& path) {
  absl::StatusOr<std::string> text = ReadFileToString(path);
  if (!text.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": ", text.status().message()));
  }
  return Parse(*text, path);
}

absl::StatusOr<OpenpiMapping> OpenpiMapping::Parse(absl::string_view json,
                                                   const std::string& file) {
  const Parser p(file);
  const Json j = Json::parse(json.begin(), json.end(), nullptr,
                             /*allow_exceptions=*/false);
  if (j.is_discarded()) return p.Error("(file)", "not valid JSON");
  if (absl::Status s = p.OnlyKeys(
          j, "(top level)", {"name", "prompt", "images", "state", "actions"});
      !s.ok()) {
    return s;
  }
  OpenpiMapping m;
  m.file_ = file;
  const Json name = j.value("name", Json());
  if (!name.is_string() || name.get<std::string>().empty() ||
      name.get<std::string>().size() > 64) {
    return p.Error("name", "must be a string of 1..64 bytes");
  }
  m.name_ = name.get<std::string>();
  if (!j.contains("images")) return p.Error("images", "is required");
  if (absl::Status s = ParseImages(p, j["images"], &m.images_); !s.ok()) {
    return s;
  }
  if (!j.contains("prompt")) return p.Error("prompt", "is required");
  absl::StatusOr<PromptMapping> prompt = p.Prompt(j["prompt"]);
  if (!prompt.ok()) return prompt.status();
  m.prompt_ = *std::move(prompt);
  if (!j.contains("state")) return p.Error("state", "is required");
  absl::StatusOr<StateMapping> state = p.State(j["state"]);
  if (!state.ok()) return state.status();
  m.state_ = *std::move(state);
  if (j.contains("actions")) {
    if (absl::Status s = p.OnlyKeys(j["actions"], "actions", {"dims"});
        !s.ok()) {
      return s;
    }
    if (j["actions"].contains("dims")) {
      absl::StatusOr<std::vector<int>> dims =
          p.Ints(j["actions"]["dims"], "actions.dims");
      if (!dims.ok()) return dims.status();
      if (dims->empty()) return p.Error("actions.dims", "must not be empty");
      m.action_dims_.emplace(dims->begin(), dims->end());
    }
  }
  return m;
}

absl::Status OpenpiMapping::Check(const v1::ModelInfo& info) const {
  auto error = [&](absl::string_view field, absl::string_view what) {
    return absl::FailedPreconditionError(absl::StrCat(
        file_, ": ", field, ": ", what, " (model ", info.model_name(),
        " version ", info.model_version(), ")"));
  };
  if (state_.index.has_value() &&
      state_.index->size() > size_t(info.state_dim())) {
    return error("state.index",
                 absl::StrCat(state_.index->size(),
                              " entries, more than the model's state_dim ",
                              info.state_dim()));
  }
  if (state_.index.has_value() && !state_.pad_value.has_value() &&
      state_.index->size() < size_t(info.state_dim())) {
    return error("state.pad_value",
                 absl::StrCat("needed: state.index has ", state_.index->size(),
                              " entries, fewer than the model's state_dim ",
                              info.state_dim()));
  }
  if (action_dims_.has_value()) {
    for (size_t i = 0; i < action_dims_->size(); ++i) {
      if ((*action_dims_)[i] >= info.action_dim()) {
        return error(absl::StrCat("actions.dims[", i, "]"),
                     absl::StrCat((*action_dims_)[i],
                                  " is outside the transport row of ",
                                  info.action_dim(), " dims"));
      }
    }
  }
  for (size_t i = 0; i < images_.size(); ++i) {
    bool served = false;
    for (int slot : info.camera_slots()) served |= slot == images_[i].slot;
    if (!served) {
      return error(absl::StrCat("images[", i, "].slot"),
                   "the model has no such camera slot");
    }
  }
  return absl::OkStatus();
}

std::vector<uint32_t> OpenpiMapping::ActionDims(
    const v1::ModelInfo& info) const {
  if (action_dims_.has_value()) return *action_dims_;
  return {info.physical_dims().begin(), info.physical_dims().end()};
}

}  // namespace gcvla::openpi
