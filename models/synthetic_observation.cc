#include "models/synthetic_observation.h"

#include <cmath>
#include <string>

namespace gcvla {

std::vector<uint8_t> SyntheticImage(int width, int height, int scene,
                                    int view) {
  std::vector<uint8_t> pixels(size_t(width) * height * 3);
  // The block moves with the scene and sits differently in each view.
  const int block = std::max(1, std::min(width, height) / 4);
  const int bx = (scene * 7 + view * 11) % std::max(1, width - block);
  const int by = (scene * 5 + view * 3) % std::max(1, height - block);
  for (int y = 0; y < height; ++y) {
    for (int x = 0; x < width; ++x) {
      uint8_t* p = &pixels[(size_t(y) * width + x) * 3];
      const bool in_block =
          x >= bx && x < bx + block && y >= by && y < by + block;
      p[0] = in_block ? 230 : uint8_t(40 + 120 * x / std::max(1, width - 1));
      p[1] = in_block ? 40 : uint8_t(60 + 100 * y / std::max(1, height - 1));
      p[2] = uint8_t((scene * 37 + view * 61 + (x ^ y)) % 256 / 4 + 80);
    }
  }
  return pixels;
}

ActInput SyntheticActInput(const ModelConfig& config, int scene) {
  ActInput in;
  for (int v = 0; v < kNumViews; ++v) {
    in.view_present[v] = true;
    in.images[v] =
        SyntheticImage(config.image_size, config.image_size, scene, v);
  }
  in.text_tokens = TokenizeInstruction(
      "put the red block in the bowl " + std::to_string(scene),
      config.max_text_tokens);
  for (int i = 0; i < config.state_dim; ++i) {
    in.state.push_back(0.5f * std::sin(0.7f * scene + 0.3f * i));
  }
  return in;
}

}  // namespace gcvla
