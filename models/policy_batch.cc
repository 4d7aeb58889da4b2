#include "models/policy_batch.h"

#include <cmath>

#include "absl/strings/str_cat.h"

namespace gcvla {
namespace {

// Mixed into a row's seed for its exploration noise, so eps and x_0 come
// from different streams.
constexpr uint64_t kExplorationSeedSalt = 0x9e3779b97f4a7c15ull;

absl::Status RowError(size_t row, absl::string_view message) {
  return absl::InvalidArgumentError(
      absl::StrCat("batch row ", row, ": ", message));
}

bool AllFinite(const std::vector<float>& values) {
  for (float v : values) {
    if (!std::isfinite(v)) return false;
  }
  return true;
}

}  // namespace

absl::Status ValidateActInput(const ModelConfig& config, size_t row,
                              const ActInput& in) {
  const size_t image_bytes = size_t(config.image_size) * config.image_size * 3;
  bool any_view = false;
  for (int v = 0; v < kNumViews; ++v) {
    if (!in.view_present[v]) continue;
    any_view = true;
    if (in.images[v].size() != image_bytes) {
      return RowError(row, absl::StrCat("images[", kViewNames[v], "] has ",
                                        in.images[v].size(),
                                        " bytes, expected ", image_bytes));
    }
  }
  if (!any_view) return RowError(row, "no camera view is present");
  if (int(in.text_tokens.size()) != config.max_text_tokens) {
    return RowError(row,
                    absl::StrCat("text_tokens has ", in.text_tokens.size(),
                                 " tokens, expected ", config.max_text_tokens));
  }
  for (int32_t t : in.text_tokens) {
    if (t < 0 || t >= kTextVocab) {
      return RowError(row, absl::StrCat("text_tokens holds id ", t));
    }
  }
  if (int(in.state.size()) != config.state_dim || !AllFinite(in.state)) {
    return RowError(row, absl::StrCat("state must be ", config.state_dim,
                                      " finite floats, got ", in.state.size()));
  }
  const auto& h = in.history.h_flow;
  if (!h.empty() &&
      (int(h.size()) != config.gcrf_context_part_dim || !AllFinite(h))) {
    return RowError(row, absl::StrCat("history.h_flow must be empty or ",
                                      config.gcrf_context_part_dim,
                                      " finite floats, got ", h.size()));
  }
  if (!(in.options.latent_sigma >= 0) ||
      !std::isfinite(in.options.latent_sigma)) {
    return RowError(row, absl::StrCat("options.latent_sigma must be finite "
                                      "and >= 0, got ",
                                      in.options.latent_sigma));
  }
  return absl::OkStatus();
}

// Builds the batch on the CPU; the caller moves it to the device.
PolicyBatch BuildPolicyBatch(const ModelConfig& config,
                             absl::Span<const ActInput> inputs) {
  const int64_t batch = inputs.size();
  const int64_t s = config.image_size;
  PolicyBatch b;
  b.images = torch::zeros({batch, kNumViews, 3, s, s});
  b.view_present = torch::zeros({batch, kNumViews}, torch::kBool);
  b.text_tokens = torch::empty({batch, config.max_text_tokens}, torch::kInt64);
  b.state = torch::empty({batch, config.state_dim});
  b.h_flow = torch::zeros({batch, config.gcrf_context_part_dim});
  b.noise = torch::empty({batch, config.action_horizon, config.action_dim});
  b.gcrf_mode = torch::empty({batch}, torch::kInt64);
  b.placement = torch::empty({batch}, torch::kInt64);
  b.reader_mode = torch::empty({batch}, torch::kInt64);
  const int64_t latent = int64_t{config.action_horizon} * config.action_dim;
  b.exploration = torch::zeros({batch, latent});
  b.explore = torch::zeros({batch}, torch::kBool);
  for (int64_t r = 0; r < batch; ++r) {
    const ActInput& in = inputs[r];
    for (int v = 0; v < kNumViews; ++v) {
      if (!in.view_present[v]) continue;
      b.view_present[r][v] = true;
      const torch::Tensor hwc = torch::from_blob(
          const_cast<uint8_t*>(in.images[v].data()), {s, s, 3}, torch::kUInt8);
      // RGB8 -> [-1, 1], CHW.
      b.images[r][v].copy_(hwc.permute({2, 0, 1}).to(torch::kFloat32) / 127.5 -
                           1.0);
    }
    b.text_tokens[r].copy_(torch::tensor(
        std::vector<int64_t>(in.text_tokens.begin(), in.text_tokens.end())));
    b.state[r].copy_(torch::tensor(in.state));
    if (!in.history.h_flow.empty()) {
      b.h_flow[r].copy_(torch::tensor(in.history.h_flow));
    }
    // A per-row generator: a row's x_0 never depends on its batch mates.
    at::Generator gen = at::detail::createCPUGenerator(in.options.seed);
    b.noise[r].copy_(
        at::randn({config.action_horizon, config.action_dim}, gen));
    b.gcrf_mode[r] = int64_t(in.options.gcrf_mode);
    b.placement[r] = int64_t(in.options.placement);
    b.reader_mode[r] = int64_t(in.options.reader_mode);
    if (in.options.latent_sigma > 0) {
      // Its own stream: x_0 above stays what it is without exploration.
      at::Generator eps_gen = at::detail::createCPUGenerator(
          in.options.seed ^ kExplorationSeedSalt);
      b.exploration[r].copy_(in.options.latent_sigma *
                             at::randn({latent}, eps_gen));
      b.explore[r] = true;
    }
  }
  return b;
}

PolicyBatch ToDevice(const PolicyBatch& b, const torch::Device& device) {
  PolicyBatch out;
  out.images = b.images.to(device);
  out.view_present = b.view_present.to(device);
  out.text_tokens = b.text_tokens.to(device);
  out.state = b.state.to(device);
  out.h_flow = b.h_flow.to(device);
  out.noise = b.noise.to(device);
  out.gcrf_mode = b.gcrf_mode.to(device);
  out.placement = b.placement.to(device);
  out.reader_mode = b.reader_mode.to(device);
  out.exploration = b.exploration.to(device);
  out.explore = b.explore.to(device);
  return out;
}

namespace {

template <typename T>
std::vector<T> RowVector(const torch::Tensor& t, int64_t row) {
  const torch::Tensor r = t[row].contiguous();
  return std::vector<T>(r.data_ptr<T>(), r.data_ptr<T>() + r.numel());
}

}  // namespace

std::vector<ActResult> SplitPolicyOutput(const PolicyOutput& o,
                                         absl::Span<const ActInput> inputs) {
  const auto cpu = [](const torch::Tensor& t) { return t.to(torch::kCPU); };
  const torch::Tensor chunk = cpu(o.action_chunk), tokens = cpu(o.gc.tokens);
  const torch::Tensor confidence = cpu(o.gc.confidence);
  const torch::Tensor valid = cpu(o.gc_valid).to(torch::kUInt8);
  const torch::Tensor magnitude =
      o.gc.magnitude.defined() ? cpu(o.gc.magnitude) : torch::Tensor();
  const torch::Tensor prob = cpu(o.gcrf.router_probability);
  const torch::Tensor q_mu = cpu(o.gcrf.q_mu), q_zero = cpu(o.gcrf.q_zero);
  const torch::Tensor selected = cpu(o.gcrf.mu_selected);
  const torch::Tensor router_decision = cpu(o.gcrf.router_decision);
  const torch::Tensor intervened = cpu(o.intervened);
  const torch::Tensor d_norm = cpu(o.gcrf.correction.abs().flatten(1).amax(1));
  const torch::Tensor h_flow = cpu(o.next_h_flow);
  const torch::Tensor context = cpu(o.gcrf_context);
  const torch::Tensor mu = cpu(o.gcrf.mu), latent = cpu(o.gcrf.latent);
  std::vector<ActResult> results(inputs.size());
  for (size_t r = 0; r < inputs.size(); ++r) {
    ActResult& res = results[r];
    res.action_chunk = RowVector<float>(chunk, r);
    for (int64_t t : RowVector<int64_t>(tokens, r)) res.gc_tokens.push_back(t);
    res.gc_confidence = RowVector<float>(confidence, r);
    for (uint8_t v : RowVector<uint8_t>(valid, r))
      res.gc_slot_valid.push_back(v);
    if (magnitude.defined()) res.gc_magnitude = RowVector<float>(magnitude, r);
    res.router_probability = prob[r].item<float>();
    res.router_decision = router_decision[r].item<bool>();
    res.intervened = intervened[r].item<bool>();
    res.q_mu = q_mu[r].item<float>();
    res.q_zero = q_zero[r].item<float>();
    res.mu_selected = selected[r].item<bool>();
    res.correction_inf_norm = d_norm[r].item<float>();
    res.gcrf_context = RowVector<float>(context, r);
    res.mu = RowVector<float>(mu, r);
    res.latent = RowVector<float>(latent, r);
    res.next_history.step = inputs[r].history.step + 1;
    res.next_history.h_flow = RowVector<float>(h_flow, r);
  }
  return results;
}

}  // namespace gcvla
