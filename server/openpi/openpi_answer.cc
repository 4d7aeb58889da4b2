#include "server/openpi/openpi_answer.h"

#include <cstring>

#include "absl/strings/str_cat.h"
#include "server/openpi/msgpack_reader.h"

namespace gcvla::openpi {
namespace {

using Packer = msgpack::packer<msgpack::sbuffer>;

void PackStr(Packer& p, absl::string_view s) {
  p.pack_str(static_cast<uint32_t>(s.size()));
  p.pack_str_body(s.data(), static_cast<uint32_t>(s.size()));
}

void PackBinKey(Packer& p, absl::string_view s) {
  p.pack_bin(static_cast<uint32_t>(s.size()));
  p.pack_bin_body(s.data(), static_cast<uint32_t>(s.size()));
}

// A float32 [rows, cols] array as openpi's msgpack_numpy packs one.
void PackFloatArray(Packer& p, const std::vector<float>& values, uint32_t rows,
                    uint32_t cols) {
  p.pack_map(4);
  PackBinKey(p, "__ndarray__");
  p.pack_true();
  PackBinKey(p, "data");
  const uint32_t bytes = static_cast<uint32_t>(values.size() * sizeof(float));
  p.pack_bin(bytes);
  p.pack_bin_body(reinterpret_cast<const char*>(values.data()), bytes);
  PackBinKey(p, "dtype");
  PackStr(p, "<f4");
  PackBinKey(p, "shape");
  p.pack_array(2);
  p.pack_uint32(rows);
  p.pack_uint32(cols);
}

void PackTiming(Packer& p, const v1::ServerTiming& t) {
  p.pack_map(5);
  PackStr(p, "infer_ms");
  p.pack_double(t.total_us() / 1000.0);
  PackStr(p, "queue_ms");
  p.pack_double(t.queue_us() / 1000.0);
  PackStr(p, "preprocess_ms");
  p.pack_double(t.preprocess_us() / 1000.0);
  PackStr(p, "compute_ms");
  p.pack_double(t.compute_us() / 1000.0);
  PackStr(p, "batch_size");
  p.pack_uint32(t.batch_size());
}

std::string DimName(const v1::ModelInfo& info, uint32_t dim) {
  for (int i = 0; i < info.physical_dims_size(); ++i) {
    if (info.physical_dims(i) == dim && i < info.dim_names_size()) {
      return info.dim_names(i);
    }
  }
  return absl::StrCat("dim", dim);
}

}  // namespace

absl::StatusOr<std::string> EncodeAnswer(const v1::ActResponse& response,
                                         const std::vector<uint32_t>& dims) {
  const v1::ActionChunk& chunk = response.actions();
  const uint64_t width = chunk.action_dim();
  if (uint64_t(chunk.values_size()) != uint64_t(chunk.horizon()) * width) {
    return absl::InternalError("actions: the chunk's size is not H x width");
  }
  std::vector<float> actions;
  actions.reserve(size_t(chunk.horizon()) * dims.size());
  for (uint32_t row = 0; row < chunk.horizon(); ++row) {
    for (uint32_t d : dims) {
      if (d >= width) {
        return absl::InternalError(absl::StrCat(
            "actions: dim ", d, " is outside the transport row of ", width));
      }
      actions.push_back(chunk.values(static_cast<int>(row * width + d)));
    }
  }
  msgpack::sbuffer buffer;
  Packer p(buffer);
  p.pack_map(6);
  PackStr(p, "actions");
  PackFloatArray(p, actions, chunk.horizon(), uint32_t(dims.size()));
  PackStr(p, "server_timing");
  PackTiming(p, response.timing());
  PackStr(p, "episode_id");
  PackStr(p, response.episode_id());
  PackStr(p, "step");
  p.pack_int64(response.step());
  PackStr(p, "model");
  p.pack_map(3);
  PackStr(p, "name");
  PackStr(p, response.model().name());
  PackStr(p, "version");
  p.pack_int64(response.model().version());
  PackStr(p, "fingerprint");
  PackStr(p, response.model_fingerprint());
  PackStr(p, "gcrf");
  p.pack_map(3);
  PackStr(p, "router_probability");
  p.pack_double(response.gcrf().router_probability());
  PackStr(p, "intervened");
  p.pack(response.gcrf().intervened());
  PackStr(p, "correction_inf_norm");
  p.pack_double(response.gcrf().correction_inf_norm());
  return std::string(buffer.data(), buffer.size());
}

std::string EncodeMetadata(const v1::ModelInfo& info,
                           const std::vector<uint32_t>& dims,
                           const std::string& mapping_name,
                           const std::string& episode_id) {
  msgpack::sbuffer buffer;
  Packer p(buffer);
  p.pack_map(13);
  PackStr(p, "server");
  PackStr(p, "gcvla-serve");
  PackStr(p, "protocol");
  PackStr(p, "openpi-websocket");
  PackStr(p, "model_name");
  PackStr(p, info.model_name());
  PackStr(p, "model_version");
  p.pack_int64(info.model_version());
  PackStr(p, "fingerprint");
  PackStr(p, info.fingerprint());
  PackStr(p, "precision");
  PackStr(p, info.precision());
  PackStr(p, "action_horizon");
  p.pack_uint32(info.action_horizon());
  PackStr(p, "action_dims");
  p.pack_array(static_cast<uint32_t>(dims.size()));
  for (uint32_t d : dims) p.pack_uint32(d);
  PackStr(p, "action_dim_names");
  p.pack_array(static_cast<uint32_t>(dims.size()));
  for (uint32_t d : dims) PackStr(p, DimName(info, d));
  PackStr(p, "state_dim");
  p.pack_uint32(info.state_dim());
  PackStr(p, "image_size");
  p.pack_uint32(info.image_size());
  PackStr(p, "mapping");
  PackStr(p, mapping_name);
  PackStr(p, "episode_id");
  PackStr(p, episode_id);
  return std::string(buffer.data(), buffer.size());
}

}  // namespace gcvla::openpi
