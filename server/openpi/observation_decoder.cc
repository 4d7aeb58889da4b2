#include "server/openpi/observation_decoder.h"

#include <cmath>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "server/openpi/ndarray.h"

namespace gcvla::openpi {
namespace {

absl::Status Bad(absl::string_view key, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(key, ": ", what));
}

const char* SlotName(v1::CameraSlot slot) {
  switch (slot) {
    case v1::CAMERA_SLOT_WRIST_LEFT:
      return "wrist_left";
    case v1::CAMERA_SLOT_WRIST_RIGHT:
      return "wrist_right";
    default:
      return "head";
  }
}

// H x W x 3 (or 3 x H x W) uint8 -> an RGB8 CameraImage, HWC row-major.
absl::Status ToCameraImage(const NdArrayView& a, const ImageMapping& m,
                           const std::string& key, v1::CameraImage* out) {
  if (a.shape.size() != 3 || a.shape[m.chw ? 0 : 2] != 3) {
    return Bad(
        key, absl::StrCat("expected shape ", m.chw ? "[3, H, W]" : "[H, W, 3]",
                          " (layout ", m.chw ? "chw" : "hwc", "), got ",
                          a.shape.size(), " dims"));
  }
  const int64_t h = a.shape[m.chw ? 1 : 0];
  const int64_t w = a.shape[m.chw ? 2 : 1];
  if (h < 1 || w < 1 || h > 65535 || w > 65535) {
    return Bad(key, absl::StrCat("height and width must be 1..65535, got ", h,
                                 " x ", w));
  }
  out->set_slot(m.slot);
  out->set_encoding(v1::IMAGE_ENCODING_RGB8);
  out->set_width(static_cast<uint32_t>(w));
  out->set_height(static_cast<uint32_t>(h));
  if (!m.chw) {
    out->set_data(a.data.data(), a.data.size());
    return absl::OkStatus();
  }
  std::string* hwc = out->mutable_data();
  hwc->resize(a.data.size());
  const char* chw = a.data.data();
  const int64_t plane = h * w;
  for (int64_t p = 0; p < plane; ++p) {
    for (int c = 0; c < 3; ++c) (*hwc)[p * 3 + c] = chw[c * plane + p];
  }
  return absl::OkStatus();
}

// A 1-D float ndarray or a plain list of numbers, as doubles.
absl::StatusOr<std::vector<double>> ReadVector(const msgpack::object& o,
                                               const std::string& key) {
  std::vector<double> values;
  if (o.type == msgpack::type::ARRAY) {
    for (uint32_t i = 0; i < o.via.array.size; ++i) {
      absl::StatusOr<double> v =
          ReadNumber(o.via.array.ptr[i], absl::StrCat(key, "[", i, "]"));
      if (!v.ok()) return v.status();
      values.push_back(*v);
    }
    return values;
  }
  absl::StatusOr<NdArrayView> a = ReadNdArray(o, key, {DType::kF4, DType::kF8});
  if (!a.ok()) return a.status();
  if (a->shape.size() != 1) {
    return Bad(key, absl::StrCat("expected a 1-D array, got ", a->shape.size(),
                                 " dims"));
  }
  for (int64_t i = 0; i < a->num_items(); ++i) values.push_back(a->Item(i));
  return values;
}

}  // namespace

const msgpack::object* FindPath(const msgpack::object& root,
                                const KeyPath& key) {
  const msgpack::object* at = &root;
  for (const std::string& part : key) {
    at = FindKey(*at, part);
    if (at == nullptr) return nullptr;
  }
  return at;
}

absl::StatusOr<ObservationDecoder> ObservationDecoder::Create(
    OpenpiMapping mapping, const v1::ModelInfo& info, const Options& options) {
  if (absl::Status s = mapping.Check(info); !s.ok()) return s;
  return ObservationDecoder(std::move(mapping),
                            static_cast<int>(info.state_dim()), options);
}

absl::StatusOr<OpenpiObservation> ObservationDecoder::Decode(
    absl::string_view message) const {
  absl::StatusOr<msgpack::object_handle> handle =
      ReadMsgpack(message, options_.limits, "observation");
  if (!handle.ok()) return handle.status();
  const msgpack::object& root = handle->get();
  if (root.type != msgpack::type::MAP) {
    return Bad("observation",
               absl::StrCat("expected a map, got a ", TypeName(root)));
  }
  OpenpiObservation out;
  for (absl::Status s :
       {DecodeReserved(root, &out), DecodeImages(root, &out.observation),
        DecodePrompt(root, &out.observation),
        DecodeState(root, &out.observation)}) {
    if (!s.ok()) return s;
  }
  return out;
}

absl::Status ObservationDecoder::DecodeReserved(const msgpack::object& root,
                                                OpenpiObservation* out) const {
  if (const msgpack::object* reset = FindKey(root, "reset")) {
    absl::StatusOr<bool> value = ReadBool(*reset, "reset");
    if (!value.ok()) return value.status();
    out->reset = *value;
  }
  if (const msgpack::object* id = FindKey(root, "episode_id")) {
    if (id->type != msgpack::type::STR) {
      return Bad("episode_id",
                 absl::StrCat("expected a str, got a ", TypeName(*id)));
    }
    if (id->via.str.size < 1 ||
        id->via.str.size > uint32_t(options_.max_episode_id_bytes)) {
      return Bad("episode_id",
                 absl::StrCat("must be 1..", options_.max_episode_id_bytes,
                              " bytes, got ", id->via.str.size));
    }
    out->episode_id.emplace(id->via.str.ptr, id->via.str.size);
  }
  return absl::OkStatus();
}

absl::Status ObservationDecoder::DecodeImages(const msgpack::object& root,
                                              v1::Observation* out) const {
  for (const ImageMapping& m : mapping_.images()) {
    const std::string key = KeyName(m.key);
    const msgpack::object* value = FindPath(root, m.key);
    if (value == nullptr) {
      if (m.optional) continue;
      return Bad(key, absl::StrCat("missing (the mapping's ", SlotName(m.slot),
                                   " camera; not optional)"));
    }
    absl::StatusOr<NdArrayView> a = ReadNdArray(*value, key, {DType::kU1});
    if (!a.ok()) return a.status();
    if (absl::Status s = ToCameraImage(*a, m, key, out->add_images());
        !s.ok()) {
      return s;
    }
  }
  if (out->images_size() == 0) {
    return Bad(KeyName(mapping_.images().front().key),
               "missing: an observation needs at least one camera image");
  }
  return absl::OkStatus();
}

absl::Status ObservationDecoder::DecodePrompt(const msgpack::object& root,
                                              v1::Observation* out) const {
  const PromptMapping& m = mapping_.prompt();
  const std::string key = KeyName(m.key);
  const msgpack::object* value = FindPath(root, m.key);
  if (value == nullptr) {
    if (!m.default_value.has_value()) return Bad(key, "missing (required)");
    out->set_instruction(*m.default_value);
    return absl::OkStatus();
  }
  if (const msgpack::object* data = FindKey(*value, "data");
      data != nullptr && FindKey(*value, "__npgeneric__") != nullptr) {
    value = data;  // a NumPy str_ scalar
  }
  if (value->type != msgpack::type::STR) {
    return Bad(key, absl::StrCat("expected a str, got a ", TypeName(*value)));
  }
  out->set_instruction(value->via.str.ptr, value->via.str.size);
  return absl::OkStatus();
}

absl::Status ObservationDecoder::DecodeState(const msgpack::object& root,
                                             v1::Observation* out) const {
  const StateMapping& m = mapping_.state();
  const std::string key = KeyName(m.key);
  const msgpack::object* value = FindPath(root, m.key);
  if (value == nullptr) return Bad(key, "missing (required)");
  absl::StatusOr<std::vector<double>> input = ReadVector(*value, key);
  if (!input.ok()) return input.status();
  std::vector<double> state;
  if (m.index.has_value()) {
    for (size_t i = 0; i < m.index->size(); ++i) {
      const size_t at = static_cast<size_t>((*m.index)[i]);
      if (at >= input->size()) {
        return Bad(key, absl::StrCat("the mapping's state.index[", i,
                                     "] = ", at, " is outside the ",
                                     input->size(), " values sent"));
      }
      state.push_back((*input)[at]);
    }
  } else {
    state = *std::move(input);
  }
  const size_t dim = static_cast<size_t>(state_dim_);
  if (state.size() > dim || (state.size() < dim && !m.pad_value)) {
    return Bad(key, absl::StrCat("expected ", dim, " values",
                                 m.pad_value ? " at most" : "", ", got ",
                                 state.size()));
  }
  state.resize(dim, m.pad_value.value_or(0.0f));
  for (size_t i = 0; i < dim; ++i) {
    const float v = static_cast<float>(state[i]);
    if (!std::isfinite(v)) {
      return Bad(key, absl::StrCat("state value ", i, " is not finite (",
                                   state[i], ")"));
    }
    out->add_state(v);
  }
  return absl::OkStatus();
}

std::string ObservationDecoder::NameKeyIn(absl::string_view message) const {
  std::string key;
  if (absl::StartsWith(message, "observation.state")) {
    key = KeyName(mapping_.state().key);
  } else if (absl::StartsWith(message, "observation.instruction")) {
    key = KeyName(mapping_.prompt().key);
  } else if (absl::StartsWith(message, "observation.images")) {
    for (const ImageMapping& m : mapping_.images()) {
      if (absl::StrContains(message.substr(0, 40),
                            absl::StrCat("(", SlotName(m.slot), ")"))) {
        key = KeyName(m.key);
      }
    }
  }
  if (key.empty()) return std::string(message);
  return absl::StrCat(key, ": ", message);
}

}  // namespace gcvla::openpi
