#include "server/openpi/ndarray.h"

#include <cstring>
#include <limits>
#include <optional>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace gcvla::openpi {
namespace {

constexpr DType kAllDTypes[] = {DType::kF4, DType::kF8, DType::kU1, DType::kI4,
                                DType::kI8};

absl::Status Bad(absl::string_view key, absl::string_view what) {
  return absl::InvalidArgumentError(absl::StrCat(key, ": ", what));
}

std::optional<DType> ParseDType(absl::string_view name) {
  for (DType d : kAllDTypes) {
    if (name == DTypeName(d)) return d;
  }
  return std::nullopt;
}

std::string AllowedNames(absl::Span<const DType> allowed) {
  std::vector<std::string> names;
  for (DType d : allowed) names.push_back(DTypeName(d));
  return absl::StrJoin(names, ", ");
}

// The dtype string of an ndarray or npgeneric map, checked against `allowed`.
absl::StatusOr<DType> ReadDType(const msgpack::object& map,
                                absl::string_view key,
                                absl::Span<const DType> allowed) {
  const msgpack::object* dtype = FindKey(map, "dtype");
  if (dtype == nullptr) return Bad(key, "\"dtype\" is missing");
  const std::optional<absl::string_view> name = BytesOf(*dtype);
  if (!name.has_value()) {
    return Bad(key,
               absl::StrCat("\"dtype\" must be a str, got ", TypeName(*dtype)));
  }
  const std::optional<DType> parsed = ParseDType(*name);
  bool ok = false;
  for (DType d : allowed) ok = ok || (parsed.has_value() && *parsed == d);
  if (!ok) {
    return Bad(key, absl::StrCat("dtype \"", absl::CEscape(name->substr(0, 16)),
                                 "\" is not allowed (allowed: ",
                                 AllowedNames(allowed), ")"));
  }
  return *parsed;
}

absl::StatusOr<std::vector<int64_t>> ReadShape(const msgpack::object& map,
                                               absl::string_view key) {
  const msgpack::object* shape = FindKey(map, "shape");
  if (shape == nullptr) return Bad(key, "\"shape\" is missing");
  if (shape->type != msgpack::type::ARRAY) {
    return Bad(
        key, absl::StrCat("\"shape\" must be a list, got ", TypeName(*shape)));
  }
  if (shape->via.array.size > kMaxNdArrayDims) {
    return Bad(key,
               absl::StrCat("at most ", kMaxNdArrayDims,
                            " dims are accepted, got ", shape->via.array.size));
  }
  std::vector<int64_t> dims;
  for (uint32_t i = 0; i < shape->via.array.size; ++i) {
    const msgpack::object& d = shape->via.array.ptr[i];
    if (d.type != msgpack::type::POSITIVE_INTEGER || d.via.u64 > uint64_t{1}
                                                                     << 40) {
      return Bad(
          key, absl::StrCat("shape[", i, "] must be an int in 0..2^40, got a ",
                            TypeName(d)));
    }
    dims.push_back(static_cast<int64_t>(d.via.u64));
  }
  return dims;
}

// One item at `p`, unaligned.
template <class T>
double Load(const char* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return static_cast<double>(v);
}

}  // namespace

const char* DTypeName(DType dtype) {
  switch (dtype) {
    case DType::kF4:
      return "<f4";
    case DType::kF8:
      return "<f8";
    case DType::kU1:
      return "|u1";
    case DType::kI4:
      return "<i4";
    case DType::kI8:
      return "<i8";
  }
  return "?";
}

int ItemSize(DType dtype) {
  switch (dtype) {
    case DType::kU1:
      return 1;
    case DType::kF4:
    case DType::kI4:
      return 4;
    case DType::kF8:
    case DType::kI8:
      return 8;
  }
  return 1;
}

int64_t NdArrayView::num_items() const {
  return static_cast<int64_t>(data.size()) / ItemSize(dtype);
}

double NdArrayView::Item(int64_t i) const {
  const char* p = data.data() + i * ItemSize(dtype);
  switch (dtype) {  // little-endian host (x86-64, aarch64)
    case DType::kF4:
      return Load<float>(p);
    case DType::kF8:
      return Load<double>(p);
    case DType::kU1:
      return Load<uint8_t>(p);
    case DType::kI4:
      return Load<int32_t>(p);
    case DType::kI8:
      return Load<int64_t>(p);
  }
  return 0;
}

absl::StatusOr<NdArrayView> ReadNdArray(const msgpack::object& object,
                                        absl::string_view key,
                                        absl::Span<const DType> allowed) {
  const msgpack::object* marker = FindKey(object, "__ndarray__");
  if (marker == nullptr) {
    return Bad(key, absl::StrCat("expected a NumPy array (a map with "
                                 "\"__ndarray__\"), got a ",
                                 TypeName(object)));
  }
  if (marker->type != msgpack::type::BOOLEAN || !marker->via.boolean) {
    return Bad(key, "\"__ndarray__\" must be true");
  }
  NdArrayView view;
  absl::StatusOr<DType> dtype = ReadDType(object, key, allowed);
  if (!dtype.ok()) return dtype.status();
  view.dtype = *dtype;
  absl::StatusOr<std::vector<int64_t>> shape = ReadShape(object, key);
  if (!shape.ok()) return shape.status();
  view.shape = *std::move(shape);
  const msgpack::object* data = FindKey(object, "data");
  if (data == nullptr || data->type != msgpack::type::BIN) {
    return Bad(key, absl::StrCat("\"data\" must be bin, got ",
                                 data == nullptr ? "none" : TypeName(*data)));
  }
  uint64_t bytes = static_cast<uint64_t>(ItemSize(view.dtype));
  for (int64_t d : view.shape) {
    if (__builtin_mul_overflow(bytes, static_cast<uint64_t>(d), &bytes)) {
      return Bad(key, "shape's byte count overflows");
    }
  }
  if (bytes != data->via.bin.size) {
    return Bad(key,
               absl::StrCat("\"data\" holds ", data->via.bin.size,
                            " bytes; shape [", absl::StrJoin(view.shape, ", "),
                            "] of ", DTypeName(view.dtype), " needs ", bytes));
  }
  view.data = absl::string_view(data->via.bin.ptr, data->via.bin.size);
  return view;
}

absl::StatusOr<double> ReadNumber(const msgpack::object& object,
                                  absl::string_view key) {
  switch (object.type) {
    case msgpack::type::POSITIVE_INTEGER:
      return static_cast<double>(object.via.u64);
    case msgpack::type::NEGATIVE_INTEGER:
      return static_cast<double>(object.via.i64);
    case msgpack::type::FLOAT32:
    case msgpack::type::FLOAT64:
      return object.via.f64;
    default:
      break;
  }
  if (FindKey(object, "__npgeneric__") != nullptr) {
    absl::StatusOr<DType> dtype = ReadDType(
        object, key, {DType::kF4, DType::kF8, DType::kI4, DType::kI8});
    if (!dtype.ok()) return dtype.status();
    const msgpack::object* data = FindKey(object, "data");
    if (data == nullptr || data->type == msgpack::type::MAP) {
      return Bad(key, "a NumPy scalar needs a number in \"data\"");
    }
    return ReadNumber(*data, key);
  }
  return Bad(key, absl::StrCat("expected a number, got a ", TypeName(object)));
}

absl::StatusOr<bool> ReadBool(const msgpack::object& object,
                              absl::string_view key) {
  if (object.type == msgpack::type::BOOLEAN) return object.via.boolean;
  const msgpack::object* data = FindKey(object, "data");
  const msgpack::object* dtype = FindKey(object, "dtype");
  if (FindKey(object, "__npgeneric__") != nullptr && data != nullptr &&
      dtype != nullptr && BytesOf(*dtype) == "|b1" &&
      data->type == msgpack::type::BOOLEAN) {
    return data->via.boolean;
  }
  return Bad(key, absl::StrCat("expected a bool, got a ", TypeName(object)));
}

}  // namespace gcvla::openpi
