// Short names for gcvla.v1 enum values, derived from the proto descriptors:
// the value's name without its enum's prefix, lower-cased
// (GCRF_MODE_FORCED_ON -> "forced_on", CAMERA_SLOT_WRIST_LEFT ->
// "wrist_left"). The CLI flags, the load generator, the client's JSON and the
// Python client (gcvla_client.types, from the same descriptors) all use them,
// so a value added to the proto is named everywhere at once. The prefix is
// the name of the enum's value 0, `<PREFIX>UNSPECIFIED`; that value is never
// a valid choice to parse and prints as "unspecified"; a number the enum
// does not have prints as its decimal digits. Stateless and thread-safe.
#ifndef GCVLA_PROTO_ENUM_NAMES_H_
#define GCVLA_PROTO_ENUM_NAMES_H_

#include <google/protobuf/descriptor.h>
#include <google/protobuf/generated_enum_reflection.h>

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace gcvla {

std::string EnumValueName(const google::protobuf::EnumDescriptor& e, int value);
// Every value's name except UNSPECIFIED's, in declaration order.
std::vector<std::string> EnumValueNames(
    const google::protobuf::EnumDescriptor& e);
// INVALID_ARGUMENT naming `field` and listing the choices for a name the
// enum does not have (or "unspecified").
absl::StatusOr<int> ParseEnumValueName(
    const google::protobuf::EnumDescriptor& e, absl::string_view name,
    absl::string_view field);

template <typename E>
std::string WireName(E value) {
  return EnumValueName(*google::protobuf::GetEnumDescriptor<E>(),
                       static_cast<int>(value));
}

template <typename E>
absl::StatusOr<E> ParseWireName(absl::string_view name,
                                absl::string_view field) {
  absl::StatusOr<int> value = ParseEnumValueName(
      *google::protobuf::GetEnumDescriptor<E>(), name, field);
  if (!value.ok()) return value.status();
  return static_cast<E>(*value);
}

}  // namespace gcvla

#endif  // GCVLA_PROTO_ENUM_NAMES_H_
