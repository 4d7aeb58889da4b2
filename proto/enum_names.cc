#include "proto/enum_names.h"

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/strip.h"

namespace gcvla {
namespace {

constexpr absl::string_view kUnspecified = "UNSPECIFIED";

// "GCRF_MODE_" for GcrfMode; empty for an enum whose value 0 does not
// follow the <PREFIX>UNSPECIFIED convention (enum_names_test checks ours do).
absl::string_view Prefix(const google::protobuf::EnumDescriptor& e) {
  const google::protobuf::EnumValueDescriptor* zero = e.FindValueByNumber(0);
  if (zero == nullptr || !absl::EndsWith(zero->name(), kUnspecified)) return {};
  absl::string_view name = zero->name();
  name.remove_suffix(kUnspecified.size());
  return name;
}

std::string ShortName(const google::protobuf::EnumDescriptor& e,
                      const google::protobuf::EnumValueDescriptor& v) {
  absl::string_view name = v.name();
  absl::ConsumePrefix(&name, Prefix(e));
  return absl::AsciiStrToLower(name);
}

}  // namespace

std::string EnumValueName(const google::protobuf::EnumDescriptor& e,
                          int value) {
  const google::protobuf::EnumValueDescriptor* v = e.FindValueByNumber(value);
  if (v == nullptr) return absl::StrCat(value);
  return ShortName(e, *v);
}

std::vector<std::string> EnumValueNames(
    const google::protobuf::EnumDescriptor& e) {
  std::vector<std::string> names;
  for (int i = 0; i < e.value_count(); ++i) {
    if (e.value(i)->number() != 0) names.push_back(ShortName(e, *e.value(i)));
  }
  return names;
}

absl::StatusOr<int> ParseEnumValueName(
    const google::protobuf::EnumDescriptor& e, absl::string_view name,
    absl::string_view field) {
  for (int i = 0; i < e.value_count(); ++i) {
    const google::protobuf::EnumValueDescriptor& v = *e.value(i);
    if (v.number() != 0 && ShortName(e, v) == name) return v.number();
  }
  return absl::InvalidArgumentError(
      absl::StrCat(field, ": unknown value \"", name, "\"; expected one of ",
                   absl::StrJoin(EnumValueNames(e), ", ")));
}

}  // namespace gcvla
