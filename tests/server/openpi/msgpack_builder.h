// MsgpackValue: a msgpack value tree that tests build by hand and Pack(),
// plus NumPy arrays as openpi's msgpack_numpy packs them (bin keys, or str
// keys) and LIBERO / ALOHA style observations. Test-only.
#ifndef GCVLA_TESTS_SERVER_OPENPI_MSGPACK_BUILDER_H_
#define GCVLA_TESTS_SERVER_OPENPI_MSGPACK_BUILDER_H_

#include <cstdint>
#include <cstring>
#include <string>
#include <utility>
#include <vector>

#include "server/openpi/msgpack_reader.h"

namespace gcvla::openpi::testing {

struct MsgpackValue {
  enum Kind { kNil, kBool, kInt, kFloat, kStr, kBin, kList, kMap };
  Kind kind = kNil;
  bool b = false;
  int64_t i = 0;
  double f = 0;
  std::string s;
  std::vector<MsgpackValue> list;
  std::vector<std::pair<MsgpackValue, MsgpackValue>> map;

  static MsgpackValue Bool(bool v) {
    MsgpackValue m;
    m.kind = kBool;
    m.b = v;
    return m;
  }
  static MsgpackValue Int(int64_t v) {
    MsgpackValue m;
    m.kind = kInt;
    m.i = v;
    return m;
  }
  static MsgpackValue Float(double v) {
    MsgpackValue m;
    m.kind = kFloat;
    m.f = v;
    return m;
  }
  static MsgpackValue Str(std::string v) {
    MsgpackValue m;
    m.kind = kStr;
    m.s = std::move(v);
    return m;
  }
  static MsgpackValue Bin(std::string v) {
    MsgpackValue m;
    m.kind = kBin;
    m.s = std::move(v);
    return m;
  }
  static MsgpackValue List(std::vector<MsgpackValue> v) {
    MsgpackValue m;
    m.kind = kList;
    m.list = std::move(v);
    return m;
  }
  static MsgpackValue Map() {
    MsgpackValue m;
    m.kind = kMap;
    return m;
  }
  // Adds (or replaces) a str key.
  MsgpackValue& Set(const std::string& key, MsgpackValue value) {
    for (auto& kv : map) {
      if (kv.first.s == key) {
        kv.second = std::move(value);
        return *this;
      }
    }
    map.emplace_back(Str(key), std::move(value));
    return *this;
  }
  MsgpackValue& Erase(const std::string& key) {
    for (size_t k = 0; k < map.size(); ++k) {
      if (map[k].first.s == key) {
        map.erase(map.begin() + k);
        break;
      }
    }
    return *this;
  }
};

inline void PackInto(msgpack::packer<msgpack::sbuffer>& p,
                     const MsgpackValue& v) {
  switch (v.kind) {
    case MsgpackValue::kNil:
      p.pack_nil();
      break;
    case MsgpackValue::kBool:
      p.pack(v.b);
      break;
    case MsgpackValue::kInt:
      p.pack_int64(v.i);
      break;
    case MsgpackValue::kFloat:
      p.pack_double(v.f);
      break;
    case MsgpackValue::kStr:
      p.pack_str(uint32_t(v.s.size()));
      p.pack_str_body(v.s.data(), uint32_t(v.s.size()));
      break;
    case MsgpackValue::kBin:
      p.pack_bin(uint32_t(v.s.size()));
      p.pack_bin_body(v.s.data(), uint32_t(v.s.size()));
      break;
    case MsgpackValue::kList:
      p.pack_array(uint32_t(v.list.size()));
      for (const MsgpackValue& e : v.list) PackInto(p, e);
      break;
    case MsgpackValue::kMap:
      p.pack_map(uint32_t(v.map.size()));
      for (const auto& kv : v.map) {
        PackInto(p, kv.first);
        PackInto(p, kv.second);
      }
      break;
  }
}

inline std::string Pack(const MsgpackValue& v) {
  msgpack::sbuffer buffer;
  msgpack::packer<msgpack::sbuffer> p(buffer);
  PackInto(p, v);
  return std::string(buffer.data(), buffer.size());
}

// {b"__ndarray__": True, b"data": bytes, b"dtype": dtype, b"shape": shape};
// str keys with bin_keys false.
inline MsgpackValue NdArray(const std::string& dtype,
                            const std::vector<int64_t>& shape, std::string data,
                            bool bin_keys = true) {
  auto key = [&](const char* k) {
    return bin_keys ? MsgpackValue::Bin(k) : MsgpackValue::Str(k);
  };
  MsgpackValue m = MsgpackValue::Map();
  std::vector<MsgpackValue> dims;
  for (int64_t d : shape) dims.push_back(MsgpackValue::Int(d));
  m.map.emplace_back(key("__ndarray__"), MsgpackValue::Bool(true));
  m.map.emplace_back(key("data"), MsgpackValue::Bin(std::move(data)));
  m.map.emplace_back(key("dtype"), MsgpackValue::Str(dtype));
  m.map.emplace_back(key("shape"), MsgpackValue::List(std::move(dims)));
  return m;
}

inline MsgpackValue Float32Array(const std::vector<float>& v) {
  std::string bytes(v.size() * 4, '\0');
  std::memcpy(bytes.data(), v.data(), bytes.size());
  return NdArray("<f4", {int64_t(v.size())}, std::move(bytes));
}

// H x W x 3 uint8 with a pattern that tells pixels and channels apart.
inline std::string HwcPixels(int h, int w, int seed) {
  std::string px(size_t(h) * w * 3, '\0');
  for (size_t k = 0; k < px.size(); ++k)
    px[k] = char((k * 7 + seed * 13) & 0xff);
  return px;
}

inline std::string HwcToChw(const std::string& hwc, int h, int w) {
  std::string chw(hwc.size(), '\0');
  for (int p = 0; p < h * w; ++p) {
    for (int c = 0; c < 3; ++c)
      chw[size_t(c) * h * w + p] = hwc[size_t(p) * 3 + c];
  }
  return chw;
}

// What openpi's LIBERO example sends: two H x W x 3 images, 8 floats, a prompt.
inline MsgpackValue LiberoObservation(int h = 32, int w = 24) {
  MsgpackValue obs = MsgpackValue::Map();
  obs.Set("observation/image", NdArray("|u1", {h, w, 3}, HwcPixels(h, w, 1)));
  obs.Set("observation/wrist_image",
          NdArray("|u1", {h, w, 3}, HwcPixels(h, w, 2)));
  obs.Set("observation/state",
          Float32Array({0.1f, -0.2f, 0.3f, -0.4f, 0.5f, -0.6f, 0.7f, -0.8f}));
  obs.Set("prompt", MsgpackValue::Str("put the bowl on the plate"));
  return obs;
}

// What openpi's ALOHA example sends: "images" -> 3 x H x W cameras, 14 floats.
inline MsgpackValue AlohaObservation(int h = 24, int w = 32) {
  MsgpackValue images = MsgpackValue::Map();
  images.Set("cam_high",
             NdArray("|u1", {3, h, w}, HwcToChw(HwcPixels(h, w, 1), h, w)));
  images.Set("cam_left_wrist",
             NdArray("|u1", {3, h, w}, HwcToChw(HwcPixels(h, w, 2), h, w)));
  images.Set("cam_right_wrist",
             NdArray("|u1", {3, h, w}, HwcToChw(HwcPixels(h, w, 3), h, w)));
  MsgpackValue obs = MsgpackValue::Map();
  obs.Set("images", std::move(images));
  std::vector<float> state;
  for (int k = 0; k < 14; ++k) state.push_back(0.05f * k - 0.3f);
  obs.Set("state", Float32Array(state));
  obs.Set("prompt", MsgpackValue::Str("fold the towel"));
  return obs;
}

}  // namespace gcvla::openpi::testing

#endif  // GCVLA_TESTS_SERVER_OPENPI_MSGPACK_BUILDER_H_
