#include "server/openpi/msgpack_reader.h"

#include "absl/strings/str_cat.h"

namespace gcvla::openpi {
namespace {

// str and bin reference the message; the rest is copied into the zone.
bool ReferenceStrAndBin(msgpack::type::object_type type, std::size_t, void*) {
  return type == msgpack::type::STR || type == msgpack::type::BIN;
}

// Depth and ext refusal by walking the tree; msgpack's own depth limit
// (one more than ours) bounds the recursion of the parser itself.
absl::Status CheckTree(const msgpack::object& o, int depth,
                       const MsgpackLimits& limits, absl::string_view what) {
  const bool container =
      o.type == msgpack::type::MAP || o.type == msgpack::type::ARRAY;
  if (container && depth + 1 > limits.max_depth) {
    return absl::InvalidArgumentError(absl::StrCat(
        what, ": nested deeper than ", limits.max_depth, " maps and lists"));
  }
  if (o.type == msgpack::type::EXT) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": msgpack ext types are not accepted"));
  }
  if (o.type == msgpack::type::ARRAY) {
    for (uint32_t i = 0; i < o.via.array.size; ++i) {
      absl::Status s = CheckTree(o.via.array.ptr[i], depth + 1, limits, what);
      if (!s.ok()) return s;
    }
  } else if (o.type == msgpack::type::MAP) {
    for (uint32_t i = 0; i < o.via.map.size; ++i) {
      const msgpack::object_kv& kv = o.via.map.ptr[i];
      absl::Status s = CheckTree(kv.key, depth + 1, limits, what);
      if (s.ok()) s = CheckTree(kv.val, depth + 1, limits, what);
      if (!s.ok()) return s;
    }
  }
  return absl::OkStatus();
}

absl::Status LimitError(absl::string_view what, absl::string_view part,
                        int64_t limit) {
  return absl::InvalidArgumentError(
      absl::StrCat(what, ": a ", part, " exceeds the limit of ", limit));
}

}  // namespace

absl::StatusOr<msgpack::object_handle> ReadMsgpack(absl::string_view bytes,
                                                   const MsgpackLimits& limits,
                                                   absl::string_view what) {
  const msgpack::unpack_limit limit(
      limits.max_list_length, limits.max_map_entries, limits.max_str_bytes,
      static_cast<std::size_t>(limits.max_bin_bytes), /*ext=*/0,
      limits.max_depth + 1);
  std::size_t offset = 0;
  msgpack::object_handle handle;
  try {
    handle = msgpack::unpack(bytes.data(), bytes.size(), offset,
                             ReferenceStrAndBin, nullptr, limit);
  } catch (const msgpack::array_size_overflow&) {
    return LimitError(what, "list's length", limits.max_list_length);
  } catch (const msgpack::map_size_overflow&) {
    return LimitError(what, "map's entry count", limits.max_map_entries);
  } catch (const msgpack::str_size_overflow&) {
    return LimitError(what, "str's byte count", limits.max_str_bytes);
  } catch (const msgpack::bin_size_overflow&) {
    return LimitError(what, "bin's byte count", limits.max_bin_bytes);
  } catch (const msgpack::ext_size_overflow&) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": msgpack ext types are not accepted"));
  } catch (const msgpack::depth_size_overflow&) {
    return absl::InvalidArgumentError(absl::StrCat(
        what, ": nested deeper than ", limits.max_depth, " maps and lists"));
  } catch (const msgpack::insufficient_bytes&) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": truncated msgpack (", bytes.size(), " bytes)"));
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": not msgpack (", e.what(), ")"));
  }
  if (offset != bytes.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", bytes.size() - offset,
                     " bytes after the first msgpack value"));
  }
  if (absl::Status s = CheckTree(handle.get(), 0, limits, what); !s.ok()) {
    return s;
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
