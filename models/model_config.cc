#include "models/model_config.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <initializer_list>
#include <limits>
#include <set>
#include <tuple>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "models/package/json_depth.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

using Json = nlohmann::json;

// absl 20220623 ships no public RETURN_IF_ERROR; the section readers below
// would otherwise be mostly error plumbing.
#define GCVLA_RETURN_IF_ERROR(expr)                     \
  do {                                                  \
    if (absl::Status status_ = (expr); !status_.ok()) { \
      return status_;                                   \
    }                                                   \
  } while (false)

absl::Status Invalid(absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat("config.json: ", what));
}

// The double with the fewest decimal digits that still converts back to f.
// JSON numbers are doubles; writing (double)f would print 0.05f as
// 0.05000000074505806, so the shortest form keeps config.json readable while
// FromJson's (float) cast still recovers f exactly.
double ShortestDouble(float f) {
  char text[32];
  for (int digits = 1; digits <= 9; ++digits) {
    std::snprintf(text, sizeof(text), "%.*g", digits, f);
    const double d = std::strtod(text, nullptr);
    if (static_cast<float>(d) == f) return d;
  }
  return static_cast<double>(f);
}

std::string FloatText(float f) { return Json(ShortestDouble(f)).dump(); }

// One JSON object of config.json and its dotted path, so every message can
// name the field at fault ("vlm.num_heads"). Holds a pointer into the parsed
// document, which outlives it inside FromJson.
class Section {
 public:
  Section(const Json& json, std::string path)
      : json_(&json), path_(std::move(path)) {}

  std::string Path(absl::string_view key) const {
    return path_.empty() ? std::string(key) : absl::StrCat(path_, ".", key);
  }
  // Refuses keys outside `keys`. Done before reading fields so a misspelled
  // key is reported as itself, not as the field it failed to provide.
  absl::Status CheckKeys(std::initializer_list<const char*> keys) const {
    const std::set<std::string> allowed(keys.begin(), keys.end());
    for (const auto& item : json_->items()) {
      if (allowed.count(item.key()) == 0) {
        return Invalid(absl::StrCat("unknown key ", Path(item.key())));
      }
    }
    return absl::OkStatus();
  }
  absl::StatusOr<Section> Child(const char* key,
                                std::initializer_list<const char*> keys) const {
    absl::StatusOr<const Json*> json = Get(key);
    if (!json.ok()) return json.status();
    if (!(*json)->is_object()) {
      return Invalid(
          absl::StrCat(Path(key), " must be an object, got ", (*json)->dump()));
    }
    Section child(**json, Path(key));
    if (absl::Status s = child.CheckKeys(keys); !s.ok()) return s;
    return child;
  }
  absl::StatusOr<const Json*> Get(const char* key) const {
    auto it = json_->find(key);
    if (it == json_->end()) {
      return Invalid(absl::StrCat(Path(key), " is missing"));
    }
    return &*it;
  }
  absl::Status Int(const char* key, int lo, int hi, int* out) const;
  absl::Status Float(const char* key, float* out) const;
  absl::Status String(const char* key, std::string* out) const;
  absl::Status Bool(const char* key, bool* out) const;
  absl::Status IntList(const char* key, std::vector<int>* out) const;
  absl::Status FloatList(const char* key, std::vector<float>* out) const;
  absl::Status StringList(const char* key, std::vector<std::string>* out) const;

 private:
  const Json* json_;
  std::string path_;
};

absl::Status ToInt(const Json& json, const std::string& path, int* out) {
  if (!json.is_number_integer()) {
    return Invalid(
        absl::StrCat(path, " must be an integer, got ", json.dump()));
  }
  // Values beyond int cannot pass any range check; clamp so they read as
  // out of range rather than wrapping.
  constexpr int64_t kMin = std::numeric_limits<int>::min();
  constexpr int64_t kMax = std::numeric_limits<int>::max();
  if (json.is_number_unsigned()) {
    *out = json.get<uint64_t>() > static_cast<uint64_t>(kMax)
               ? static_cast<int>(kMax)
               : static_cast<int>(json.get<uint64_t>());
  } else {
    *out = static_cast<int>(std::clamp(json.get<int64_t>(), kMin, kMax));
  }
  return absl::OkStatus();
}

absl::Status ToFloat(const Json& json, const std::string& path, float* out) {
  // The shortest text of FLT_MAX ("3.4028235e+38") reads as a double just
  // above FLT_MAX that still rounds to it, so finiteness is judged after the
  // conversion to float.
  if (!json.is_number() ||
      !std::isfinite(static_cast<float>(json.get<double>()))) {
    return Invalid(absl::StrCat(path, " must be a finite 32-bit float, got ",
                                json.dump()));
  }
  *out = static_cast<float>(json.get<double>());
  return absl::OkStatus();
}

absl::Status Section::Int(const char* key, int lo, int hi, int* out) const {
  absl::StatusOr<const Json*> json = Get(key);
  if (!json.ok()) return json.status();
  if (absl::Status s = ToInt(**json, Path(key), out); !s.ok()) return s;
  if (*out < lo || *out > hi) {
    return Invalid(absl::StrCat(Path(key), "=", (*json)->dump(),
                                " must be in [", lo, ", ", hi, "]"));
  }
  return absl::OkStatus();
}

absl::Status Section::Float(const char* key, float* out) const {
  absl::StatusOr<const Json*> json = Get(key);
  if (!json.ok()) return json.status();
  return ToFloat(**json, Path(key), out);
}

absl::Status Section::String(const char* key, std::string* out) const {
  absl::StatusOr<const Json*> json = Get(key);
  if (!json.ok()) return json.status();
  if (!(*json)->is_string()) {
    return Invalid(
        absl::StrCat(Path(key), " must be a string, got ", (*json)->dump()));
  }
  *out = (*json)->get<std::string>();
  return absl::OkStatus();
}

absl::Status Section::Bool(const char* key, bool* out) const {
  absl::StatusOr<const Json*> json = Get(key);
  if (!json.ok()) return json.status();
  if (!(*json)->is_boolean()) {
    return Invalid(absl::StrCat(Path(key), " must be true or false, got ",
                                (*json)->dump()));
  }
  *out = (*json)->get<bool>();
  return absl::OkStatus();
}

// Reads an array, converting each element with `convert` under the element's
// path ("reader.blocks[1]").
template <typename T, typename Convert>
absl::Status ReadList(const Section& section, const char* key,
                      std::vector<T>* out, Convert convert) {
  absl::StatusOr<const Json*> json = section.Get(key);
  if (!json.ok()) return json.status();
  if (!(*json)->is_array()) {
    return Invalid(absl::StrCat(section.Path(key), " must be an array, got ",
                                (*json)->dump()));
  }
  out->clear();
  for (size_t i = 0; i < (*json)->size(); ++i) {
    T value;
    const std::string path = absl::StrCat(section.Path(key), "[", i, "]");
    if (absl::Status s = convert((**json)[i], path, &value); !s.ok()) return s;
    out->push_back(std::move(value));
  }
  return absl::OkStatus();
}

absl::Status Section::IntList(const char* key, std::vector<int>* out) const {
  return ReadList(*this, key, out, ToInt);
}

absl::Status Section::FloatList(const char* key,
                                std::vector<float>* out) const {
  return ReadList(*this, key, out, ToFloat);
}

absl::Status Section::StringList(const char* key,
                                 std::vector<std::string>* out) const {
  return ReadList(
      *this, key, out,
      [](const Json& json, const std::string& path, std::string* value) {
        if (!json.is_string()) {
          return Invalid(
              absl::StrCat(path, " must be a string, got ", json.dump()));
        }
        *value = json.get<std::string>();
        return absl::OkStatus();
      });
}

absl::Status CheckDivides(const Section& s, const char* divisor_key,
                          int divisor, const char* dividend_key, int dividend) {
  if (dividend % divisor != 0) {
    return Invalid(absl::StrCat(s.Path(divisor_key), "=", divisor,
                                " must divide ", s.Path(dividend_key), "=",
                                dividend));
  }
  return absl::OkStatus();
}

// Each value in [0, limit) and each greater than the one before.
absl::Status CheckStrictlyIncreasingIndices(const std::string& path,
                                            const std::vector<int>& values,
                                            int limit,
                                            const std::string& limit_name) {
  for (size_t i = 0; i < values.size(); ++i) {
    if (values[i] < 0 || values[i] >= limit) {
      return Invalid(absl::StrCat(path, "[", i, "]=", values[i],
                                  " must be in [0, ", limit, ") (", limit_name,
                                  "=", limit, ")"));
    }
    if (i > 0 && values[i] <= values[i - 1]) {
      return Invalid(absl::StrCat(path, " must be strictly increasing, but [",
                                  i, "]=", values[i], " follows ",
                                  values[i - 1]));
    }
  }
  return absl::OkStatus();
}

absl::Status ReadImage(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s =
      root.Child("image", {"size", "patch_size", "resize_policy"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(s->Int("size", 8, 1024, &c->image_size));
  GCVLA_RETURN_IF_ERROR(s->Int("patch_size", 2, 64, &c->patch_size));
  GCVLA_RETURN_IF_ERROR(
      CheckDivides(*s, "patch_size", c->patch_size, "size", c->image_size));
  std::string policy;
  GCVLA_RETURN_IF_ERROR(s->String("resize_policy", &policy));
  if (policy == "letterbox") {
    c->resize_policy = ResizePolicy::kLetterbox;
  } else if (policy == "stretch") {
    c->resize_policy = ResizePolicy::kStretch;
  } else {
    return Invalid(absl::StrCat(s->Path("resize_policy"), "=",
                                Json(policy).dump(),
                                " must be \"letterbox\" or \"stretch\""));
  }
  return absl::OkStatus();
}

absl::Status ReadVlm(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s = root.Child(
      "vlm",
      {"hidden_dim", "num_heads", "mlp_dim", "backbone_layers", "gc_layers"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(s->Int("hidden_dim", 8, 8192, &c->vlm_hidden_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("num_heads", 1, 128, &c->vlm_num_heads));
  GCVLA_RETURN_IF_ERROR(CheckDivides(*s, "num_heads", c->vlm_num_heads,
                                     "hidden_dim", c->vlm_hidden_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("mlp_dim", 8, 32768, &c->vlm_mlp_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("backbone_layers", 1, 128, &c->backbone_layers));
  return s->Int("gc_layers", 0, 128, &c->gc_layers);
}

absl::Status ReadGc(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s =
      root.Child("gc", {"codebook_size", "codebook_dim"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(
      s->Int("codebook_size", 2, 65536, &c->gc_codebook_size));
  return s->Int("codebook_dim", 0, 4096, &c->gc_codebook_dim);
}

absl::Status ReadActionExpert(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s = root.Child(
      "action_expert", {"hidden_dim", "num_heads", "mlp_dim", "layers"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(s->Int("hidden_dim", 8, 8192, &c->action_hidden_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("num_heads", 1, 128, &c->action_num_heads));
  GCVLA_RETURN_IF_ERROR(CheckDivides(*s, "num_heads", c->action_num_heads,
                                     "hidden_dim", c->action_hidden_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("mlp_dim", 8, 32768, &c->action_mlp_dim));
  return s->Int("layers", 1, 128, &c->action_layers);
}

// Needs action_expert.layers, so it is read after ReadActionExpert.
absl::Status ReadReader(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s = root.Child("reader", {"num_queries", "blocks"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(s->Int("num_queries", 1, 256, &c->reader_num_queries));
  GCVLA_RETURN_IF_ERROR(s->IntList("blocks", &c->reader_blocks));
  return CheckStrictlyIncreasingIndices(s->Path("blocks"), c->reader_blocks,
                                        c->action_layers,
                                        "action_expert.layers");
}

absl::Status CheckDimNames(const Section& s, const ModelConfig& c) {
  if (c.dim_names.size() != c.physical_dims.size()) {
    return Invalid(absl::StrCat(
        s.Path("dim_names"), " has ", c.dim_names.size(), " names but ",
        s.Path("physical_dims"), " has ", c.physical_dims.size(), " entries"));
  }
  for (size_t i = 0; i < c.dim_names.size(); ++i) {
    if (c.dim_names[i].empty()) {
      return Invalid(absl::StrCat(s.Path("dim_names"), "[", i, "] is empty"));
    }
    for (size_t j = 0; j < i; ++j) {
      if (c.dim_names[j] == c.dim_names[i]) {
        return Invalid(absl::StrCat(
            s.Path("dim_names"), "[", i, "]=", Json(c.dim_names[i]).dump(),
            " repeats ", s.Path("dim_names"), "[", j, "]"));
      }
    }
  }
  return absl::OkStatus();
}

absl::Status ReadAction(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s =
      root.Child("action", {"horizon", "dim", "physical_dims", "dim_names"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(s->Int("horizon", 1, 256, &c->action_horizon));
  GCVLA_RETURN_IF_ERROR(s->Int("dim", 1, 256, &c->action_dim));
  GCVLA_RETURN_IF_ERROR(s->IntList("physical_dims", &c->physical_dims));
  if (c->physical_dims.empty()) {
    return Invalid(
        absl::StrCat(s->Path("physical_dims"), " must not be empty"));
  }
  GCVLA_RETURN_IF_ERROR(
      CheckStrictlyIncreasingIndices(s->Path("physical_dims"), c->physical_dims,
                                     c->action_dim, s->Path("dim")));
  GCVLA_RETURN_IF_ERROR(s->StringList("dim_names", &c->dim_names));
  return CheckDimNames(*s, *c);
}

absl::Status CheckFloatIn(const Section& s, const char* key, float value,
                          float lo, bool lo_open, float hi) {
  if ((lo_open ? value <= lo : value < lo) || value > hi) {
    return Invalid(absl::StrCat(s.Path(key), "=", FloatText(value),
                                " must be in ", lo_open ? "(" : "[",
                                FloatText(lo), ", ", FloatText(hi), "]"));
  }
  return absl::OkStatus();
}

absl::Status ReadGcrf(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s = root.Child(
      "gcrf", {"context_part_dim", "hidden_dim", "residual_scale_epsilon",
               "selection_margin", "router_threshold", "trained"});
  if (!s.ok()) return s.status();
  if (auto trained = s->Get("trained"); trained.ok()) {
    if (!(*trained)->is_boolean()) {
      return Invalid(absl::StrCat(s->Path("trained"),
                                  " must be true or false, got ",
                                  (*trained)->dump()));
    }
    c->gcrf_trained = (*trained)->get<bool>();
  }
  GCVLA_RETURN_IF_ERROR(
      s->Int("context_part_dim", 1, 4096, &c->gcrf_context_part_dim));
  GCVLA_RETURN_IF_ERROR(s->Int("hidden_dim", 8, 8192, &c->gcrf_hidden_dim));
  GCVLA_RETURN_IF_ERROR(
      s->Float("residual_scale_epsilon", &c->residual_scale_epsilon));
  GCVLA_RETURN_IF_ERROR(CheckFloatIn(*s, "residual_scale_epsilon",
                                     c->residual_scale_epsilon, 0.f,
                                     /*lo_open=*/true, 10.f));
  GCVLA_RETURN_IF_ERROR(s->Float("selection_margin", &c->selection_margin));
  GCVLA_RETURN_IF_ERROR(CheckFloatIn(*s, "selection_margin",
                                     c->selection_margin, -100.f,
                                     /*lo_open=*/false, 100.f));
  GCVLA_RETURN_IF_ERROR(s->Float("router_threshold", &c->router_threshold));
  return CheckFloatIn(*s, "router_threshold", c->router_threshold, 0.f,
                      /*lo_open=*/false, 1.f);
}

// Optional (RtcConfig): absent, c->rtc stays empty. Needs action.horizon.
absl::Status ReadRtc(const Section& root, ModelConfig* c) {
  if (!root.Get("rtc").ok()) return absl::OkStatus();
  absl::StatusOr<Section> s = root.Child(
      "rtc",
      {"max_guidance_weight", "prefix_trained", "prefix_max_delay_steps"});
  if (!s.ok()) return s.status();
  RtcConfig rtc;
  GCVLA_RETURN_IF_ERROR(
      s->Float("max_guidance_weight", &rtc.max_guidance_weight));
  GCVLA_RETURN_IF_ERROR(CheckFloatIn(*s, "max_guidance_weight",
                                     rtc.max_guidance_weight, 0.f,
                                     /*lo_open=*/true, 1000.f));
  GCVLA_RETURN_IF_ERROR(s->Bool("prefix_trained", &rtc.prefix_trained));
  GCVLA_RETURN_IF_ERROR(s->Int("prefix_max_delay_steps", 0, c->action_horizon,
                               &rtc.prefix_max_delay_steps));
  if (rtc.prefix_trained != (rtc.prefix_max_delay_steps > 0)) {
    return Invalid(absl::StrCat(
        s->Path("prefix_max_delay_steps"), "=", rtc.prefix_max_delay_steps,
        rtc.prefix_trained ? " must be >= 1 when " : " must be 0 when ",
        s->Path("prefix_trained"), "=", rtc.prefix_trained ? "true" : "false"));
  }
  c->rtc = rtc;
  return absl::OkStatus();
}

// One normalization array: `size` finite values, all > 0 for a std.
absl::Status ReadStats(const Section& s, const char* key, int size,
                       const char* size_name, bool is_std,
                       std::vector<float>* out) {
  GCVLA_RETURN_IF_ERROR(s.FloatList(key, out));
  if (out->size() != static_cast<size_t>(size)) {
    return Invalid(absl::StrCat(s.Path(key), " has ", out->size(),
                                " values, expected ", size_name, "=", size));
  }
  for (size_t i = 0; is_std && i < out->size(); ++i) {
    if (!((*out)[i] > 0.f)) {
      return Invalid(absl::StrCat(s.Path(key), "[", i,
                                  "]=", FloatText((*out)[i]), " must be > 0"));
    }
  }
  return absl::OkStatus();
}

// Needs state_dim and action.dim, so it is read after them.
absl::Status ReadNormalization(const Section& root, ModelConfig* c) {
  absl::StatusOr<Section> s =
      root.Child("normalization",
                 {"state_mean", "state_std", "action_mean", "action_std"});
  if (!s.ok()) return s.status();
  GCVLA_RETURN_IF_ERROR(ReadStats(*s, "state_mean", c->state_dim, "state_dim",
                                  false, &c->state_mean));
  GCVLA_RETURN_IF_ERROR(ReadStats(*s, "state_std", c->state_dim, "state_dim",
                                  true, &c->state_std));
  GCVLA_RETURN_IF_ERROR(ReadStats(*s, "action_mean", c->action_dim,
                                  "action.dim", false, &c->action_mean));
  return ReadStats(*s, "action_std", c->action_dim, "action.dim", true,
                   &c->action_std);
}

// One table per convention enum: its JSON name for each implemented value.
template <typename E>
struct ConventionName {
  const char* json;
  E value;
};
constexpr ConventionName<FlowTimeConvention> kFlowTimeNames[] = {
    {"noise_at_0_data_at_1", FlowTimeConvention::kNoiseAt0DataAt1}};
constexpr ConventionName<BaseVelocityConvention> kBaseVelocityNames[] = {
    {"mean_masked_k0_velocity", BaseVelocityConvention::kMeanMaskedK0Velocity}};
constexpr ConventionName<FlowHistoryConvention> kFlowHistoryNames[] = {
    {"projected_mean_masked_x_N_and_mean_b_d",
     FlowHistoryConvention::kProjectedMeanMaskedXNAndMeanBD}};

template <typename E, size_t N>
const char* ConventionJson(const ConventionName<E> (&names)[N], E value) {
  for (const ConventionName<E>& name : names) {
    if (name.value == value) return name.json;
  }
  return "";  // unreachable: every enum value has a row
}

Json ConventionsJson(const ModelConventions& c) {
  return {{"flow_time", ConventionJson(kFlowTimeNames, c.flow_time)},
          {"v_base_bar", ConventionJson(kBaseVelocityNames, c.v_base_bar)},
          {"h_flow", ConventionJson(kFlowHistoryNames, c.h_flow)}};
}

template <typename E, size_t N>
absl::Status ReadConvention(const Section& s, const char* key,
                            const ConventionName<E> (&names)[N], E* out) {
  std::string text;
  GCVLA_RETURN_IF_ERROR(s.String(key, &text));
  std::string implemented;
  for (const ConventionName<E>& name : names) {
    if (text == name.json) {
      *out = name.value;
      return absl::OkStatus();
    }
    absl::StrAppend(&implemented, implemented.empty() ? "" : " or ",
                    Json(name.json).dump());
  }
  return Invalid(absl::StrCat(s.Path(key), "=", Json(text).dump(),
                              " is not implemented; this server implements ",
                              implemented));
}

// The section is required. A package without it was written before
// packages stated their conventions, and nothing in it says which time
// direction or h_flow its weights were trained with: the exporter took any
// state dict. Assuming ours is exactly the silent misbehaviour this section
// exists to prevent, so the message says what to add instead; re-exporting
// with gcvla_ref.export_package --safetensors carries the weights over.
absl::Status ReadConventions(const Section& root, ModelConfig* c) {
  if (!root.Get("conventions").ok()) {
    return Invalid(absl::StrCat(
        "conventions is missing: a package must state the conventions it "
        "was trained under; this server implements \"conventions\": ",
        ConventionsJson(ModelConventions()).dump()));
  }
  absl::StatusOr<Section> s =
      root.Child("conventions", {"flow_time", "v_base_bar", "h_flow"});
  if (!s.ok()) return s.status();
  ModelConventions& out = c->conventions;
  GCVLA_RETURN_IF_ERROR(
      ReadConvention(*s, "flow_time", kFlowTimeNames, &out.flow_time));
  GCVLA_RETURN_IF_ERROR(
      ReadConvention(*s, "v_base_bar", kBaseVelocityNames, &out.v_base_bar));
  return ReadConvention(*s, "h_flow", kFlowHistoryNames, &out.h_flow);
}

constexpr std::initializer_list<const char*> kTopLevelKeys = {
    "name",   "format_version", "conventions", "image",
    "text",   "state_dim",      "vlm",         "gc",
    "reader", "action_expert",  "action",      "flow",
    "gcrf",   "normalization",  "rtc"};

absl::Status ReadAll(const Json& json, ModelConfig* c) {
  if (!json.is_object()) return Invalid("must be a JSON object");
  const Section root(json, "");
  // Checked before the keys: a newer format may legitimately add keys, and
  // "unsupported version" is then the message that helps.
  GCVLA_RETURN_IF_ERROR(
      root.Int("format_version", std::numeric_limits<int>::min(),
               std::numeric_limits<int>::max(), &c->format_version));
  if (c->format_version != 1) {
    return Invalid(absl::StrCat("format_version=", c->format_version,
                                " is not supported (expected 1)"));
  }
  GCVLA_RETURN_IF_ERROR(root.CheckKeys(kTopLevelKeys));
  GCVLA_RETURN_IF_ERROR(root.String("name", &c->name));
  if (c->name.empty()) return Invalid("name must not be empty");
  // Before the sizes: weights trained under another convention are wrong
  // whatever their shapes, and that is the message that helps.
  GCVLA_RETURN_IF_ERROR(ReadConventions(root, c));
  GCVLA_RETURN_IF_ERROR(ReadImage(root, c));
  absl::StatusOr<Section> text = root.Child("text", {"max_tokens"});
  if (!text.ok()) return text.status();
  GCVLA_RETURN_IF_ERROR(text->Int("max_tokens", 4, 4096, &c->max_text_tokens));
  GCVLA_RETURN_IF_ERROR(root.Int("state_dim", 1, 256, &c->state_dim));
  GCVLA_RETURN_IF_ERROR(ReadVlm(root, c));
  GCVLA_RETURN_IF_ERROR(ReadGc(root, c));
  GCVLA_RETURN_IF_ERROR(ReadActionExpert(root, c));
  GCVLA_RETURN_IF_ERROR(ReadReader(root, c));
  GCVLA_RETURN_IF_ERROR(ReadAction(root, c));
  absl::StatusOr<Section> flow = root.Child("flow", {"num_steps"});
  if (!flow.ok()) return flow.status();
  GCVLA_RETURN_IF_ERROR(flow->Int("num_steps", 1, 1000, &c->flow_steps));
  GCVLA_RETURN_IF_ERROR(ReadGcrf(root, c));
  GCVLA_RETURN_IF_ERROR(ReadNormalization(root, c));
  return ReadRtc(root, c);
}

Json FloatsJson(const std::vector<float>& values) {
  Json out = Json::array();
  for (float v : values) out.push_back(ShortestDouble(v));
  return out;
}

}  // namespace

absl::StatusOr<ModelConfig> ModelConfig::FromJson(
    const std::string& json_text) {
  if (absl::Status s =
          CheckJsonDepth(json_text, kMaxPackageJsonDepth, "config.json");
      !s.ok()) {
    return s;
  }
  const Json json = Json::parse(json_text, nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) return Invalid("not valid JSON");
  ModelConfig config;
  // Every access is type-checked first; the catch is the boundary guard the
  // style rules ask for should a nlohmann call still throw.
  try {
    if (absl::Status s = ReadAll(json, &config); !s.ok()) return s;
  } catch (const Json::exception& e) {
    return Invalid(e.what());
  }
  return config;
}

namespace {

// The parameter counts of the building blocks (models/nn/, torch's own).
uint64_t LinearParams(uint64_t in, uint64_t out) { return in * out + out; }
uint64_t LayerNormParams(uint64_t dim) { return 2 * dim; }
uint64_t AttentionParams(uint64_t query_dim, uint64_t context_dim) {
  return 2 * LinearParams(query_dim, query_dim) +
         2 * LinearParams(context_dim, query_dim);
}
uint64_t MlpParams(uint64_t dim, uint64_t hidden, uint64_t out) {
  return LinearParams(dim, hidden) + LinearParams(hidden, out);
}
uint64_t BlockParams(uint64_t dim, uint64_t mlp_dim) {
  return 2 * LayerNormParams(dim) + AttentionParams(dim, dim) +
         MlpParams(dim, mlp_dim, dim);
}

// models/vlm.cc
uint64_t VlmParams(const ModelConfig& c) {
  const uint64_t d = c.vlm_hidden_dim;
  const uint64_t p = c.patch_size;
  return kTextVocab * d + uint64_t(c.max_text_tokens) * d +
         LinearParams(c.state_dim, d) + (3 * p * p * d + d) +
         uint64_t(c.num_patches_per_view()) * d + kNumViews * d + kGcSlots * d +
         uint64_t(c.backbone_layers + c.gc_layers) *
             BlockParams(d, c.vlm_mlp_dim) +
         LayerNormParams(d);
}

// models/gc_head.cc and models/geometry_reader.cc
uint64_t GcHeadAndReaderParams(const ModelConfig& c) {
  const uint64_t d = c.vlm_hidden_dim;
  const uint64_t da = c.action_hidden_dim;
  return LinearParams(d, c.gc_codebook_size) +
         uint64_t(c.gc_codebook_size) * uint64_t(c.gc_codebook_dim) +
         uint64_t(c.reader_num_queries) * d + AttentionParams(d, d) +
         c.reader_blocks.size() *
             (LayerNormParams(da) + AttentionParams(da, d));
}

// models/action_expert.cc
uint64_t ActionExpertParams(const ModelConfig& c) {
  const uint64_t da = c.action_hidden_dim;
  const uint64_t block = 3 * LayerNormParams(da) + AttentionParams(da, da) +
                         AttentionParams(da, c.vlm_hidden_dim) +
                         MlpParams(da, c.action_mlp_dim, da);
  return LinearParams(c.action_dim, da) + uint64_t(c.action_horizon) * da +
         MlpParams(da, da, da) + LinearParams(c.state_dim, da) +
         uint64_t(c.action_layers) * block + LayerNormParams(da) +
         LinearParams(da, c.action_dim);
}

// models/gcrf.cc
uint64_t GcrfParams(const ModelConfig& c) {
  const uint64_t part = c.gcrf_context_part_dim;
  const uint64_t context = c.gcrf_context_dim();
  const uint64_t hidden = c.gcrf_hidden_dim;
  const uint64_t latent = uint64_t(c.action_horizon) * c.action_dim;
  return LinearParams(c.action_dim, part) +
         LinearParams(c.vlm_hidden_dim, part) +
         LinearParams(2 * uint64_t(c.action_dim), part) +
         MlpParams(context, hidden, 1) + MlpParams(context, hidden, latent) +
         MlpParams(context + latent, hidden, 1);
}

}  // namespace

uint64_t ModelConfig::ParameterCount() const {
  return VlmParams(*this) + GcHeadAndReaderParams(*this) +
         ActionExpertParams(*this) + GcrfParams(*this);
}

std::string ModelConfig::ToJson() const {
  Json json = {
      {"name", name},
      {"format_version", format_version},
      {"conventions", ConventionsJson(conventions)},
      {"image",
       {{"size", image_size},
        {"patch_size", patch_size},
        {"resize_policy",
         resize_policy == ResizePolicy::kLetterbox ? "letterbox" : "stretch"}}},
      {"text", {{"max_tokens", max_text_tokens}}},
      {"state_dim", state_dim},
      {"vlm",
       {{"hidden_dim", vlm_hidden_dim},
        {"num_heads", vlm_num_heads},
        {"mlp_dim", vlm_mlp_dim},
        {"backbone_layers", backbone_layers},
        {"gc_layers", gc_layers}}},
      {"gc",
       {{"codebook_size", gc_codebook_size},
        {"codebook_dim", gc_codebook_dim}}},
      {"reader",
       {{"num_queries", reader_num_queries}, {"blocks", reader_blocks}}},
      {"action_expert",
       {{"hidden_dim", action_hidden_dim},
        {"num_heads", action_num_heads},
        {"mlp_dim", action_mlp_dim},
        {"layers", action_layers}}},
      {"action",
       {{"horizon", action_horizon},
        {"dim", action_dim},
        {"physical_dims", physical_dims},
        {"dim_names", dim_names}}},
      {"flow", {{"num_steps", flow_steps}}},
      {"gcrf",
       {{"context_part_dim", gcrf_context_part_dim},
        {"hidden_dim", gcrf_hidden_dim},
        {"residual_scale_epsilon", ShortestDouble(residual_scale_epsilon)},
        {"selection_margin", ShortestDouble(selection_margin)},
        {"router_threshold", ShortestDouble(router_threshold)}}},
      {"normalization",
       {{"state_mean", FloatsJson(state_mean)},
        {"state_std", FloatsJson(state_std)},
        {"action_mean", FloatsJson(action_mean)},
        {"action_std", FloatsJson(action_std)}}}};
  if (rtc.has_value()) {
    json["rtc"] = {
        {"max_guidance_weight", ShortestDouble(rtc->max_guidance_weight)},
        {"prefix_trained", rtc->prefix_trained},
        {"prefix_max_delay_steps", rtc->prefix_max_delay_steps}};
  }
  // Written only when false: the configs of trained packages (and every
  // package made before the field) read back byte for byte.
  if (!gcrf_trained) json["gcrf"]["trained"] = false;
  return json.dump(2) + "\n";
}

bool operator==(const RtcConfig& a, const RtcConfig& b) {
  return std::tie(a.max_guidance_weight, a.prefix_trained,
                  a.prefix_max_delay_steps) ==
         std::tie(b.max_guidance_weight, b.prefix_trained,
                  b.prefix_max_delay_steps);
}

namespace {
auto Tie(const ModelConfig& c) {
  return std::tie(
      c.name, c.format_version, c.image_size, c.patch_size, c.resize_policy,
      c.max_text_tokens, c.state_dim, c.vlm_hidden_dim, c.vlm_num_heads,
      c.vlm_mlp_dim, c.backbone_layers, c.gc_layers, c.gc_codebook_size,
      c.gc_codebook_dim, c.reader_num_queries, c.reader_blocks,
      c.action_hidden_dim, c.action_num_heads, c.action_mlp_dim,
      c.action_layers, c.action_horizon, c.action_dim, c.physical_dims,
      c.dim_names, c.flow_steps, c.conventions.flow_time,
      c.conventions.v_base_bar, c.conventions.h_flow, c.gcrf_context_part_dim,
      c.gcrf_hidden_dim, c.residual_scale_epsilon, c.selection_margin,
      c.router_threshold, c.gcrf_trained, c.state_mean, c.state_std,
      c.action_mean, c.action_std, c.rtc);
}
}  // namespace

bool operator==(const ModelConfig& a, const ModelConfig& b) {
  return Tie(a) == Tie(b);
}

#undef GCVLA_RETURN_IF_ERROR

}  // namespace gcvla
