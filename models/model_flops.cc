#include "models/model_flops.h"

namespace gcvla {
namespace {

// y = x W^T over `rows` rows.
double Linear(double rows, double in, double out) {
  return 2.0 * rows * in * out;
}

// An Mlp: fc1 (dim -> hidden), fc2 (hidden -> out).
double Mlp(double rows, double dim, double hidden, double out) {
  return Linear(rows, dim, hidden) + Linear(rows, hidden, out);
}

// The k_proj and v_proj of an Attention over `context_rows` rows.
double KeyValue(double context_rows, double context_dim, double width) {
  return 2.0 * Linear(context_rows, context_dim, width);
}

// Attention::Attend: q_proj, Q K^T, softmax(.) V and out_proj, for
// `query_rows` queries against `key_rows` projected keys of `width`.
double Attend(double query_rows, double key_rows, double width) {
  const double products = 2.0 * (2.0 * query_rows * key_rows * width);
  return 2.0 * Linear(query_rows, width, width) + products;
}

double Prefix(const ModelConfig& c, double gc_head) {
  const double seq = c.vlm_sequence_length();
  const double d = c.vlm_hidden_dim;
  const double d_a = c.action_hidden_dim;
  const double patch_rows =
      static_cast<double>(kNumViews) * c.num_patches_per_view();
  const double patch_k = 3.0 * c.patch_size * c.patch_size;
  const double vlm = Linear(1, c.state_dim, d) +
                     Linear(patch_rows, patch_k, d) +
                     (c.backbone_layers + c.gc_layers) * VlmBlockFlops(c);
  const double queries = c.reader_num_queries;
  const double reader = KeyValue(kGcSlots, d, d) +
                        Attend(queries, kGcSlots, d) +
                        c.reader_blocks.size() * KeyValue(queries, d, d_a);
  const double action =
      Linear(1, c.state_dim, d_a) + c.action_layers * KeyValue(seq, d, d_a);
  return vlm + gc_head + reader + action;
}

double FlowStep(const ModelConfig& c) {
  const double seq = c.vlm_sequence_length();
  const double h = c.action_horizon;
  const double d_a = c.action_hidden_dim;
  const double block = KeyValue(h, d_a, d_a) + Attend(h, h, d_a) +
                       Attend(h, seq, d_a) + Mlp(h, d_a, c.action_mlp_dim, d_a);
  const double reader = Attend(h, c.reader_num_queries, d_a);
  return Linear(h, c.action_dim, d_a) + Mlp(1, d_a, d_a, d_a) +
         c.action_layers * block + c.reader_blocks.size() * reader +
         Linear(h, d_a, c.action_dim);
}

double Gcrf(const ModelConfig& c) {
  const double part = c.gcrf_context_part_dim;
  const double context = c.gcrf_context_dim();
  const double hidden = c.gcrf_hidden_dim;
  const double latent = static_cast<double>(c.action_horizon) * c.action_dim;
  return Linear(1, c.action_dim, part) + Linear(1, c.vlm_hidden_dim, part) +
         Linear(1, 2.0 * c.action_dim, part) + Mlp(1, context, hidden, 1) +
         Mlp(1, context, hidden, latent) +
         2.0 * Mlp(1, context + latent, hidden, 1);
}

}  // namespace

double VlmBlockFlops(const ModelConfig& c) {
  const double seq = c.vlm_sequence_length();
  const double d = c.vlm_hidden_dim;
  return KeyValue(seq, d, d) + Attend(seq, seq, d) +
         Mlp(seq, d, c.vlm_mlp_dim, d);
}

RequestFlops CountRequestFlops(const ModelConfig& config) {
  RequestFlops flops;
  flops.gc_head =
      Linear(kGcSlots, config.vlm_hidden_dim, config.gc_codebook_size);
  if (config.gc_codebook_dim > 0) {
    flops.gc_head += 2.0 * kGcSlots *
                     static_cast<double>(config.gc_codebook_size) *
                     config.gc_codebook_dim;
  }
  flops.prefix = Prefix(config, flops.gc_head);
  flops.flow_step = FlowStep(config);
  flops.flow_steps = config.flow_steps;
  flops.gcrf = Gcrf(config);
  return flops;
}

}  // namespace gcvla
