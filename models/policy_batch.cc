#include "models/policy_batch.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "models/rtc.h"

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

absl::Status ValidateRtc(const ModelConfig& config, size_t row,
                         const ActInput& in) {
  if (absl::Status s = CheckRtcOptions(config, config.name, in.options.rtc);
      !s.ok()) {
    return RowError(row, s.message());
  }
  const auto& chunk = in.history.previous_chunk;
  const size_t floats =
      size_t(config.action_horizon) * config.physical_dims.size();
  if (!chunk.empty() && (chunk.size() != floats || !AllFinite(chunk))) {
    return RowError(
        row, absl::StrCat("history.previous_chunk must be empty or ", floats,
                          " finite floats, got ", chunk.size()));
  }
  return absl::OkStatus();
}

// The rows' RtcBatch, built on the host and copied in once.
RtcBatch BuildRtcBatch(const ModelConfig& config,
                       absl::Span<const ActInput> inputs) {
  const int64_t batch = inputs.size(), horizon = config.action_horizon;
  const int64_t dims = config.action_dim;
  const size_t physical = config.physical_dims.size();
  std::vector<int64_t> mode(batch, int64_t(RtcMode::kOff));
  std::vector<float> target(batch * horizon * dims, 0.f);
  std::vector<float> weight(batch * horizon, 0.f), beta(batch, 0.f);
  std::vector<uint8_t> prefix(batch * horizon, 0), overlap(batch * horizon, 0);
  for (int64_t r = 0; r < batch; ++r) {
    const RtcOptions& o = inputs[r].options.rtc;
    const std::vector<float>& previous = inputs[r].history.previous_chunk;
    // A first step has no previous chunk: it runs without RTC.
    if (o.mode == RtcMode::kOff || previous.empty()) continue;
    mode[r] = int64_t(o.mode);
    const int s = int(o.executed_steps), d = int(o.delay_steps);
    for (int i = 0; i < horizon - s; ++i) {
      for (size_t p = 0; p < physical; ++p) {
        target[(r * horizon + i) * dims + config.physical_dims[p]] =
            previous[(s + i) * physical + p];
      }
      overlap[r * horizon + i] = i >= d;
    }
    for (int i = 0; i < d; ++i) prefix[r * horizon + i] = 1;
    const std::vector<double> w = RtcPrefixWeights(o.mode, horizon, s, d);
    for (int i = 0; i < horizon; ++i) weight[r * horizon + i] = float(w[i]);
    if (o.mode == RtcMode::kGuided || o.mode == RtcMode::kGuidedHard) {
      beta[r] = o.max_guidance_weight > 0
                    ? o.max_guidance_weight
                    : config.rtc_settings().max_guidance_weight;
    }
  }
  RtcBatch rtc;
  rtc.mode = torch::tensor(mode, torch::kInt64);
  rtc.target = torch::tensor(target).view({batch, horizon, dims});
  rtc.weight = torch::tensor(weight).view({batch, horizon});
  rtc.prefix = torch::tensor(prefix).view({batch, horizon}).to(torch::kBool);
  rtc.overlap = torch::tensor(overlap).view({batch, horizon}).to(torch::kBool);
  rtc.max_guidance_weight = torch::tensor(beta);
  return rtc;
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
  return ValidateRtc(config, row, in);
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
  b.rtc = BuildRtcBatch(config, inputs);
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
  out.rtc.mode = b.rtc.mode.to(device);
  out.rtc.target = b.rtc.target.to(device);
  out.rtc.weight = b.rtc.weight.to(device);
  out.rtc.prefix = b.rtc.prefix.to(device);
  out.rtc.overlap = b.rtc.overlap.to(device);
  out.rtc.max_guidance_weight = b.rtc.max_guidance_weight.to(device);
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
  const torch::Tensor previous_chunk = cpu(o.next_previous_chunk);
  const torch::Tensor rtc_applied = cpu(o.rtc.applied);
  const torch::Tensor rtc_prefix = cpu(o.rtc.prefix_max_abs_error);
  const torch::Tensor rtc_overlap = cpu(o.rtc.overlap_rms_error);
  const torch::Tensor rtc_weight = cpu(o.rtc.guidance_weight_max);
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
    res.next_history.previous_chunk = RowVector<float>(previous_chunk, r);
    if (rtc_applied[r].item<bool>()) {
      res.rtc.applied = true;
      res.rtc.executed_steps = int(inputs[r].options.rtc.executed_steps);
      res.rtc.delay_steps = int(inputs[r].options.rtc.delay_steps);
      res.rtc.prefix_max_abs_error = rtc_prefix[r].item<float>();
      res.rtc.overlap_rms_error = rtc_overlap[r].item<float>();
      res.rtc.guidance_weight_max = rtc_weight[r].item<float>();
    }
  }
  return results;
}

}  // namespace gcvla
