#include "models/package/json_depth.h"

#include <string>

#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"

namespace gcvla {
namespace {

using Json = nlohmann::json;

// Counts nesting; stops the parse at the first level too deep.
class DepthCounter : public nlohmann::json_sax<Json> {
 public:
  explicit DepthCounter(int max_depth) : max_depth_(max_depth) {}

  bool too_deep() const { return too_deep_; }

  bool null() override { return true; }
  bool boolean(bool) override { return true; }
  bool number_integer(number_integer_t) override { return true; }
  bool number_unsigned(number_unsigned_t) override { return true; }
  bool number_float(number_float_t, const string_t&) override { return true; }
  bool string(string_t&) override { return true; }
  bool binary(binary_t&) override { return true; }
  bool start_object(std::size_t) override { return Open(); }
  bool key(string_t&) override { return true; }
  bool end_object() override { return Close(); }
  bool start_array(std::size_t) override { return Open(); }
  bool end_array() override { return Close(); }
  bool parse_error(std::size_t, const std::string&,
                   const nlohmann::detail::exception&) override {
    return false;
  }

 private:
  bool Open() {
    too_deep_ = ++depth_ > max_depth_;
    return !too_deep_;
  }
  bool Close() {
    --depth_;
    return true;
  }

  const int max_depth_;
  int depth_ = 0;
  bool too_deep_ = false;
};

}  // namespace

absl::Status CheckJsonDepth(absl::string_view text, int max_depth,
                            absl::string_view label) {
  DepthCounter counter(max_depth);
  Json::sax_parse(text.begin(), text.end(), &counter,
                  nlohmann::detail::input_format_t::json,
                  /*strict=*/true);
  if (counter.too_deep()) {
    return absl::InvalidArgumentError(
        absl::StrCat(label, ": nested deeper than ", max_depth, " levels"));
  }
  return absl::OkStatus();
}

}  // namespace gcvla
