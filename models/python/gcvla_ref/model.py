"""GC-VLA + GCRF in PyTorch: the reference for the libtorch modules in
models/ (vlm, gc_head, geometry_reader, action_expert, gcrf, gcvla_policy).

Module attribute names are chosen so that `state_dict()` keys are exactly
the package's tensor names (`vlm.blocks.0.attn.q_proj.weight`, ...). The
normalization stats and the physical-dim mask come from config.json, not
the weights: they are non-persistent buffers, so they stay out of the state
dict just as they stay out of the package.

The arithmetic follows the C++ op for op (same operand order, the same
scalar-vs-tensor forms), so that on the same libtorch the two agree to the
last bit; tests/python/test_parity.py checks it (models/python/README.md).
"""

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import GC_SLOTS, GC_SLOTS_PER_VIEW, NUM_VIEWS, TEXT_PAD, \
    TEXT_VOCAB

# act_types.h enum values (the order of the C++ enum classes).
GCRF_ROUTER, GCRF_OFF, GCRF_FORCED_ON = 0, 1, 2
PLACEMENT_ALL_STEPS, PLACEMENT_TERMINAL_IMPULSE, \
    PLACEMENT_FIRST_STEP_IMPULSE = 0, 1, 2
READER_FULL, READER_REMOVED, READER_HEAD_SLOTS_ONLY, \
    READER_WRIST_SLOTS_ONLY = 0, 1, 2, 3
RTC_OFF, RTC_GUIDED, RTC_GUIDED_HARD, RTC_PREFIX = 0, 1, 2, 3

# The flow-time embedding's periods, geometric from MIN to MAX over its
# width (ActionExpert.time_embedding; gcvla_sim.train batches the same one).
TIME_EMBEDDING_MIN_PERIOD = 4e-3
TIME_EMBEDDING_MAX_PERIOD = 4.0


def rtc_prefix_weights(mode, horizon, executed_steps, delay_steps):
    """W_i, i < H, of real-time chunking (Black et al. 2025, eq. 5), with
    s = executed_steps, d = delay_steps: GUIDED 1 for i < d, then
    c_i (e^c_i - 1) / (e - 1) with c_i = (H - s - i) / (H - s - d + 1) for
    d <= i < H - s, then 0; GUIDED_HARD 1 for i < d, else 0; otherwise 0."""
    weights = [0.0] * horizon
    if mode not in (RTC_GUIDED, RTC_GUIDED_HARD):
        return weights
    end = horizon - executed_steps
    for i in range(horizon):
        if i < delay_steps:
            weights[i] = 1.0
        elif mode == RTC_GUIDED and i < end:
            ci = (end - i) / (end - delay_steps + 1)
            weights[i] = ci * math.expm1(ci) / math.expm1(1.0)
    return weights


def guidance_weight_cap(tau):
    """(1 - tau) / (tau r^2), r^2 = (1 - tau)^2 / (tau^2 + (1 - tau)^2);
    infinite at tau = 0. The guidance weight is min(beta, this)."""
    if tau <= 0.0:
        return math.inf
    one_minus = 1.0 - tau
    r_squared = one_minus * one_minus / (tau * tau + one_minus * one_minus)
    return one_minus / (tau * r_squared)


def _layer_norm(dim):
    return nn.LayerNorm(dim, eps=1e-5, elementwise_affine=True)


class Attention(nn.Module):
    """Multi-head attention with separate q/k/v/out projections; keys and
    values of a fixed context can be projected once (`project_kv`)."""

    def __init__(self, query_dim, context_dim, num_heads):
        super().__init__()
        if query_dim % num_heads:
            raise ValueError(f"query_dim {query_dim} not divisible by "
                             f"num_heads {num_heads}")
        self.num_heads = num_heads
        self.head_dim = query_dim // num_heads
        self.q_proj = nn.Linear(query_dim, query_dim)
        self.k_proj = nn.Linear(context_dim, query_dim)
        self.v_proj = nn.Linear(context_dim, query_dim)
        self.out_proj = nn.Linear(query_dim, query_dim)

    def _split_heads(self, t):  # (B, S, H*Dh) -> (B, H, S, Dh)
        return t.view(t.size(0), t.size(1), self.num_heads,
                      self.head_dim).transpose(1, 2)

    def project_kv(self, context):
        return (self._split_heads(self.k_proj(context)),
                self._split_heads(self.v_proj(context)))

    def attend(self, x, kv, key_mask=None):
        """key_mask: (B, S) bool, True = may attend; None = no mask."""
        key, value = kv
        q = self._split_heads(self.q_proj(x))
        scores = torch.matmul(q, key.transpose(-2, -1)) / math.sqrt(
            float(self.head_dim))
        if key_mask is not None:
            scores = scores.masked_fill(
                key_mask.logical_not().unsqueeze(1).unsqueeze(1),
                float("-inf"))
        attended = torch.matmul(scores.softmax(-1), value)
        merged = attended.transpose(1, 2).reshape(x.size(0), x.size(1), -1)
        return self.out_proj(merged)

    def forward(self, x, context, key_mask=None):
        return self.attend(x, self.project_kv(context), key_mask)


class Mlp(nn.Module):
    """fc1 -> GELU (exact erf form) -> fc2."""

    def __init__(self, dim, hidden_dim, out_dim):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden_dim)
        self.fc2 = nn.Linear(hidden_dim, out_dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class TransformerBlock(nn.Module):
    """Pre-LN: x += attn(ln1(x)) under the key mask; x += mlp(ln2(x))."""

    def __init__(self, dim, num_heads, mlp_dim):
        super().__init__()
        self.ln1 = _layer_norm(dim)
        self.attn = Attention(dim, dim, num_heads)
        self.ln2 = _layer_norm(dim)
        self.mlp = Mlp(dim, mlp_dim, dim)

    def forward(self, x, key_mask):
        normed = self.ln1(x)
        x = x + self.attn(normed, normed, key_mask)
        return x + self.mlp(self.ln2(x))


class Vlm(nn.Module):
    """F_Theta: text, state token, patches of each view, 300 GC queries."""

    def __init__(self, c):
        super().__init__()
        d, p = c.vlm_hidden_dim, c.patch_size
        self.c = c
        self.text_embed = nn.Embedding(TEXT_VOCAB, d)
        self.text_pos = nn.Parameter(torch.zeros(c.max_text_tokens, d))
        self.state_proj = nn.Linear(c.state_dim, d)
        self.patch_embed = nn.Conv2d(3, d, p, stride=p)
        self.patch_pos = nn.Parameter(torch.zeros(c.num_patches_per_view, d))
        self.view_embed = nn.Parameter(torch.zeros(NUM_VIEWS, d))
        self.gc_queries = nn.Parameter(torch.zeros(GC_SLOTS, d))
        self.blocks = nn.ModuleList(
            TransformerBlock(d, c.vlm_num_heads, c.vlm_mlp_dim)
            for _ in range(c.backbone_layers))
        self.gc_blocks = nn.ModuleList(
            TransformerBlock(d, c.vlm_num_heads, c.vlm_mlp_dim)
            for _ in range(c.gc_layers))
        self.final_norm = _layer_norm(d)

    def _embed_patches(self, images):
        b, s = images.size(0), images.size(3)
        x = self.patch_embed(images.reshape(b * NUM_VIEWS, 3, s, s))
        x = x.flatten(2).transpose(1, 2)
        x = x.reshape(b, NUM_VIEWS, x.size(1), x.size(2))
        return x + self.patch_pos + self.view_embed.unsqueeze(1)

    def forward(self, images, view_present, text_tokens, state):
        """Returns (hidden, key_mask, gc_hidden, gc_valid)."""
        b, d = images.size(0), self.c.vlm_hidden_dim
        patches = self.c.num_patches_per_view
        text = self.text_embed(text_tokens) + self.text_pos
        state_token = self.state_proj(state).unsqueeze(1)
        patch_tokens = self._embed_patches(images).reshape(
            b, NUM_VIEWS * patches, d)
        gc_tokens = (self.gc_queries.view(NUM_VIEWS, GC_SLOTS_PER_VIEW, d) +
                     self.view_embed.unsqueeze(1)).reshape(
                         1, GC_SLOTS, d).expand(b, GC_SLOTS, d)
        x = torch.cat([text, state_token, patch_tokens, gc_tokens], 1)

        text_mask = text_tokens.ne(TEXT_PAD)
        state_mask = torch.ones(b, 1, dtype=view_present.dtype)
        patch_mask = view_present.unsqueeze(2).expand(
            b, NUM_VIEWS, patches).reshape(b, NUM_VIEWS * patches)
        gc_valid = view_present.unsqueeze(2).expand(
            b, NUM_VIEWS, GC_SLOTS_PER_VIEW).reshape(b, GC_SLOTS)
        key_mask = torch.cat([text_mask, state_mask, patch_mask, gc_valid], 1)
        for block in self.blocks:
            x = block(x, key_mask)
        for block in self.gc_blocks:
            x = block(x, key_mask)
        x = self.final_norm(x)
        return x, key_mask, x.narrow(1, x.size(1) - GC_SLOTS, GC_SLOTS), \
            gc_valid


class GcHead(nn.Module):
    """g_GC: tokens = argmax, confidence = max softmax prob, and with a
    codebook the magnitude ||sum_k p_k codebook_k||."""

    def __init__(self, c):
        super().__init__()
        self.proj = nn.Linear(c.vlm_hidden_dim, c.gc_codebook_size)
        if c.gc_codebook_dim > 0:
            self.codebook = nn.Parameter(
                torch.zeros(c.gc_codebook_size, c.gc_codebook_dim))
        else:
            self.codebook = None

    def forward(self, gc_hidden):
        probs = self.proj(gc_hidden).softmax(-1)
        confidence, tokens = probs.max(-1)
        magnitude = None
        if self.codebook is not None:
            magnitude = torch.matmul(probs, self.codebook).norm(2, -1)
        return tokens, confidence, magnitude


class ReaderBlock(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.norm = _layer_norm(c.action_hidden_dim)
        self.attn = Attention(c.action_hidden_dim, c.vlm_hidden_dim,
                              c.action_num_heads)


class GeometryReader(nn.Module):
    """Learned queries pool the masked GC states once per request; reader
    blocks add gate * cross-attention(h^A, pooled) in the listed
    ActionExpert blocks."""

    def __init__(self, c):
        super().__init__()
        d = c.vlm_hidden_dim
        self.queries = nn.Parameter(torch.zeros(c.reader_num_queries, d))
        self.pool = Attention(d, d, c.vlm_num_heads)
        self.blocks = nn.ModuleList(ReaderBlock(c) for _ in c.reader_blocks)

    def prepare(self, gc_hidden, slot_mask, enabled):
        """Returns (block_kv list, gate (B, 1, 1))."""
        b = gc_hidden.size(0)
        has_slot = slot_mask.any(1)
        safe_mask = torch.where(has_slot.unsqueeze(1), slot_mask,
                                torch.ones_like(slot_mask))
        pooled = self.pool(
            self.queries.unsqueeze(0).expand(b, self.queries.size(0),
                                             self.queries.size(1)),
            gc_hidden, safe_mask)
        block_kv = [block.attn.project_kv(pooled) for block in self.blocks]
        gate = enabled.logical_and(has_slot).to(gc_hidden.dtype).view(b, 1, 1)
        return block_kv, gate

    def update(self, index, h, prefix):
        block_kv, gate = prefix
        block = self.blocks[index]
        return gate * block.attn.attend(block.norm(h), block_kv[index], None)


class ActionBlock(nn.Module):
    def __init__(self, c):
        super().__init__()
        d = c.action_hidden_dim
        self.ln1 = _layer_norm(d)
        self.self_attn = Attention(d, d, c.action_num_heads)
        self.ln2 = _layer_norm(d)
        self.cross_attn = Attention(d, c.vlm_hidden_dim, c.action_num_heads)
        self.ln3 = _layer_norm(d)
        self.mlp = Mlp(d, c.action_mlp_dim, d)


class ActionExpert(nn.Module):
    """A_Psi: the flow-velocity transformer over the H_A action tokens."""

    def __init__(self, c):
        super().__init__()
        d = c.action_hidden_dim
        self.hidden_dim = d
        self.in_proj = nn.Linear(c.action_dim, d)
        self.pos_embed = nn.Parameter(torch.zeros(c.action_horizon, d))
        self.time_mlp = Mlp(d, d, d)
        self.state_proj = nn.Linear(c.state_dim, d)
        self.blocks = nn.ModuleList(ActionBlock(c)
                                    for _ in range(c.action_layers))
        self.final_norm = _layer_norm(d)
        self.out_proj = nn.Linear(d, c.action_dim)
        self.reader_index = [-1] * c.action_layers
        for i, block in enumerate(c.reader_blocks):
            self.reader_index[block] = i

    def time_embedding(self, tau, like):
        """Sinusoidal embedding of flow time tau (0: noise, 1: data): a
        float -> (d,); a tensor of any shape -> (..., d)."""
        half = self.hidden_dim // 2
        fraction = torch.arange(half, dtype=like.dtype) / float(
            max(half - 1, 1))
        period = TIME_EMBEDDING_MIN_PERIOD * torch.pow(
            TIME_EMBEDDING_MAX_PERIOD / TIME_EMBEDDING_MIN_PERIOD, fraction)
        if isinstance(tau, torch.Tensor):
            # 2 pi tau in double, then float, as the C++ writes its angles.
            two_pi_tau = (2.0 * math.pi * tau.to(torch.float64)).to(like.dtype)
            angle = two_pi_tau.unsqueeze(-1) / period
            emb = torch.cat([angle.sin(), angle.cos()], -1)
            if emb.size(-1) < self.hidden_dim:
                emb = torch.cat([emb, emb.new_zeros(emb.shape[:-1] + (1,))],
                                -1)
            return emb
        # The C++ `double / Tensor` fills a tensor with the scalar and
        # divides; Python's `scalar / tensor` multiplies by a reciprocal
        # instead, which can differ in the last bit. Use the C++ form.
        angle = torch.full_like(period, 2.0 * math.pi * tau).div_(period)
        emb = torch.cat([angle.sin(), angle.cos()])
        if emb.size(0) < self.hidden_dim:  # odd width: pad one zero
            emb = torch.cat([emb, torch.zeros(1, dtype=like.dtype)])
        return emb

    def prepare(self, vlm_hidden, key_mask, state, reader_prefix):
        cross_kv = [block.cross_attn.project_kv(vlm_hidden)
                    for block in self.blocks]
        return cross_kv, key_mask, self.state_proj(state).unsqueeze(1), \
            reader_prefix

    def velocity(self, x, tau, prefix, reader):
        """v(x, tau | o_t) for x (B, H_A, A). tau is the flow time: a float
        for every token (inference: tau_k = k / N), a (B,) tensor per row,
        or a (B, H_A) tensor per action token. Per-token times are what
        training-time RTC (arXiv 2512.05964) trains with: the clean prefix
        tokens of an example carry their ground-truth actions at tau_i = 1
        and are left out of the loss, the others are noised at the
        example's tau. With every tau_i equal to tau it is the float form
        (the same embedding; the time MLP then runs on one row, not a
        vector, which may round its last bit differently)."""
        cross_kv, key_mask, state_condition, reader_prefix = prefix
        if isinstance(tau, torch.Tensor):
            if tau.dim() == 1:
                tau = tau.unsqueeze(1).expand(x.size(0), x.size(1))
            # The condition of each distinct time once, as the C++ computes
            # one per flow step (and one for clean tokens).
            times, index = torch.unique(tau, return_inverse=True)
            time = self.time_mlp(self.time_embedding(times, x))[index]
        else:
            time = self.time_mlp(self.time_embedding(tau, x))
        h = self.in_proj(x) + self.pos_embed + time + state_condition
        for b, block in enumerate(self.blocks):
            normed = block.ln1(h)
            h = h + block.self_attn(normed, normed, None)
            h = h + block.cross_attn.attend(block.ln2(h), cross_kv[b],
                                            key_mask)
            if self.reader_index[b] >= 0:
                h = h + reader.update(self.reader_index[b], h, reader_prefix)
            h = h + block.mlp(block.ln3(h))
        return self.out_proj(self.final_norm(h))


class Gcrf(nn.Module):
    """The frozen GCRF stage: context, router, residual, value, selection,
    bounded correction and the next replan's h_flow."""

    def __init__(self, c):
        super().__init__()
        part, hidden = c.gcrf_context_part_dim, c.gcrf_hidden_dim
        context = c.gcrf_context_dim
        latent = c.action_horizon * c.action_dim
        self.c = c
        self.base_proj = nn.Linear(c.action_dim, part)
        self.gc_proj = nn.Linear(c.vlm_hidden_dim, part)
        self.flow_proj = nn.Linear(2 * c.action_dim, part)
        self.router = Mlp(context, hidden, 1)
        self.residual = Mlp(context, hidden, latent)
        self.value = Mlp(context + latent, hidden, 1)
        mask = torch.zeros(c.action_dim)
        mask[list(c.physical_dims)] = 1.0
        # From config.json, not the weights: not part of the state dict.
        self.register_buffer("physical_mask", mask, persistent=False)

    def context(self, base_velocity, gc_hidden, gc_valid, h_flow):
        v_base_bar = (base_velocity * self.physical_mask).mean(1)
        valid = gc_valid.to(gc_hidden.dtype).unsqueeze(2)
        pooled_gc = (gc_hidden * valid).sum(1) / valid.sum(1).clamp_min(1.0)
        return torch.cat([self.base_proj(v_base_bar), self.gc_proj(pooled_gc),
                          h_flow], 1)

    def _value(self, context, z):
        return self.value(torch.cat([context, z], 1)).squeeze(1)

    def decide(self, context):
        c = self.c
        out = {}
        out["router_probability"] = self.router(context).squeeze(1).sigmoid()
        out["router_decision"] = out["router_probability"].ge(
            c.router_threshold)
        mu = self.residual(context)
        out["q_mu"] = self._value(context, mu)
        out["q_zero"] = self._value(context, torch.zeros_like(mu))
        out["mu_selected"] = out["q_mu"].gt(out["q_zero"] +
                                            c.selection_margin)
        z = torch.where(out["mu_selected"].unsqueeze(1), mu,
                        torch.zeros_like(mu))
        out["correction"] = (c.residual_scale_epsilon * z.tanh()).view(
            -1, c.action_horizon, c.action_dim) * self.physical_mask
        return out

    def next_flow_history(self, final_x, applied_correction):
        return self.flow_proj(torch.cat(
            [(final_x * self.physical_mask).mean(1),
             applied_correction.mean(1)], 1))


class GcvlaPolicy(nn.Module):
    """The whole network; `act(batch)` is one replan per row.

    batch: dict with images (B, 3, 3, S, S) float in [-1, 1], view_present
    (B, 3) bool, text_tokens (B, T) int64, state (B, state_dim) raw, h_flow
    (B, part), noise (B, H_A, A), gcrf_mode/placement/reader_mode (B) int64
    holding the act_types.h enum values (see inputs.build_batch)."""

    def __init__(self, config):
        super().__init__()
        c = config
        self.config = c
        self.vlm = Vlm(c)
        self.gc_head = GcHead(c)
        self.reader = GeometryReader(c)
        self.action_expert = ActionExpert(c)
        self.gcrf = Gcrf(c)
        for name in ("state_mean", "state_std", "action_mean", "action_std"):
            self.register_buffer(
                name, torch.tensor(getattr(c, name), dtype=torch.float32),
                persistent=False)

    # ---- weights -------------------------------------------------------

    # The parts whose Linear weights a bf16 server holds in bf16 (the C++
    # SetMatmulPrecision); the GC head and the GCRF stay fp32.
    BF16_PARTS = ("vlm", "reader", "action_expert")

    def bf16_tensor_names(self):
        """The tensors served in bf16 under --precision bf16, which a bf16
        package stores BF16: the Linear weights of BF16_PARTS."""
        names = set()
        for part in self.BF16_PARTS:
            for module_name, module in getattr(self, part).named_modules():
                if isinstance(module, nn.Linear):
                    prefix = f"{part}.{module_name}" if module_name else part
                    names.add(f"{prefix}.weight")
        return sorted(names)

    def expected_tensors(self):
        """name -> shape, sorted by name (the package's tensor list)."""
        return {k: tuple(v.shape) for k, v in sorted(
            self.state_dict().items())}

    def load_package_tensors(self, tensors):
        """Checks names, dtype (F32), shapes and finiteness like the C++
        loader (first problem wins), then copies the values in."""
        expected = self.expected_tensors()
        for name in expected:
            if name not in tensors:
                raise ValueError(f"missing tensor '{name}'")
        for name in tensors:
            if name not in expected:
                raise ValueError(f"unexpected tensor '{name}'")
        for name, shape in expected.items():
            array = tensors[name]
            if array.dtype == "float16":  # F16 (BF16 arrives widened)
                array = tensors[name] = array.astype("float32")
            if array.dtype != "float32":
                raise ValueError(f"tensor '{name}' has dtype {array.dtype}, "
                                 "expected F32")
            if tuple(array.shape) != shape:
                raise ValueError(f"tensor '{name}' has shape "
                                 f"{list(array.shape)}, expected {list(shape)}")
        state = {}
        for name in expected:
            t = torch.from_numpy(tensors[name].copy())
            if not torch.isfinite(t).all():
                raise ValueError(f"tensor '{name}' has a non-finite value")
            state[name] = t
        self.load_state_dict(state, strict=True)

    # ---- the replan ----------------------------------------------------

    def _reader_slot_mask(self, gc_valid, reader_mode):
        is_head = (torch.arange(GC_SLOTS) < GC_SLOTS_PER_VIEW).unsqueeze(0)
        head_only = reader_mode.eq(READER_HEAD_SLOTS_ONLY).unsqueeze(1)
        wrist_only = reader_mode.eq(READER_WRIST_SLOTS_ONLY).unsqueeze(1)
        allowed = torch.where(head_only, is_head, torch.where(
            wrist_only, is_head.logical_not(), torch.ones_like(is_head)))
        return gc_valid.logical_and(allowed)

    def encode_prefix(self, batch):
        state = (batch["state"] - self.state_mean) / self.state_std
        hidden, key_mask, gc_hidden, gc_valid = self.vlm(
            batch["images"], batch["view_present"], batch["text_tokens"],
            state)
        reader_enabled = batch["reader_mode"].eq(READER_REMOVED).logical_not()
        reader_prefix = self.reader.prepare(
            gc_hidden, self._reader_slot_mask(gc_valid, batch["reader_mode"]),
            reader_enabled)
        action_prefix = self.action_expert.prepare(hidden, key_mask, state,
                                                   reader_prefix)
        return gc_hidden, gc_valid, action_prefix

    def _velocity(self, x, step, action_prefix, clean=None):
        """Step k's velocity; `clean` (B, H_A) bool: tokens at flow time 1
        (training-time RTC's prefix) instead of k / N."""
        tau = float(step) / self.config.flow_steps
        if clean is not None:
            tau = torch.full(clean.shape, tau,
                             dtype=torch.float64).masked_fill(clean, 1.0)
        return self.action_expert.velocity(x, tau, action_prefix, self.reader)

    def act(self, batch):
        """Returns a dict of tensors: action_chunk, final_x, gc_tokens,
        gc_confidence, gc_magnitude, gc_valid, router_probability,
        router_decision (b_t from the router alone), intervened (b_t after
        the row's GCRF mode), q_mu, q_zero, mu_selected, correction,
        correction_inf_norm, next_h_flow, next_previous_chunk (x_N on the
        physical dims, the next step's previous chunk) and the RTC
        diagnostics rtc_applied, rtc_prefix_max_abs_error,
        rtc_overlap_rms_error, rtc_guidance_weight_max.

        batch["rtc"] (inputs.build_batch) carries each row's real-time
        chunking: mode (RTC_* as applied), target Y (B, H_A, A), weight W
        (B, H_A), prefix (i < d) and overlap (d <= i < H - s) masks, beta.
        GUIDED rows are steered at every Euler step by the gradient of the
        weighted error of the one-step estimate x_hat = x + (1 - tau) v,
        taken with torch.autograd.grad; PREFIX rows hold their first d
        tokens at Y, clean (tau_i = 1). See docs/MODELS.md."""
        rtc = batch.get("rtc")
        guided = rtc is not None and bool(
            (rtc["mode"].eq(RTC_GUIDED) | rtc["mode"].eq(RTC_GUIDED_HARD))
            .any())
        # Guidance records each step's velocity, and nothing else: the
        # prefix, the GCRF decision and the update are constants of it.
        with torch.no_grad() if guided else torch.inference_mode():
            return self._act(batch, rtc, guided)

    def _guidance_gradient(self, x, full_velocity, tau, rtc):
        """g = e^T dx_hat/dx, e = W (Y - x_hat) on the physical dims (e held
        constant): one vector-Jacobian product for the whole batch."""
        with torch.enable_grad():
            x_hat = x + (1.0 - tau) * full_velocity
            error = (rtc["weight"].unsqueeze(2) * self.gcrf.physical_mask *
                     (rtc["target"] - x_hat)).detach()
            g, = torch.autograd.grad(x_hat, x, grad_outputs=error)
        return g

    def _rtc_diagnostics(self, rtc, action_chunk, weight_max, b):
        out = {"rtc_applied": torch.zeros(b, dtype=torch.bool),
               "rtc_prefix_max_abs_error": torch.zeros(b),
               "rtc_overlap_rms_error": torch.zeros(b),
               "rtc_guidance_weight_max": torch.zeros(b)}
        if rtc is None:
            return out
        out["rtc_applied"] = rtc["mode"].ne(RTC_OFF)
        if weight_max is not None:
            out["rtc_guidance_weight_max"] = weight_max
        target = (rtc["target"] * self.action_std + self.action_mean) * \
            self.gcrf.physical_mask
        error = (action_chunk - target).abs()
        prefix = rtc["prefix"].to(error.dtype).unsqueeze(2)
        out["rtc_prefix_max_abs_error"] = (error * prefix).flatten(1).amax(1)
        overlap = rtc["overlap"].to(error.dtype)
        squares = (error.square() * overlap.unsqueeze(2)).flatten(1).sum(1)
        count = overlap.sum(1) * float(len(self.config.physical_dims))
        out["rtc_overlap_rms_error"] = (squares / count.clamp_min(1.0)).sqrt()
        return out

    def _act(self, batch, rtc, guided):
        c = self.config
        gc_hidden, gc_valid, prefix = self.encode_prefix(batch)
        out = {}
        out["gc_tokens"], out["gc_confidence"], out["gc_magnitude"] = \
            self.gc_head(gc_hidden)
        out["gc_valid"] = gc_valid

        clean = None
        if rtc is not None and bool(rtc["mode"].eq(RTC_PREFIX).any()):
            clean = rtc["prefix"] & rtc["mode"].eq(RTC_PREFIX).unsqueeze(1)

        def hold(x):  # PREFIX rows' first d tokens stay at Y
            if clean is None:
                return x
            return torch.where(clean.unsqueeze(2), rtc["target"], x)

        x = hold(batch["noise"].clone())

        def velocity_at(k):  # -> (the x it is recorded from, v)
            if not guided:
                return x, self._velocity(x, k, prefix, clean)
            with torch.enable_grad():
                leaf = x.detach().requires_grad_(True)
                return leaf, self._velocity(leaf, k, prefix, clean)

        x_leaf, velocity = velocity_at(0)
        out.update(self.gcrf.decide(self.gcrf.context(
            velocity.detach(), gc_hidden, gc_valid, batch["h_flow"])))
        mode = batch["gcrf_mode"]
        out["intervened"] = torch.where(mode.eq(GCRF_ROUTER),
                                        out["router_decision"],
                                        mode.eq(GCRF_FORCED_ON))

        def per_row(placement):
            return batch["placement"].eq(placement).to(x.dtype).view(-1, 1, 1)

        applied_correction = out["correction"] * out["intervened"].to(
            x.dtype).view(-1, 1, 1)
        delta_tau = 1.0 / c.flow_steps
        all_steps = per_row(PLACEMENT_ALL_STEPS)
        first_step = per_row(PLACEMENT_FIRST_STEP_IMPULSE)
        terminal = per_row(PLACEMENT_TERMINAL_IMPULSE)
        weight_max = None
        for k in range(c.flow_steps):
            if k > 0:
                x_leaf, velocity = velocity_at(k)
            weight = (delta_tau * all_steps + first_step if k == 0
                      else delta_tau * all_steps)
            x_next = x + delta_tau * velocity + weight * applied_correction
            if guided:
                tau = float(k) / c.flow_steps
                # The step's full velocity: base plus the GCRF residual.
                rate = (all_steps + first_step * float(c.flow_steps)
                        if k == 0 else all_steps)
                with torch.enable_grad():
                    full_velocity = velocity + rate * applied_correction
                g = self._guidance_gradient(x_leaf, full_velocity, tau, rtc)
                w = torch.clamp(rtc["max_guidance_weight"],
                                max=guidance_weight_cap(tau))
                weight_max = w if weight_max is None else torch.maximum(
                    weight_max, w)
                x_next = x_next + (w * delta_tau).view(-1, 1, 1) * g
            x = hold(x_next)
        x = hold(x + terminal * applied_correction)

        out["final_x"] = x
        out["action_chunk"] = (x * self.action_std + self.action_mean) * \
            self.gcrf.physical_mask
        out["next_h_flow"] = self.gcrf.next_flow_history(x,
                                                         applied_correction)
        out["next_previous_chunk"] = x[:, :, list(c.physical_dims)]
        out["correction_inf_norm"] = out["correction"].abs().flatten(1).amax(1)
        out.update(self._rtc_diagnostics(rtc, out["action_chunk"],
                                         weight_max, x.size(0)))
        return out
