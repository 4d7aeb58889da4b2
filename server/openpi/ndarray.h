// NdArrayView: one NumPy array as openpi's msgpack_numpy packs it, a map
// {"__ndarray__": true, "data": <bin>, "dtype": <str>, "shape": [ints]},
// checked (dtype one of those allowed, at most kMaxNdArrayDims dims, data
// exactly prod(shape) * itemsize bytes, overflow-checked) and viewed in
// place: `data` points into the message. Also the numbers a mapping reads
// (plain msgpack or a {"__npgeneric__": true, ...} scalar). Stateless.
#ifndef GCVLA_SERVER_OPENPI_NDARRAY_H_
#define GCVLA_SERVER_OPENPI_NDARRAY_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"
#include "server/openpi/msgpack_reader.h"

namespace gcvla::openpi {

enum class DType { kF4, kF8, kU1, kI4, kI8 };
inline constexpr int kMaxNdArrayDims = 4;

// "<f4", "<f8", "|u1", "<i4", "<i8".
const char* DTypeName(DType dtype);
int ItemSize(DType dtype);

struct NdArrayView {
  DType dtype = DType::kU1;
  std::vector<int64_t> shape;
  absl::string_view data;  // little-endian items, row-major
  int64_t num_items() const;
  // Item i as a double (i < num_items()); unaligned reads are fine.
  double Item(int64_t i) const;
};

// INVALID_ARGUMENT "<key>: ..." for anything out of the contract.
absl::StatusOr<NdArrayView> ReadNdArray(const msgpack::object& object,
                                        absl::string_view key,
                                        absl::Span<const DType> allowed);
// A plain int or float, or an "__npgeneric__" scalar of an allowed float
// or int dtype; INVALID_ARGUMENT "<key>: ..." otherwise.
absl::StatusOr<double> ReadNumber(const msgpack::object& object,
                                  absl::string_view key);
// A plain bool, or an "__npgeneric__" "|b1" scalar.
absl::StatusOr<bool> ReadBool(const msgpack::object& object,
                              absl::string_view key);

}  // namespace gcvla::openpi

#endif  // GCVLA_SERVER_OPENPI_NDARRAY_H_
