#include "models/act_types.h"

#include <algorithm>

namespace gcvla {

std::vector<int32_t> TokenizeInstruction(const std::string& text,
                                         int max_tokens) {
  // Configs guarantee max_tokens >= 4; below 2 there is no room for BOS and
  // EOS, and the best that can be returned is the right length.
  if (max_tokens < 2)
    return std::vector<int32_t>(std::max(max_tokens, 0), kTextPad);
  const size_t kept =
      std::min(text.size(), static_cast<size_t>(max_tokens - 2));
  std::vector<int32_t> tokens;
  tokens.reserve(max_tokens);
  tokens.push_back(kTextBos);
  for (size_t i = 0; i < kept; ++i) {
    // Byte ids 0..255 whatever the signedness of char.
    tokens.push_back(static_cast<unsigned char>(text[i]));
  }
  tokens.push_back(kTextEos);
  tokens.resize(max_tokens, kTextPad);
  return tokens;
}

}  // namespace gcvla
