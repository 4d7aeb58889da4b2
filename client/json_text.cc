#include "client/json_text.h"

#include <charconv>
#include <cmath>
#include <string>
#include <string_view>

namespace gcvla::client {
namespace {

using nlohmann::json;

void AppendDouble(double value, std::string& out) {
  if (!std::isfinite(value)) {
    out += "null";
    return;
  }
  char buffer[32];
  const std::to_chars_result result =
      std::to_chars(buffer, buffer + sizeof(buffer), value);
  const std::string_view text(buffer, result.ptr - buffer);
  out += text;
  // As dump() does: 1.0 stays a float for the reader, not the integer 1.
  if (text.find_first_of(".e") == std::string_view::npos) out += ".0";
}

void AppendLeaf(const json& value, std::string& out) {
  out += value.dump(/*indent=*/-1, /*indent_char=*/' ', /*ensure_ascii=*/false,
                    json::error_handler_t::replace);
}

void AppendJson(const json& value, std::string& out) {
  switch (value.type()) {
    case json::value_t::object: {
      out += '{';
      bool first = true;
      for (auto it = value.begin(); it != value.end(); ++it) {
        if (!first) out += ',';
        first = false;
        AppendLeaf(json(it.key()), out);
        out += ':';
        AppendJson(it.value(), out);
      }
      out += '}';
      return;
    }
    case json::value_t::array: {
      out += '[';
      for (size_t i = 0; i < value.size(); ++i) {
        if (i > 0) out += ',';
        AppendJson(value[i], out);
      }
      out += ']';
      return;
    }
    case json::value_t::number_float:
      AppendDouble(value.get<double>(), out);
      return;
    default:
      AppendLeaf(value, out);
      return;
  }
}

}  // namespace

std::string JsonText(const json& value) {
  std::string out;
  AppendJson(value, out);
  return out;
}

}  // namespace gcvla::client
