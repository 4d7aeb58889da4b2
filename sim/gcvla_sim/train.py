"""Scripted-expert demonstrations -> a trained tiny GC-VLA package, on CPU.

    PYTHONPATH=client/python:sim:models/python /usr/bin/python3 \\
        -m gcvla_sim.train --config models/configs/tiny.json \\
        --out /tmp/gcvla-tiny-reach --seed 0

Stages 1-3 of the paper compressed into one recipe (issue #16 item 3):

1. demonstrations: the scripted expert on HELD_OUT_SEED (2000) initial
   states (never the protocol's 1000), half the episodes with Gaussian
   noise on the executed action (the labels stay the expert's: DART-style
   state coverage), --keep_fraction of the ticks recorded. Per kept tick:
   head + wrist_left RGB at the model's image size, the 8-entry state, the
   label chunk = the expert's next H_A actions from this state (an
   open-loop roll-out of the stateless expert on a copy of the scene), and
   depth of the current frame and of the frame --gc_horizon ticks later on
   that roll-out.
2. GC targets: per view, per cell of the 10x10 grid, the depth change
   future - current sampled 4x4 inside the cell (a 16-dim vector, depth
   rendered at 40x40), clipped to +-0.1 m; k-means (numpy, k = the config's
   codebook_size) over the training cells; token = nearest centroid. The
   centroids are shipped as gc_head.codebook (so the server's magnitude maps
   are metres of predicted depth change).
3. training: flow matching in the normalized action space with the model's
   convention (noise at tau = 0, data at tau = 1): x_tau = (1 - tau) x0 +
   tau x1, target velocity x1 - x0, several (tau, x0) draws per VLM pass;
   plus cross-entropy of the GC head on the valid slots (head, wrist_left;
   wrist_right is absent, as in the simulator); plus the grounding losses
   of GroundingHeads (training-only, not exported: which patches show the
   instructed cube, and where it is from the grasp point), the stand-in
   for the pretrained VLM the paper starts from. The patch positions and
   GC queries start as a 2-D sine-cosine grid embedding. The GCRF keeps
   its fresh initialization (Stage 4, gcvla_ref.stage4, trains it from
   rollouts).
   The normalization stats in config.json come from the demonstrations;
   the image patch size is --patch_size (4; tiny's is 8).
   --rtc_max_delay_steps D > 0 adds training-time RTC (arXiv 2512.05964):
   each flow draw gets a delay d uniform in 0..D, its first d chunk rows
   are the ground truth, clean at flow time 1 (ActionExpert.velocity's
   per-token tau), and are left out of the flow loss; the package's config
   says rtc.prefix_trained with prefix_max_delay_steps D, so the server
   serves RTC_MODE_PREFIX for it. D = 0 is the recipe without it, exactly.
   --rtc_no_prefix_fraction P draws d = 0 with probability P instead;
   --rtc_shift_row_weights weighs a draw's row r as row r - d (a chunk
   served d steps late is executed from its row d on);
   --rtc_prefix_noise_m sigma makes the prefix of a draw with d > 0 the
   expert's first d actions plus noise, the rows after them the expert's
   continuation from there (prefix_chunks), since at inference the prefix
   is an older plan, not the expert's own next actions;
   --rtc_prefix_scale_min m scales those prefix actions by c uniform in
   [m, 1] first (an old plan slower than the expert).
   --init_from PKG fine-tunes PKG's weights (training-time RTC's paper
   fine-tunes a trained policy) instead of the recipe's initialization.
4. export with gcvla_ref.export_package; the trained config and a
   train_meta.json (recipe, seed, dataset size, losses, timing) are written
   next to the package.

Deterministic for a --seed (numpy and torch generators; torch on
--threads CPU threads).
"""

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

from gcvla_ref.config import GC_SLOTS_PER_VIEW, TEXT_PAD, ModelConfig
from gcvla_ref.export_package import export_package
from gcvla_ref.inputs import Observation, build_batch, default_seed, tokenize
from gcvla_ref.model import (TIME_EMBEDDING_MAX_PERIOD,
                             TIME_EMBEDDING_MIN_PERIOD, GcvlaPolicy)
from gcvla_ref.package import read_package

from . import render
from . import scene as S
from .expert import expert_action
from .rollout import EpisodeSpec, state_vector
from .tasks import HELD_OUT_SEED, PROTOCOL_SEED, all_tasks

GC_GRID = 10
GC_SUB = 4  # depth samples per cell side: 4x4 = codebook_dim 16
GC_CLIP_M = 0.1
REL_SCALE_M = 0.1  # the grounding head's unit for cube - grasp point
TRAIN_VIEWS = ("head", "wrist_left")  # what the simulator sends


def log(msg, t0):
    print(f"[{time.monotonic() - t0:7.1f}s] {msg}", flush=True)


# ---- 1. demonstrations ----------------------------------------------------

def gc_features(depth_now, depth_future):
    """(S, S) depth at S = 10 * GC_SUB -> (100, GC_SUB**2) clipped deltas,
    row-major over the 10x10 grid."""
    d = np.clip(depth_future - depth_now, -GC_CLIP_M, GC_CLIP_M)
    d = d.reshape(GC_GRID, GC_SUB, GC_GRID, GC_SUB).transpose(0, 2, 1, 3)
    return d.reshape(GC_GRID * GC_GRID, GC_SUB * GC_SUB).astype(np.float32)


def collect(tasks, states_per_task, seed, image_size, horizon, gc_horizon,
            noise_m, rng, t0, keep_fraction=1.0, prefix=None):
    """-> dict of arrays, one row per kept tick. Each tick is kept with
    probability keep_fraction: rendering is most of the cost, and more
    scenes with fewer ticks each generalize better than as many ticks from
    fewer scenes. prefix (max_delay_steps, noise_m, generator[,
    scale_min]) adds "prefix_chunk", prefix_chunks' (D, horizon, 7) per
    kept tick, drawn
    from that generator alone (the other arrays are the same without)."""
    rows = {"images": [], "state": [], "chunk": [], "gc": [],
            "target_mask": [], "target_rel": [], "task": []}
    if prefix is not None:
        rows["prefix_chunk"] = []
    episodes = 0
    for ti, task in enumerate(tasks):
        for i in range(states_per_task):
            scene = task.initial_state(i, seed)
            noisy = i % 2 == 1
            for _ in range(task.max_steps):
                if rng.random() < keep_fraction:
                    row = _demo_row(task, scene, image_size, horizon,
                                    gc_horizon)
                    for key, value in row.items():
                        rows[key].append(value)
                    if prefix is not None:
                        rows["prefix_chunk"].append(prefix_chunks(
                            task, scene, horizon, *prefix))
                    rows["task"].append(ti)
                    action = row["chunk"][0].copy()
                else:
                    action = expert_action(task, scene)
                if noisy:
                    action[:3] += rng.normal(0.0, noise_m, 3)
                scene.step(action)
                if task.success(scene):
                    break
            episodes += 1
        log(f"demos: {task.task_id}: {states_per_task} episodes, "
            f"{len(rows['task'])} ticks so far", t0)
    out = {k: np.stack(v) for k, v in rows.items()}
    out["episodes"] = episodes
    return out


def _demo_row(task, scene, image_size, horizon, gc_horizon):
    """One tick's training row: both views, the state, the expert's next
    `horizon` actions (an open-loop roll-out of the stateless expert on a
    copy of the scene) and the GC features of the depth change to the
    frame `gc_horizon` ticks ahead on that roll-out; and the grounding
    targets: what each view shows of the instructed cube, and the cube's
    centre relative to the grasp point."""
    size_gc = GC_GRID * GC_SUB
    sim = scene.copy()
    chunk, future_depth = [], None
    for k in range(max(horizon, gc_horizon)):
        a = expert_action(task, sim)
        if k < horizon:
            chunk.append(a)
        sim.step(a)
        if k + 1 == gc_horizon:
            future_depth = {v: render.render_depth(sim, v, size_gc)
                            for v in TRAIN_VIEWS}
    return {
        "images": np.stack([render.render_rgb(scene, v, image_size)
                            for v in TRAIN_VIEWS]),
        "state": scene.robot_state(),
        "chunk": np.stack(chunk),
        "gc": np.stack([gc_features(render.render_depth(scene, v, size_gc),
                                    future_depth[v]) for v in TRAIN_VIEWS]),
        "target_mask": np.stack([render.render_mask(scene, v, image_size,
                                                    task.target)
                                 for v in TRAIN_VIEWS]),
        "target_rel": (scene.cube(task.target).position -
                       scene.effector.position).astype(np.float32),
    }


def prefix_chunks(task, scene, horizon, max_delay_steps, noise_m, g,
                  scale_min=1.0):
    """Training-time RTC's prefixes that are not the expert's own (at
    inference the prefix is the previous chunk's plan, made ticks earlier):
    for d = 1..max_delay_steps, a chunk whose first d actions are the
    expert's dx, dy, dz times c (uniform in [scale_min, 1] per chunk; not
    drawn at scale_min 1) with N(0, (u noise_m)^2) added (u uniform in
    [0, 1] per chunk; clipped to the world's step), executed on a copy of
    the scene, and whose rows d.. are the expert's open-loop roll-out from
    where they leave the arm. A policy's late rows are often slower than
    the expert, who moves at full step; c < 1 shows the action expert such
    prefixes and that the expert then goes on at its own pace. ->
    (max_delay_steps, horizon, 7) float32."""
    out = []
    for d in range(1, max_delay_steps + 1):
        sim, rows = scene.copy(), []
        scale = noise_m * g.random()
        c = 1.0 if scale_min == 1.0 else \
            scale_min + (1.0 - scale_min) * g.random()
        for k in range(horizon):
            a = expert_action(task, sim)
            if k < d:
                a = a.copy()
                a[:3] = np.clip(c * a[:3] + g.normal(0.0, scale, 3),
                                -S.MAX_STEP_M, S.MAX_STEP_M)
            rows.append(a)
            sim.step(a)
        out.append(np.stack(rows))
    return np.stack(out).astype(np.float32)


def prefixed_targets(target, prefixed, delays):
    """The flow targets of a draw batch with training-time RTC's perturbed
    prefixes: row r with delay d > 0 learns prefixed[r, d - 1] (B, D, H_A,
    A) (its first d rows go in clean), a row with d = 0 its own target."""
    pick = prefixed[torch.arange(delays.numel()), (delays - 1).clamp(min=0)]
    return torch.where((delays > 0).view(-1, 1, 1), pick, target)


# ---- 2. GC codebook -------------------------------------------------------

def kmeans(x, k, iters, rng):
    """Plain Lloyd's with k-means++ seeding; deterministic for rng."""
    n = x.shape[0]
    centers = [x[rng.integers(n)]]
    d2 = ((x - centers[0]) ** 2).sum(1)
    for _ in range(1, k):
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
        c = x[rng.choice(n, p=p)]
        centers.append(c)
        d2 = np.minimum(d2, ((x - c) ** 2).sum(1))
    centers = np.stack(centers).astype(np.float64)
    for _ in range(iters):
        assign = assign_tokens(x, centers)
        for j in range(k):
            members = x[assign == j]
            if len(members):
                centers[j] = members.mean(0)
    return centers.astype(np.float32)


def assign_tokens(x, centers, block=65536):
    out = np.empty(x.shape[0], np.int64)
    cn = (centers ** 2).sum(1)
    for s in range(0, x.shape[0], block):
        xb = x[s:s + block]
        d = cn[None, :] - 2.0 * xb @ centers.T
        out[s:s + block] = d.argmin(1)
    return out


# ---- 3. training ----------------------------------------------------------

def time_embedding_rows(expert, tau):
    """ActionExpert.time_embedding for a per-row tau (B,) -> (B, d): the
    same formula, batched."""
    half = expert.hidden_dim // 2
    fraction = torch.arange(half, dtype=torch.float32) / float(max(half - 1, 1))
    period = TIME_EMBEDDING_MIN_PERIOD * torch.pow(
        torch.tensor(TIME_EMBEDDING_MAX_PERIOD / TIME_EMBEDDING_MIN_PERIOD),
        fraction)
    angle = (2.0 * math.pi * tau).unsqueeze(1) / period.unsqueeze(0)
    emb = torch.cat([angle.sin(), angle.cos()], 1)
    if emb.size(1) < expert.hidden_dim:
        emb = torch.cat([emb, torch.zeros(emb.size(0), 1)], 1)
    return emb


def velocity_rows(model, x, tau, prefix):
    """ActionExpert.velocity with a per-row flow time tau (B,), or a
    per-token one (B, H_A) (training-time RTC's clean prefix at tau_i = 1).
    The per-row form is the recipe's path without RTC, kept as it was so
    that --rtc_max_delay_steps 0 trains exactly as before."""
    ae = model.action_expert
    cross_kv, key_mask, state_condition, reader_prefix = prefix
    if tau.dim() == 2:
        time_c = ae.time_mlp(time_embedding_rows(
            ae, tau.reshape(-1))).view(tau.size(0), tau.size(1), -1)
    else:
        time_c = ae.time_mlp(time_embedding_rows(ae, tau)).unsqueeze(1)
    h = ae.in_proj(x) + ae.pos_embed + time_c + state_condition
    for b, block in enumerate(ae.blocks):
        normed = block.ln1(h)
        h = h + block.self_attn(normed, normed, None)
        h = h + block.cross_attn.attend(block.ln2(h), cross_kv[b], key_mask)
        if ae.reader_index[b] >= 0:
            h = h + model.reader.update(ae.reader_index[b], h, reader_prefix)
        h = h + block.mlp(block.ln3(h))
    return ae.out_proj(ae.final_norm(h))


def prefix_delays(rows, max_delay_steps, g, no_prefix_fraction=None):
    """Training-time RTC's delay per flow-draw row, (rows,) int64; the
    (rows, H_A)-shaped test of which tokens are the clean prefix is
    `token < d`. no_prefix_fraction None: d uniform in 0..max_delay_steps
    (one draw from g per row, as the first recipe drew it). P in [0, 1):
    d = 0 with probability P, otherwise uniform in 1..max_delay_steps (a
    uniform and a delay per row from g)."""
    if no_prefix_fraction is None:
        return torch.randint(0, max_delay_steps + 1, (rows,), generator=g)
    none = torch.rand(rows, generator=g) < no_prefix_fraction
    delays = torch.randint(1, max_delay_steps + 1, (rows,), generator=g)
    return delays.masked_fill(none, 0)


def rtc_prefix_inputs(xt, tau, target, delays):
    """Training-time RTC (arXiv 2512.05964): each row's first d tokens are
    its ground-truth actions, clean at flow time 1; the rest stay noised at
    the row's tau. -> (x (B, H_A, A), per-token tau (B, H_A), the loss
    mask (B, H_A): 0 on the clean prefix, 1 elsewhere)."""
    horizon = xt.size(1)
    clean = torch.arange(horizon).unsqueeze(0) < delays.unsqueeze(1)
    x = torch.where(clean.unsqueeze(2), target, xt)
    tau_tokens = tau.unsqueeze(1).expand(-1, horizon).masked_fill(clean, 1.0)
    return x, tau_tokens, clean.logical_not().to(xt.dtype)


def rtc_row_weights(row_w, delays):
    """(B, H_A): row b's token r weighs row_w[r - delays[b]] (the weight of
    its place among the rows executed after the prefix), row_w[0] for
    r < delays[b] (the prefix, which the loss masks out anyway)."""
    horizon = row_w.numel()
    place = torch.arange(horizon).unsqueeze(0) - delays.unsqueeze(1)
    return row_w[place.clamp(min=0)]


def flow_loss(model, prefix, target, x0, tau, row_w, phys, delays=None,
              shift_row_weights=False):
    """The flow-matching loss of one draw batch: x_tau = (1 - tau) x0 +
    tau x1, target velocity x1 - x0, squared error on the physical dims,
    chunk row r weighted row_w[r]. delays (B,) (training-time RTC): row b's
    first delays[b] tokens are rtc_prefix_inputs' clean prefix and weigh 0;
    the denominator stays row_w's sum, so a noised token weighs what it
    weighs without RTC. shift_row_weights (with delays): token r of a row
    with delay d weighs row_w[r - d] instead, since a chunk served d steps
    late has its rows d, d + 1, ... executed where a synchronous one has
    0, 1, ... (rtc_row_weights). None is the recipe without RTC (its
    computation as before, bit for bit). -> (loss, the (B, H_A) token
    weights)."""
    xt = (1 - tau).view(-1, 1, 1) * x0 + tau.view(-1, 1, 1) * target
    token_w = row_w.expand(target.size(0), -1)
    if delays is not None:
        xt, tau, keep = rtc_prefix_inputs(xt, tau, target, delays)
        token_w = (rtc_row_weights(row_w, delays) if shift_row_weights
                   else row_w) * keep
    v = velocity_rows(model, xt, tau, prefix)
    err = ((v - (target - x0)) ** 2)[:, :, phys].mean(2)
    return (err * token_w).sum(1).mean() / row_w.sum(), token_w


def repeat_rows(tree, m):
    """Every tensor of a nested tuple/list repeated m times along rows."""
    if isinstance(tree, torch.Tensor):
        return tree.repeat(m, *([1] * (tree.dim() - 1)))
    return type(tree)(repeat_rows(x, m) for x in tree)


def vlm_pruned(vlm, images, view_present, text_tokens, state):
    """Vlm.forward without the columns no row may attend to (text padding,
    the absent view's patches and GC slots). Masked keys get zero attention
    weight and their own outputs are never read (cross-attention, reader
    and GC head all mask them), so for every kept token this is the same
    computation as the full sequence, at a fraction of the O(S^2) cost.
    Needs the same views present in every row. -> PrunedVlm."""
    b, d = images.size(0), vlm.c.vlm_hidden_dim
    patches = vlm.c.num_patches_per_view
    text = vlm.text_embed(text_tokens) + vlm.text_pos
    state_token = vlm.state_proj(state).unsqueeze(1)
    patch_tokens = vlm._embed_patches(images).reshape(b, -1, d)
    gc_tokens = (vlm.gc_queries.view(3, GC_SLOTS_PER_VIEW, d) +
                 vlm.view_embed.unsqueeze(1)).reshape(1, -1, d).expand(
                     b, 3 * GC_SLOTS_PER_VIEW, d)
    x = torch.cat([text, state_token, patch_tokens, gc_tokens], 1)
    text_mask = text_tokens.ne(TEXT_PAD)
    state_mask = torch.ones(b, 1, dtype=torch.bool)
    patch_mask = view_present.unsqueeze(2).expand(b, 3, patches).reshape(
        b, -1)
    gc_valid = view_present.unsqueeze(2).expand(
        b, 3, GC_SLOTS_PER_VIEW).reshape(b, -1)
    key_mask = torch.cat([text_mask, state_mask, patch_mask, gc_valid], 1)
    cols = key_mask.any(0).nonzero().squeeze(1)
    x, key_mask = x[:, cols], key_mask[:, cols]
    for block in vlm.blocks:
        x = block(x, key_mask)
    for block in vlm.gc_blocks:
        x = block(x, key_mask)
    x = vlm.final_norm(x)
    n_text = int((cols < text.size(1)).sum())
    n_patch, n_gc = int(patch_mask[0].sum()), int(gc_valid[0].sum())
    return PrunedVlm(x, key_mask, x.narrow(1, x.size(1) - n_gc, n_gc),
                     x[:, n_text], x.narrow(1, n_text + 1, n_patch))


@dataclasses.dataclass
class PrunedVlm:
    hidden: torch.Tensor  # (B, S', d): the kept tokens
    key_mask: torch.Tensor  # (B, S')
    gc_hidden: torch.Tensor  # (B, present views x GC slots, d)
    state_hidden: torch.Tensor  # (B, d): the state token
    patch_hidden: torch.Tensor  # (B, present views x patches, d)


def grid_embedding(cells, dim):
    """(cells**2, dim) 2-D sine-cosine embedding (MAE's) of the centres of
    a cells x cells grid over the image, row-major, in image coordinates in
    [0, 1]: the 8 x 8 patches and the 10 x 10 GC cells of one place get
    alike vectors. Unit RMS per entry."""
    centre = (torch.arange(cells, dtype=torch.float32) + 0.5) / cells
    row, col = torch.meshgrid(centre, centre, indexing="ij")
    n_freq = dim // 4
    freq = math.pi * torch.pow(2.0, torch.linspace(0.0, 3.0, n_freq))
    parts = []
    for coord in (row.reshape(-1), col.reshape(-1)):
        angle = coord.unsqueeze(1) * freq.unsqueeze(0)
        parts += [angle.sin(), angle.cos()]
    emb = torch.cat(parts, 1) * math.sqrt(2.0)
    return torch.cat([emb, torch.zeros(emb.size(0), dim - emb.size(1))], 1)


def init_model(config, seed, position_scale=0.0):
    """GcvlaPolicy for training. position_scale > 0: the patch positions
    and GC queries start as grid_embedding times it (plus the small random
    part), so attention can tell places apart from the first step."""
    torch.manual_seed(seed)
    model = GcvlaPolicy(config)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name in ("vlm.text_pos", "vlm.patch_pos", "vlm.view_embed",
                        "vlm.gc_queries", "reader.queries",
                        "action_expert.pos_embed"):
                p.copy_(0.02 * torch.randn(p.shape, generator=g))
        if position_scale > 0:
            d = config.vlm_hidden_dim
            grid = int(round(math.sqrt(config.num_patches_per_view)))
            model.vlm.patch_pos.add_(position_scale * grid_embedding(grid, d))
            views = model.vlm.gc_queries.size(0) // GC_GRID ** 2
            model.vlm.gc_queries.add_(position_scale * grid_embedding(
                GC_GRID, d).repeat(views, 1))  # every view's 10 x 10 slots
        # nn.Embedding's default N(0, 1) makes the text tokens ~8x the norm
        # of the patch tokens in the residual stream; GPT-style 0.02.
        model.vlm.text_embed.weight.copy_(
            0.02 * torch.randn(model.vlm.text_embed.weight.shape,
                               generator=g))
        for block in model.reader.blocks:  # a fresh reader is a no-op
            block.attn.out_proj.weight.zero_()
            block.attn.out_proj.bias.zero_()
    return model


def make_config(cfg, base, families, data, world="kinematic",
                rtc_max_delay_steps=0):
    """config.json dict with the demonstrations' normalization stats; with
    rtc_max_delay_steps > 0 its "rtc" section says the package was trained
    for training-time RTC up to that delay, and its name ends in -rtc."""
    phys = list(base.physical_dims)
    adim, sd = base.action_dim, base.state_dim
    st = data["state"].astype(np.float64)
    s_mean, s_std = st.mean(0), st.std(0)
    s_std[s_std < 1e-4] = 1.0
    ch = data["chunk"].reshape(-1, len(phys)).astype(np.float64)
    a_mean, a_std = ch.mean(0), ch.std(0)
    a_std[a_std < 1e-4] = 1.0
    action_mean = [0.0] * adim
    action_std = [1.0] * adim
    for j, d in enumerate(phys):
        action_mean[d], action_std[d] = float(a_mean[j]), float(a_std[j])
    state_mean = [0.0] * sd
    state_std = [1.0] * sd
    for j in range(min(sd, st.shape[1])):
        state_mean[j], state_std[j] = float(s_mean[j]), float(s_std[j])
    cfg = dict(cfg)
    # Stage 4 trains the GCRF; until then the package says it is not, and
    # the server serves an unset GCRF mode as off.
    cfg["gcrf"] = dict(cfg["gcrf"], trained=False)
    sim = "sim" if world == "kinematic" else world
    cfg["name"] = f"{base.name}-{sim}-{'-'.join(families)}"
    if rtc_max_delay_steps > 0:
        cfg["name"] += "-rtc"
        cfg["rtc"] = dict(base.rtc_settings, prefix_trained=True,
                          prefix_max_delay_steps=rtc_max_delay_steps)
    cfg["normalization"] = {"state_mean": state_mean, "state_std": state_std,
                            "action_mean": action_mean,
                            "action_std": action_std}
    return ModelConfig.from_json_dict(cfg)


# config.json fields in which --init_from's package may differ from
# --config: the trained package's name, normalization (the fine-tune keeps
# the package's), rtc section (the recipe's) and gcrf.trained.
INIT_FREE_FIELDS = ("name", "normalization", "rtc", "gcrf.trained")


def _flat_fields(d, prefix=""):
    """Nested config dict -> {"image.patch_size": 4, ...}."""
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat_fields(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def init_package(directory, base):
    """--init_from: reads and verifies the package and checks that its
    config is base's (the --config file with --patch_size applied) in every
    field but INIT_FREE_FIELDS. -> ModelPackage; ValueError naming the
    first field that differs (or the package's own problem)."""
    try:
        package = read_package(directory)
    except (OSError, ValueError) as e:  # PackageError, ConfigError
        raise ValueError(f"--init_from {directory}: {e}") from e
    ours = _flat_fields(base.to_json_dict())
    theirs = _flat_fields(package.config.to_json_dict())
    for key in sorted(set(ours) | set(theirs)):
        if any(key == f or key.startswith(f + ".") for f in INIT_FREE_FIELDS):
            continue
        if ours.get(key) != theirs.get(key):
            raise ValueError(
                f"--init_from {directory}: its config.json {key} is "
                f"{theirs.get(key, 'absent')!r}, --config gives "
                f"{ours.get(key, 'absent')!r}")
    return package


def with_normalization(config, other):
    """config with other's normalization stats (a fine-tune stays in the
    normalized space its initial weights were trained in)."""
    return dataclasses.replace(
        config, state_mean=list(other.state_mean),
        state_std=list(other.state_std),
        action_mean=list(other.action_mean),
        action_std=list(other.action_std))


def make_tensors(data, tasks, config, tokens):
    """Training tensors; actions normalized with the config's stats (the
    same numbers the server de-normalizes with)."""
    n = len(data["task"])
    s, sd = config.image_size, config.state_dim
    horizon, adim = config.action_horizon, config.action_dim
    phys = list(config.physical_dims)
    t = {}
    views = data["images"].shape[1]  # the world's, in slot order
    images = torch.zeros(n, 3, 3, s, s)
    images[:, :views] = torch.from_numpy(
        data["images"]).permute(0, 1, 4, 2, 3).float() / 127.5 - 1.0
    t["images"] = images
    vp = torch.zeros(n, 3, dtype=torch.bool)
    vp[:, :views] = True
    t["view_present"] = vp
    text_by_task = torch.tensor([tokenize(tk.instruction,
                                          config.max_text_tokens)
                                 for tk in tasks])
    t["text"] = text_by_task[torch.from_numpy(data["task"])]
    raw = data["state"]
    state = torch.zeros(n, sd)
    state[:, :min(sd, raw.shape[1])] = torch.from_numpy(raw[:, :sd])
    t["state"] = state
    a_mean = np.asarray(config.action_mean, np.float64)[phys]
    a_std = np.asarray(config.action_std, np.float64)[phys]
    x1 = torch.zeros(n, horizon, adim)
    x1[:, :, phys] = torch.from_numpy(
        ((data["chunk"] - a_mean) / a_std).astype(np.float32))
    t["x1"] = x1
    if "prefix_chunk" in data:  # --rtc_prefix_noise_m: (n, D, H_A, A)
        pc = data["prefix_chunk"]
        x1p = torch.zeros(n, pc.shape[1], horizon, adim)
        x1p[..., phys] = torch.from_numpy(
            ((pc - a_mean) / a_std).astype(np.float32))
        t["x1_prefix"] = x1p
    gc_target = torch.full((n, 3, GC_SLOTS_PER_VIEW), -100, dtype=torch.int64)
    gc_target[:, :views] = torch.from_numpy(tokens)
    t["gc_target"] = gc_target.reshape(n, 3 * GC_SLOTS_PER_VIEW)
    t["ground"] = torch.from_numpy(grounding_targets(
        data["target_mask"], config.patch_size))
    t["target_rel"] = torch.from_numpy(data["target_rel"] / REL_SCALE_M)
    t["n"] = n
    return t


def grounding_targets(mask, patch_size):
    """(n, V, S, S) pixel fractions of the instructed cube -> (n, V, P + 1):
    per view, a distribution over its P patches (row-major, as the patch
    embedding flattens them) and, last, "not in this view"."""
    n, v, s, _ = mask.shape
    g = s // patch_size
    cover = mask.reshape(n, v, g, patch_size, g, patch_size).mean(
        axis=(3, 5)).reshape(n, v, g * g)
    total = cover.sum(2, keepdims=True)
    out = np.concatenate([cover, (total == 0).astype(np.float32)], 2)
    return (out / np.maximum(out.sum(2, keepdims=True), 1e-12)).astype(
        np.float32)


class GroundingHeads(torch.nn.Module):
    """Training-only heads, not exported: the stand-in for the pretrained
    VLM the paper starts from. `patch` scores each image patch for "the
    instructed cube is here" (against a learned "not in this view"
    logit); `rel` reads the instructed cube's centre relative to the grasp
    point from the state token."""

    def __init__(self, d):
        super().__init__()
        self.patch = torch.nn.Linear(d, 1)
        self.absent = torch.nn.Parameter(torch.zeros(1))
        self.rel = torch.nn.Sequential(torch.nn.Linear(d, d),
                                       torch.nn.GELU(),
                                       torch.nn.Linear(d, 3))

    def losses(self, pv, ground, target_rel):
        """PrunedVlm, (B, V, P + 1) grounding_targets, (B, 3) relative
        position in REL_SCALE_M -> (patch cross-entropy, squared error)."""
        b, views = ground.shape[:2]
        ph = pv.patch_hidden.reshape(b, views, -1, pv.patch_hidden.size(-1))
        logits = torch.cat([self.patch(ph).squeeze(-1),
                            self.absent.expand(b, views, 1)], 2)
        loss_patch = -(ground * logits.log_softmax(2)).sum(2).mean()
        loss_rel = ((self.rel(pv.state_hidden) - target_rel) ** 2).mean()
        return loss_patch, loss_rel


def train_model(model, t, config, args, log_fn):
    """Flow matching + GC cross-entropy + the grounding losses; -> loss
    history [(flow, gc, ground, rel)] per step."""
    k = config.gc_codebook_size
    phys = list(config.physical_dims)
    for prm in model.gcrf.parameters():  # Stage 4's
        prm.requires_grad_(False)
    model.gc_head.codebook.requires_grad_(False)
    heads = GroundingHeads(config.vlm_hidden_dim)
    params = [q for q in model.parameters() if q.requires_grad]
    params += list(heads.parameters())
    opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=1e-4)
    warm = max(1, args.steps // 20)

    def lr_at(step):
        if step < warm:
            return args.lr * (step + 1) / warm
        prog = (step - warm) / max(1, args.steps - warm)
        return args.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * prog)))

    g = torch.Generator().manual_seed(args.seed + 2)
    # The delays draw from their own generator, so that x0, tau and the
    # batches are the same draws with and without training-time RTC.
    max_delay = getattr(args, "rtc_max_delay_steps", 0)
    g_delay = torch.Generator().manual_seed(args.seed + 3)
    no_prefix = getattr(args, "rtc_no_prefix_fraction", None)
    m = args.flow_samples
    # The rows the broker executes before replanning weigh 1, the rest
    # (never executed, only there for the chunk's shape) less.
    row_w = torch.full((config.action_horizon,),
                       float(getattr(args, "late_row_weight", 1.0)))
    row_w[:getattr(args, "executed_rows", config.action_horizon)] = 1.0
    n = t["n"]
    model.train()
    hist = []
    t_train = time.monotonic()
    perm, pos = torch.randperm(n, generator=g), 0
    for step in range(args.steps):
        if pos + args.batch > n:
            perm, pos = torch.randperm(n, generator=g), 0
        idx = perm[pos:pos + args.batch]
        pos += args.batch
        b = idx.numel()
        st_n = (t["state"][idx] - model.state_mean) / model.state_std
        pv = vlm_pruned(model.vlm, t["images"][idx], t["view_present"][idx],
                        t["text"][idx], st_n)
        hidden, key_mask, gc_hidden = pv.hidden, pv.key_mask, pv.gc_hidden
        loss_patch, loss_rel = heads.losses(pv, t["ground"][idx],
                                            t["target_rel"][idx])
        gc_valid = torch.ones(gc_hidden.shape[:2], dtype=torch.bool)
        logits = model.gc_head.proj(gc_hidden)
        loss_gc = F.cross_entropy(
            logits.reshape(-1, k),
            t["gc_target"][idx][:, :gc_hidden.size(1)].reshape(-1),
            ignore_index=-100)

        # The prefix (cross-attention K/V, reader K/V, state condition) is
        # projected once per observation and then repeated for its m flow
        # draws: row r of a draw batch is observation r % b.
        enabled = torch.ones(b, dtype=torch.bool)
        reader_prefix = model.reader.prepare(gc_hidden, gc_valid, enabled)
        prefix = repeat_rows(model.action_expert.prepare(
            hidden, key_mask, st_n, reader_prefix), m)
        target = repeat_rows(t["x1"][idx], m)
        x0 = torch.randn(target.shape, generator=g)
        # half the draws on the sampler's grid k / N, half uniform
        tau_u = torch.rand(b * m, generator=g)
        if getattr(args, "tau_dist", "uniform") == "low":
            tau_u = tau_u ** 2  # density ~ 1/sqrt(tau): more near the noise
        tau_grid = torch.randint(0, config.flow_steps, (b * m,),
                                 generator=g).float() / config.flow_steps
        tau = torch.where(torch.arange(b * m) % 2 == 0, tau_u, tau_grid)
        delays = (prefix_delays(b * m, max_delay, g_delay, no_prefix)
                  if max_delay > 0 else None)
        if delays is not None and "x1_prefix" in t:
            target = prefixed_targets(
                target, repeat_rows(t["x1_prefix"][idx], m), delays)
        loss_fm, _ = flow_loss(
            model, prefix, target, x0, tau, row_w, phys, delays,
            getattr(args, "rtc_shift_row_weights", False))
        loss = (loss_fm + args.gc_weight * loss_gc +
                args.ground_weight * loss_patch + args.rel_weight * loss_rel)
        for group in opt.param_groups:
            group["lr"] = lr_at(step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        hist.append((float(loss_fm), float(loss_gc), float(loss_patch),
                     float(loss_rel)))
        if step % 50 == 0 or step == args.steps - 1:
            w = np.mean(hist[-50:], 0)
            log_fn(f"step {step:5d}/{args.steps} flow {w[0]:.4f} gc_ce "
                   f"{w[1]:.4f} ground_ce {w[2]:.4f} rel {w[3]:.4f} "
                   f"lr {lr_at(step):.2e}"
                   f" ({(step + 1) / (time.monotonic() - t_train):.2f} it/s)")
    model.eval()
    return hist


# ---- 4. closed-loop evaluation in PyTorch -----------------------------------

def evaluate(model, config, tasks, states, seed, actions_per_chunk=5,
             gcrf_mode="router", max_steps=None):
    """Closed loop as gcvla-eval runs it against the server, with the
    PyTorch model in its place: render head + wrist_left at the model's
    size, the 8-entry state, the instruction; act() (x_0 from the server's
    default seed of (episode id, step)), the first actions_per_chunk rows
    of the chunk's [dx..gripper] columns, replan. All episodes of a task
    run as one batch. -> {task_id: [success per state]}."""
    results = {}
    phys = list(config.physical_dims)
    for task in tasks:
        specs = [EpisodeSpec(task, i, max_steps=max_steps, seed=seed)
                 for i in states]
        scenes = [task.initial_state(i, seed) for i in states]
        ids = [spec.episode_id for spec in specs]
        done = [False] * len(scenes)
        success = [False] * len(scenes)
        h_flow = [None] * len(scenes)
        limit = specs[0].step_limit if specs else 0
        tick, replan = 0, 0
        while tick < limit and not all(done):
            alive = [j for j in range(len(scenes)) if not done[j]]
            obs = [Observation(
                images={v: render.render_rgb(scenes[j], v, config.image_size)
                        for v in TRAIN_VIEWS},
                state=state_vector(scenes[j], config.state_dim),
                instruction=task.instruction,
                seed=default_seed(ids[j], replan), gcrf_mode=gcrf_mode,
                h_flow=h_flow[j]) for j in alive]
            out = model.act(build_batch(config, obs))
            chunk = out["action_chunk"][:, :, phys].numpy()
            for r, j in enumerate(alive):
                h_flow[j] = out["next_h_flow"][r].numpy()
            for k in range(actions_per_chunk):
                if tick + k >= limit:
                    break
                for r, j in enumerate(alive):
                    if done[j]:
                        continue
                    scenes[j].step(chunk[r, k])
                    if task.success(scenes[j]):
                        done[j] = success[j] = True
            tick += actions_per_chunk
            replan += 1
        results[task.task_id] = success
    return results


def parser():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="package directory to write")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--config", required=True,
                   help="config.json to start from (the shipped package: "
                   "models/configs/tiny.json)")
    p.add_argument("--patch_size", type=int, default=4,
                   help="image.patch_size of the trained package, replacing "
                   "the config's (tiny: 8); at 4 a 2-3 px cube in the head "
                   "view fills much of a patch; 0 keeps the config's")
    p.add_argument("--world", choices=("kinematic", "mujoco"),
                   default="kinematic",
                   help="where the demonstrations run (mujoco: three views, "
                   "gcvla_sim.mujoco_demos; evaluate with gcvla-eval "
                   "--world mujoco, not --eval_states)")
    p.add_argument("--families", default="reach",
                   help="task families to train on (comma-separated)")
    p.add_argument("--states_per_task", type=int, default=400)
    p.add_argument("--demo_seed", type=int, default=HELD_OUT_SEED)
    p.add_argument("--noise_m", type=float, default=0.02,
                   help="executed-action noise (std, metres) on odd episodes")
    p.add_argument("--gc_horizon", type=int, default=5,
                   help="ticks from the current to the future depth frame")
    p.add_argument("--steps", type=int, default=650)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--flow_samples", type=int, default=8,
                   help="(tau, x0) draws per observation per step")
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--tau_dist", choices=("low", "uniform"), default="low",
                   help="the non-grid half of the flow times: u**2 (more "
                   "weight near the noise, where only the observation "
                   "tells the chunk) or uniform")
    p.add_argument("--gc_weight", type=float, default=0.1)
    p.add_argument("--position_scale", type=float, default=0.6,
                   help="initial patch positions and GC queries: this times "
                   "a 2-D sine-cosine grid embedding (0: small random only)")
    p.add_argument("--ground_weight", type=float, default=0.3,
                   help="weight of the training-only patch grounding loss "
                   "(which patches show the instructed cube)")
    p.add_argument("--rel_weight", type=float, default=0.3,
                   help="weight of the training-only regression of the "
                   "instructed cube relative to the grasp point")
    p.add_argument("--keep_fraction", type=float, default=0.35,
                   help="fraction of demonstration ticks kept (rendered): "
                   "more scenes for the same rendering time")
    p.add_argument("--executed_rows", type=int, default=5,
                   help="chunk rows executed per replan (gcvla-eval's "
                   "--actions_per_chunk): flow loss weight 1")
    p.add_argument("--late_row_weight", type=float, default=0.25,
                   help="flow loss weight of the later chunk rows")
    p.add_argument("--rtc_max_delay_steps", type=int, default=0,
                   help="training-time RTC (arXiv 2512.05964): per flow "
                   "draw a delay d uniform in 0..this; the first d chunk "
                   "rows go in clean (their ground truth at flow time 1) "
                   "and out of the flow loss; the package's config says "
                   "rtc.prefix_trained with this as prefix_max_delay_steps "
                   "(0: off, today's training exactly; at most H_A - 1)")
    p.add_argument("--rtc_no_prefix_fraction", type=float, default=None,
                   help="with --rtc_max_delay_steps D: a flow draw has no "
                   "prefix (d = 0) with this probability, otherwise d "
                   "uniform in 1..D (unset: d uniform in 0..D; in [0, 1))")
    p.add_argument("--rtc_prefix_noise_m", type=float, default=0.0,
                   help="with --rtc_max_delay_steps D: a draw with d > 0 "
                   "learns from a chunk whose first d actions (its clean "
                   "prefix) are the expert's plus N(0, (u * this)^2) on dx "
                   "dy dz, u uniform in [0, 1], and whose rows d.. are the "
                   "expert's roll-out after them (prefix_chunks; 0: the "
                   "expert's own chunk, the first recipe; kinematic only)")
    p.add_argument("--rtc_prefix_scale_min", type=float, default=1.0,
                   help="with --rtc_prefix_noise_m: the prefix's expert "
                   "actions are first scaled by c uniform in [this, 1] per "
                   "chunk, so the action expert also sees slow prefixes, "
                   "as a policy's later rows often are (1: no scaling)")
    p.add_argument("--rtc_shift_row_weights", action="store_true",
                   help="with --rtc_max_delay_steps D: a draw with delay d "
                   "weighs its chunk row r as the recipe weighs row r - d "
                   "(--executed_rows and --late_row_weight), since with d "
                   "actions of the previous chunk still to run the robot "
                   "executes rows d .. d + executed_rows - 1 of this one "
                   "(unset: row r weighs as row r, the first recipe)")
    p.add_argument("--init_from", default=None,
                   help="fine-tune: start from this package's weights (its "
                   "config must be --config's but for name, normalization, "
                   "rtc and gcrf.trained; its normalization and GC "
                   "codebook are kept) instead of the recipe's "
                   "initialization, for --steps steps")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval_states", type=int, default=0,
                   help="after training, evaluate in PyTorch on this many "
                   "initial states of --eval_seed (0: skip)")
    p.add_argument("--eval_seed", type=int, default=3000)
    p.add_argument("--eval_gcrf_modes", default="off,router")
    return p


def main(argv=None):
    p = parser()
    args = p.parse_args(argv)
    if PROTOCOL_SEED in (args.demo_seed, args.eval_seed):
        p.error("seed 1000 is the evaluation cohort")
    for name in ("states_per_task", "steps", "batch", "flow_samples",
                 "threads"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be >= 1")
    if not 0.0 < args.keep_fraction <= 1.0:
        p.error("--keep_fraction must be in (0, 1]")
    if args.rtc_max_delay_steps < 0:
        p.error(f"--rtc_max_delay_steps must be >= 0, got "
                f"{args.rtc_max_delay_steps}")
    if args.rtc_no_prefix_fraction is not None:
        if args.rtc_max_delay_steps == 0:
            p.error("--rtc_no_prefix_fraction needs --rtc_max_delay_steps "
                    ">= 1")
        if not 0.0 <= args.rtc_no_prefix_fraction < 1.0:
            p.error(f"--rtc_no_prefix_fraction must be in [0, 1), got "
                    f"{args.rtc_no_prefix_fraction}")
    if args.rtc_shift_row_weights and args.rtc_max_delay_steps < 1:
        p.error("--rtc_shift_row_weights needs --rtc_max_delay_steps >= 1")
    if args.rtc_prefix_scale_min != 1.0:
        if args.rtc_prefix_noise_m == 0.0:
            p.error("--rtc_prefix_scale_min needs --rtc_prefix_noise_m")
        if not 0.0 <= args.rtc_prefix_scale_min <= 1.0:
            p.error(f"--rtc_prefix_scale_min must be in [0, 1], got "
                    f"{args.rtc_prefix_scale_min}")
    if args.rtc_prefix_noise_m != 0.0:
        if args.rtc_max_delay_steps == 0:
            p.error("--rtc_prefix_noise_m needs --rtc_max_delay_steps >= 1")
        if not 0.0 < args.rtc_prefix_noise_m <= S.MAX_STEP_M:
            p.error(f"--rtc_prefix_noise_m must be in (0, {S.MAX_STEP_M}] "
                    f"m, got {args.rtc_prefix_noise_m}")
        if args.world != "kinematic":
            p.error("--rtc_prefix_noise_m needs --world kinematic")
    if args.world == "mujoco" and args.eval_states:
        p.error("--eval_states runs the kinematic world; evaluate a mujoco "
                "package with gcvla-eval --world mujoco")
    t0 = time.monotonic()

    def log_fn(msg):
        log(msg, t0)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)

    with open(args.config, encoding="utf-8") as f:
        cfg = json.load(f)
    if args.patch_size:
        cfg["image"]["patch_size"] = args.patch_size
    base = ModelConfig.from_json_dict(cfg)
    if args.rtc_max_delay_steps > base.action_horizon - 1:
        p.error(f"--rtc_max_delay_steps {args.rtc_max_delay_steps} leaves "
                f"no chunk row to learn: at most H_A - 1 = "
                f"{base.action_horizon - 1}")
    init = None
    if args.init_from:
        try:
            init = init_package(args.init_from, base)
        except ValueError as e:
            p.error(str(e))
    families = args.families.split(",")
    tasks = [t for t in all_tasks() if t.family in families]

    if args.world == "mujoco":
        from .mujoco_demos import collect as collect_demos
        data = collect_demos(tasks, args.states_per_task, args.demo_seed,
                             base.image_size, base.action_horizon,
                             args.gc_horizon, args.noise_m, rng, t0,
                             args.keep_fraction, log=log_fn)
    else:
        prefix = None
        if args.rtc_prefix_noise_m > 0:  # a generator of its own
            prefix = (args.rtc_max_delay_steps, args.rtc_prefix_noise_m,
                      np.random.default_rng([args.seed, 26]),
                      args.rtc_prefix_scale_min)
        data = collect(tasks, args.states_per_task, args.demo_seed,
                       base.image_size, base.action_horizon, args.gc_horizon,
                       args.noise_m, rng, t0, args.keep_fraction, prefix)
    n = len(data["task"])
    log_fn(f"dataset: {data['episodes']} episodes, {n} ticks")
    config = make_config(cfg, base, families, data, args.world,
                         args.rtc_max_delay_steps)
    if init is not None:
        config = with_normalization(config, init.config)

    # GC codebook and tokens
    k, kd = config.gc_codebook_size, config.gc_codebook_dim
    feats = data["gc"].reshape(-1, GC_SUB * GC_SUB)
    sub = feats[rng.choice(len(feats), min(len(feats), 100000),
                           replace=False)]
    centers = kmeans(sub, k, 15, rng)
    if init is not None:  # the package's codebook defines its GC tokens
        codebook = init.tensors["gc_head.codebook"].astype(np.float64)
        if codebook.shape != centers.shape:
            p.error(f"--init_from {args.init_from}: gc_head.codebook has "
                    f"shape {list(codebook.shape)}, the recipe's GC "
                    f"features need {list(centers.shape)}")
        centers = codebook
    tokens = assign_tokens(feats, centers).reshape(n, data["gc"].shape[1],
                                                   GC_SLOTS_PER_VIEW)
    counts = np.bincount(tokens.ravel(), minlength=k)
    log_fn(f"codebook: k={k}, most common token "
           f"{counts.max() / counts.sum():.1%} of cells, "
           f"{int((counts > 0).sum())} used")
    tensors = make_tensors(data, tasks, config, tokens)
    del data

    model = init_model(config, args.seed, args.position_scale)
    if init is not None:
        model.load_package_tensors(dict(init.tensors))
        log_fn(f"fine-tuning from {args.init_from} ({init.fingerprint})")
    with torch.no_grad():
        model.gc_head.codebook.copy_(torch.from_numpy(centers[:, :kd]))
    t_train = time.monotonic()
    hist = train_model(model, tensors, config, args, log_fn)
    train_s = time.monotonic() - t_train

    state_dict = {kk: vv.detach().clone() for kk, vv in
                  model.state_dict().items()}
    fingerprint = export_package(state_dict, config, args.out)
    tail = np.mean(hist[-100:], 0)
    meta = {
        "recipe": "gcvla_sim.train", "argv": sys.argv[1:] if argv is None
        else list(argv), "args": vars(args),
        "tasks": [t.task_id for t in tasks], "demo_seed": args.demo_seed,
        "world": args.world,
        "dataset_ticks": n, "fingerprint": fingerprint,
        "final_flow_loss": float(tail[0]), "final_gc_ce": float(tail[1]),
        "final_ground_ce": float(tail[2]), "final_rel_mse": float(tail[3]),
        "first_flow_loss": hist[0][0], "first_gc_ce": hist[0][1],
        "train_s": round(train_s, 1),
        "torch": torch.__version__,
    }
    if init is not None:
        meta["init_from"] = {"package": args.init_from,
                             "fingerprint": init.fingerprint}
    log_fn(f"wrote {args.out} fingerprint {fingerprint}")
    if args.eval_states:
        meta["eval"] = {"seed": args.eval_seed, "states": args.eval_states}
        for mode in args.eval_gcrf_modes.split(","):
            res = evaluate(model, config, tasks, range(args.eval_states),
                           args.eval_seed, gcrf_mode=mode)
            meta["eval"][mode] = {tid: [int(sum(s)), len(s)]
                                  for tid, s in res.items()}
            for tid, s in res.items():
                log_fn(f"eval gcrf {mode} {tid} (seed {args.eval_seed}): "
                       f"{sum(s)}/{len(s)}")
    meta["total_s"] = round(time.monotonic() - t0, 1)
    with open(os.path.join(os.path.dirname(os.path.abspath(args.out)),
                           os.path.basename(os.path.abspath(args.out)) +
                           ".train_meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    print(json.dumps(meta, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
