#include "server/openpi/msgpack_reader.h"

#include <vector>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "server/log_text.h"

namespace gcvla::openpi {
namespace {

// str and bin reference the message; the rest is copied into the zone.
bool ReferenceStrAndBin(msgpack::type::object_type type, std::size_t, void*) {
  return type == msgpack::type::STR || type == msgpack::type::BIN;
}

// Every limit checked on the message's bytes, before msgpack allocates
// anything for them, so that the error can name where the limit is broken:
// the map keys from the top joined by "/" (as a mapping names nested keys)
// and list indices as "[i]". One pass, iterative; at most max_depth open
// containers.
class LimitScan {
 public:
  LimitScan(absl::string_view bytes, const MsgpackLimits& limits,
            absl::string_view what)
      : bytes_(bytes), limits_(limits), what_(what) {}

  absl::Status Run();

 private:
  struct Container {
    uint32_t items_left;  // a map's keys and values both count
    bool map;
    uint32_t index = 0;  // the element (list) or entry (map) being read
    std::string key;     // a map's current entry's key, for the path
  };

  // The big-endian unsigned integer of `n` bytes at pos_ + 1.
  bool ReadLength(int n, uint64_t* value) const;
  // One item's header at pos_: moves past the item's own bytes (a
  // container's elements follow), or fails naming the limit.
  absl::Status Step();
  absl::Status OpenContainer(bool map, uint64_t count);
  absl::Status Payload(uint64_t header, uint64_t bytes, bool str, bool bin);
  // An item is complete: close the containers it completes.
  void Advance();
  bool reading_key() const {
    return !open_.empty() && open_.back().map && open_.back().index % 2 == 0;
  }
  std::string Path() const;
  absl::Status Error(absl::string_view message) const;
  absl::Status Truncated() const {
    return absl::InvalidArgumentError(
        absl::StrCat(what_, ": truncated msgpack (", bytes_.size(), " bytes)"));
  }

  const absl::string_view bytes_;
  const MsgpackLimits& limits_;
  const absl::string_view what_;
  size_t pos_ = 0;
  std::vector<Container> open_;
  bool done_ = false;  // the top-level item is complete
};

absl::Status LimitScan::Run() {
  while (!done_) {
    if (pos_ >= bytes_.size()) {
      return Truncated();
    }
    if (absl::Status s = Step(); !s.ok()) return s;
  }
  return absl::OkStatus();
}

bool LimitScan::ReadLength(int n, uint64_t* value) const {
  if (pos_ + 1 + n > bytes_.size()) return false;
  *value = 0;
  for (int k = 0; k < n; ++k) {
    *value = (*value << 8) | static_cast<uint8_t>(bytes_[pos_ + 1 + k]);
  }
  return true;
}

absl::Status LimitScan::Step() {
  const uint8_t b = static_cast<uint8_t>(bytes_[pos_]);
  // Scalars: fixints, nil, bools, and the fixed-size numbers.
  if (b <= 0x7f || b >= 0xe0 || b == 0xc0 || b == 0xc2 || b == 0xc3) {
    return Payload(1, 0, false, false);
  }
  if (b >= 0xcc && b <= 0xd3) {  // u8 u16 u32 u64 i8 i16 i32 i64
    return Payload(1 + (1 << ((b - 0xcc) % 4)), 0, false, false);
  }
  if (b == 0xca) return Payload(5, 0, false, false);
  if (b == 0xcb) return Payload(9, 0, false, false);
  if (b >= 0x80 && b <= 0x8f) return OpenContainer(true, b & 0x0f);
  if (b >= 0x90 && b <= 0x9f) return OpenContainer(false, b & 0x0f);
  if (b >= 0xa0 && b <= 0xbf) return Payload(1, b & 0x1f, true, false);
  uint64_t n = 0;
  const int width = b == 0xd9 || b == 0xc4                             ? 1
                    : b == 0xda || b == 0xc5 || b == 0xdc || b == 0xde ? 2
                    : b == 0xdb || b == 0xc6 || b == 0xdd || b == 0xdf ? 4
                                                                       : 0;
  if (width > 0 && !ReadLength(width, &n)) {
    return Truncated();
  }
  switch (b) {
    case 0xd9:
    case 0xda:
    case 0xdb:
      return Payload(1 + width, n, true, false);
    case 0xc4:
    case 0xc5:
    case 0xc6:
      return Payload(1 + width, n, false, true);
    case 0xdc:
    case 0xdd:
      pos_ += width;
      return OpenContainer(false, n);
    case 0xde:
    case 0xdf:
      pos_ += width;
      return OpenContainer(true, n);
  }
  if ((b >= 0xc7 && b <= 0xc9) || (b >= 0xd4 && b <= 0xd8)) {
    return Error("msgpack ext types are not accepted");
  }
  return absl::InvalidArgumentError(absl::StrCat(
      what_, ": not msgpack (byte 0x", absl::Hex(b), " at offset ", pos_, ")"));
}

absl::Status LimitScan::Payload(uint64_t header, uint64_t bytes, bool str,
                                bool bin) {
  if (str && bytes > static_cast<uint64_t>(limits_.max_str_bytes)) {
    return Error(absl::StrCat("a str's byte count exceeds the limit of ",
                              limits_.max_str_bytes));
  }
  if (bin && bytes > static_cast<uint64_t>(limits_.max_bin_bytes)) {
    return Error(absl::StrCat("a bin's byte count exceeds the limit of ",
                              limits_.max_bin_bytes));
  }
  if (pos_ + header + bytes > bytes_.size()) {
    return Truncated();
  }
  if (reading_key()) {
    const absl::string_view item = bytes_.substr(pos_, header + bytes);
    open_.back().key =
        str || bin ? ForLog(item.substr(header), 64)
                   : absl::StrCat("(key 0x", absl::BytesToHexString(item), ")");
  }
  pos_ += header + bytes;
  Advance();
  return absl::OkStatus();
}

absl::Status LimitScan::OpenContainer(bool map, uint64_t count) {
  if (static_cast<int>(open_.size()) + 1 > limits_.max_depth) {
    return Error(absl::StrCat("nested deeper than ", limits_.max_depth,
                              " maps and lists"));
  }
  if (map && count > static_cast<uint64_t>(limits_.max_map_entries)) {
    return Error(absl::StrCat("a map's entry count exceeds the limit of ",
                              limits_.max_map_entries));
  }
  if (!map && count > static_cast<uint64_t>(limits_.max_list_length)) {
    return Error(absl::StrCat("a list's length exceeds the limit of ",
                              limits_.max_list_length));
  }
  if (reading_key()) open_.back().key = "(a container key)";
  pos_ += 1;
  if (count == 0) {
    Advance();
  } else {
    Container opened;
    opened.items_left = static_cast<uint32_t>(map ? 2 * count : count);
    opened.map = map;
    open_.push_back(std::move(opened));
  }
  return absl::OkStatus();
}

void LimitScan::Advance() {
  while (!open_.empty()) {
    Container& top = open_.back();
    ++top.index;
    if (--top.items_left > 0) return;
    open_.pop_back();
  }
  done_ = true;
}

std::string LimitScan::Path() const {
  std::string path;
  for (const Container& o : open_) {
    if (!o.map) {
      absl::StrAppend(&path, "[", o.index, "]");
    } else if (o.index % 2 == 0) {
      absl::StrAppend(&path, path.empty() ? "" : "/", "(a key)");
      break;
    } else {
      absl::StrAppend(&path, path.empty() ? "" : "/", o.key);
    }
  }
  return path;
}

absl::Status LimitScan::Error(absl::string_view message) const {
  const std::string path = Path();
  return absl::InvalidArgumentError(
      path.empty() ? absl::StrCat(what_, ": ", message)
                   : absl::StrCat(what_, ": ", path, ": ", message));
}

}  // namespace

absl::StatusOr<msgpack::object_handle> ReadMsgpack(absl::string_view bytes,
                                                   const MsgpackLimits& limits,
                                                   absl::string_view what) {
  const msgpack::unpack_limit limit(
      limits.max_list_length, limits.max_map_entries, limits.max_str_bytes,
      static_cast<std::size_t>(limits.max_bin_bytes), /*ext=*/0,
      limits.max_depth + 1);
  if (absl::Status s = LimitScan(bytes, limits, what).Run(); !s.ok()) {
    return s;
  }
  // The scan has refused every limit broken, ext types, truncation and
  // bytes that are not msgpack: msgpack's own limits (the same) and this
  // catch are a second line only.
  std::size_t offset = 0;
  msgpack::object_handle handle;
  try {
    handle = msgpack::unpack(bytes.data(), bytes.size(), offset,
                             ReferenceStrAndBin, nullptr, limit);
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": not msgpack (", e.what(), ")"));
  }
  if (offset != bytes.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", bytes.size() - offset,
                     " bytes after the first msgpack value"));
  }
  return handle;
}

std::optional<absl::string_view> BytesOf(const msgpack::object& o) {
  if (o.type == msgpack::type::STR) {
    return absl::string_view(o.via.str.ptr, o.via.str.size);
  }
  if (o.type == msgpack::type::BIN) {
    return absl::string_view(o.via.bin.ptr, o.via.bin.size);
  }
  return std::nullopt;
}

const msgpack::object* FindKey(const msgpack::object& map,
                               absl::string_view key) {
  if (map.type != msgpack::type::MAP) return nullptr;
  for (uint32_t i = 0; i < map.via.map.size; ++i) {
    const msgpack::object_kv& kv = map.via.map.ptr[i];
    if (BytesOf(kv.key) == key) return &kv.val;
  }
  return nullptr;
}

const char* TypeName(const msgpack::object& o) {
  switch (o.type) {
    case msgpack::type::NIL:
      return "nil";
    case msgpack::type::BOOLEAN:
      return "bool";
    case msgpack::type::POSITIVE_INTEGER:
    case msgpack::type::NEGATIVE_INTEGER:
      return "int";
    case msgpack::type::FLOAT32:
    case msgpack::type::FLOAT64:
      return "float";
    case msgpack::type::STR:
      return "str";
    case msgpack::type::BIN:
      return "bin";
    case msgpack::type::ARRAY:
      return "list";
    case msgpack::type::MAP:
      return "map";
    case msgpack::type::EXT:
      return "ext";
  }
  return "unknown";
}

}  // namespace gcvla::openpi
