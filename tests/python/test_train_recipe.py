"""gcvla_sim.train: the scripted-expert training recipe (issue #16 item 3).

Its parts (demonstration rows, tick sampling, repeated prefixes) and a
miniature end-to-end run: a few demos, a few steps, an exported package
that verifies, loads in the reference and is the same package when run
again with the same seed."""

import json
import os
import subprocess

import numpy as np
import pytest
import torch

import gcvla_ref
import gcvla_sim.render
import gcvla_sim.scene
from gcvla_ref.config import ModelConfig
from gcvla_sim import HELD_OUT_SEED, expert_action, get_task
from gcvla_sim import train
from gcvla_testing.fixtures import REPO

TINY = os.path.join(REPO, "models/configs/tiny.json")


def tiny_config():
    with open(TINY, encoding="utf-8") as f:
        return ModelConfig.from_json_dict(json.load(f))


def vlm_inputs(instructions, g):
    """Random views (head and wrist_left present), the instructions'
    tokens and random states, one row per instruction, drawn from g."""
    b = len(instructions)
    images = torch.rand(b, 3, 3, 32, 32, generator=g) * 2 - 1
    present = torch.tensor([[True, True, False]] * b)
    text = torch.tensor([gcvla_ref.tokenize(s, 32) for s in instructions])
    state = torch.randn(b, 8, generator=g)
    return images, present, text, state


def test_demo_row_is_the_experts_next_actions_and_leaves_the_scene():
    task = get_task("tabletop/reach_red_cube")
    scene = task.initial_state(0, HELD_OUT_SEED)
    before = json.dumps(scene.to_dict(), sort_keys=True)
    row = train._demo_row(task, scene, 32, 10, 5)
    assert json.dumps(scene.to_dict(), sort_keys=True) == before
    sim = scene.copy()
    for k in range(10):
        a = expert_action(task, sim)
        np.testing.assert_array_equal(row["chunk"][k], a)
        sim.step(a)
    assert row["images"].shape == (2, 32, 32, 3)
    assert row["gc"].shape == (2, 100, 16)
    # The arm moves in the next 5 ticks, so some cell's depth changes.
    assert np.abs(row["gc"]).max() > 0.01


def test_demo_row_grounding_targets_are_the_instructed_cube():
    """target_mask is what each view shows of the instructed cube (its
    pixels have the cube's colour) and target_rel is the cube's centre
    from the grasp point."""
    task = get_task("clutter/reach_yellow_cube")
    scene = task.initial_state(0, HELD_OUT_SEED)
    row = train._demo_row(task, scene, 32, 10, 5)
    mask = row["target_mask"]
    assert mask.shape == (2, 32, 32) and mask.dtype == np.float32
    assert 0.0 <= mask.min() and mask.max() <= 1.0
    head = mask[0]
    assert head.sum() > 0  # the head camera sees the whole table
    full = head == 1.0
    assert full.any()
    rgb = row["images"][0][full].astype(float)
    # yellow: red and green high, blue low (shaded)
    assert (rgb[:, 0] > 2 * rgb[:, 2]).all() and (rgb[:, 1] > 2 * rgb[:, 2]).all()
    # Another cube's mask is elsewhere.
    other = gcvla_sim.render.render_mask(scene, "head", 32, "red")
    assert other.sum() > 0 and (other * head).sum() == 0
    with pytest.raises(KeyError, match="no cube 'green'"):
        gcvla_sim.render.render_mask(scene, "head", 32, "green")
    box = gcvla_sim.render.cube_box_index(scene, "yellow")
    centers, _, _, colors = gcvla_sim.render.scene_boxes(scene)
    np.testing.assert_array_equal(centers[box],
                                  scene.cube("yellow").position)
    np.testing.assert_array_equal(colors[box],
                                  gcvla_sim.scene.COLORS["yellow"])
    np.testing.assert_allclose(
        row["target_rel"], scene.cube("yellow").position -
        scene.effector.position, atol=1e-6)


def test_grounding_targets_are_a_distribution_over_patches_or_absent():
    mask = np.zeros((2, 2, 32, 32), np.float32)
    mask[0, 0, 0:2, 0:4] = 1.0  # patch (0, 0) at patch size 4
    mask[0, 0, 4:6, 4:8] = 0.5  # patch (1, 1): half as much
    targets = train.grounding_targets(mask, 4)
    assert targets.shape == (2, 2, 65)
    np.testing.assert_allclose(targets.sum(2), 1.0, rtol=1e-6)
    np.testing.assert_allclose(targets[0, 0, [0, 9]], [2 / 3, 1 / 3],
                               rtol=1e-6)
    assert targets[0, 0, 64] == 0.0
    # not in the view: all on "absent"
    assert targets[0, 1, 64] == targets[1, 0, 64] == 1.0


def test_grid_embedding_is_alike_for_one_place_on_both_grids():
    """A patch centre and the nearest GC cell centre get closer vectors
    than cells far apart: attention can match a GC slot to its patches."""
    patches, cells = train.grid_embedding(8, 64), train.grid_embedding(10, 64)
    assert patches.shape == (64, 64) and cells.shape == (100, 64)
    np.testing.assert_allclose(float(patches.pow(2).mean()), 1.0, rtol=1e-5)
    same = float(patches[0] @ cells[0])  # both at the top-left corner
    far = float(patches[0] @ cells[99])  # bottom-right
    assert same > 0.8 * 64 and far < 0.2 * 64
    model = train.init_model(tiny_config(), 0, position_scale=0.3)
    grid = int(np.sqrt(model.vlm.patch_pos.size(0)))
    torch.testing.assert_close(
        model.vlm.patch_pos, 0.3 * train.grid_embedding(grid, 64),
        atol=0.1, rtol=0)


def test_grounding_heads_losses_train_toward_the_targets():
    """The training-only heads' losses are finite and fall when fitted to a
    fixed batch (their gradients reach the VLM)."""
    config = tiny_config()
    model = train.init_model(config, 0)
    heads = train.GroundingHeads(config.vlm_hidden_dim)
    g = torch.Generator().manual_seed(3)
    b = 4
    images, present, text, state = vlm_inputs(["reach the red cube"] * b, g)
    p = config.num_patches_per_view
    ground = torch.zeros(b, 2, p + 1)
    ground[:, 0, 3] = 1.0
    ground[:, 1, p] = 1.0
    rel = torch.randn(b, 3, generator=g)
    params = list(model.vlm.parameters()) + list(heads.parameters())
    opt = torch.optim.Adam(params, lr=3e-3)
    first = None
    for _ in range(30):
        pv = train.vlm_pruned(model.vlm, images, present, text, state)
        loss_patch, loss_rel = heads.losses(pv, ground, rel)
        loss = loss_patch + loss_rel
        assert torch.isfinite(loss)
        first = first if first is not None else (float(loss_patch),
                                                 float(loss_rel))
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss_patch) < 0.5 * first[0]
    assert float(loss_rel) < 0.5 * first[1]


def test_collect_keeps_a_fraction_of_ticks_and_every_episode():
    task = get_task("tabletop/reach_red_cube")
    rng = np.random.default_rng(0)
    every = train.collect([task], 4, HELD_OUT_SEED, 32, 10, 5, 0.0, rng, 0.0)
    rng = np.random.default_rng(0)
    some = train.collect([task], 4, HELD_OUT_SEED, 32, 10, 5, 0.0, rng, 0.0,
                         keep_fraction=0.3)
    assert every["episodes"] == some["episodes"] == 4
    assert 0 < len(some["task"]) < len(every["task"])
    # Kept rows are rows of the same noise-free episodes.
    for chunk in some["chunk"]:
        assert any(np.array_equal(chunk, c) for c in every["chunk"])


def test_repeat_rows_repeats_every_tensor_of_a_prefix():
    a, b = torch.arange(6.0).view(2, 3), torch.ones(2, 1, 4)
    out = train.repeat_rows(([(a, b)], a, (b, [a])), 3)
    assert out[0][0][0].shape == (6, 3) and out[0][0][1].shape == (6, 1, 4)
    torch.testing.assert_close(out[1][4], a[0])  # row r is row r % 2
    torch.testing.assert_close(out[2][1][0][5], a[1])


def run_recipe(out, seed=0, extra=()):
    return train.main([
        "--config", TINY, "--out", out, "--seed", str(seed),
        "--states_per_task", "2",
        "--keep_fraction", "0.5", "--steps", "3", "--batch", "2",
        "--flow_samples", "2", "--threads", "1", "--eval_states", "1"] +
        list(extra))


def assert_model_tool_verifies(package_dir, fingerprint):
    """`gcvla-model verify` (when GCVLA_MODEL_BINARY is set) accepts the
    package and reports this fingerprint."""
    model_binary = os.environ.get("GCVLA_MODEL_BINARY")
    if model_binary:
        verify = subprocess.run([model_binary, "verify", package_dir],
                                capture_output=True, timeout=120)
        assert verify.returncode == 0, verify.stderr
        assert fingerprint.encode() in verify.stdout


@pytest.fixture(scope="module")
def recipe_packages(tmp_path_factory):
    root = tmp_path_factory.mktemp("recipe")
    first, second = str(root / "a"), str(root / "b")
    assert run_recipe(first) == 0
    assert run_recipe(second) == 0
    return first, second


def test_recipe_exports_a_package_the_reference_and_model_tool_load(
        recipe_packages):
    out, _ = recipe_packages
    with open(out + ".train_meta.json", encoding="utf-8") as f:
        meta = json.load(f)
    assert meta["demo_seed"] == HELD_OUT_SEED
    assert meta["tasks"] == ["tabletop/reach_red_cube",
                             "clutter/reach_yellow_cube"]
    assert set(meta["eval"]) >= {"off", "router"}
    _, package = gcvla_ref.load_policy(out)
    assert package.config.name == "tiny-sim-reach"
    assert package.config.image_size == tiny_config().image_size
    assert package.config.patch_size == 4  # the recipe's, not tiny's 8
    assert meta["fingerprint"].startswith("sha256:")
    assert_model_tool_verifies(out, meta["fingerprint"])


def test_recipe_is_reproducible_for_a_seed(recipe_packages):
    first, second = recipe_packages
    fingerprints = []
    for out in (first, second):
        with open(out + ".train_meta.json", encoding="utf-8") as f:
            fingerprints.append(json.load(f)["fingerprint"])
    # Same machine, same process, one thread: the same package.
    assert fingerprints[0] == fingerprints[1]


@pytest.mark.parametrize("flags,named", [
    (["--demo_seed", "1000"], "evaluation cohort"),
    (["--eval_seed", "1000"], "evaluation cohort"),
    (["--steps", "0"], "--steps"),
    (["--flow_samples", "0"], "--flow_samples"),
    (["--keep_fraction", "0"], "--keep_fraction"),
    (["--keep_fraction", "1.5"], "--keep_fraction"),
    (["--rtc_max_delay_steps", "-1"], "--rtc_max_delay_steps must be >= 0, "
     "got -1"),
    (["--rtc_max_delay_steps", "10"], "--rtc_max_delay_steps 10 leaves no "
     "chunk row to learn: at most H_A - 1 = 9"),
    (["--rtc_no_prefix_fraction", "0.5"], "--rtc_no_prefix_fraction needs "
     "--rtc_max_delay_steps >= 1"),
    (["--rtc_max_delay_steps", "4", "--rtc_no_prefix_fraction", "1"],
     "--rtc_no_prefix_fraction must be in [0, 1), got 1.0"),
    (["--rtc_max_delay_steps", "4", "--rtc_no_prefix_fraction", "-0.1"],
     "--rtc_no_prefix_fraction must be in [0, 1), got -0.1"),
    (["--rtc_max_delay_steps", "4", "--rtc_no_prefix_fraction", "nan"],
     "--rtc_no_prefix_fraction must be in [0, 1), got nan"),
    # the shipped package has patch size 4; --patch_size 8 is tiny's
    (["--init_from", os.path.join(REPO, "sim/packages/tiny-sim-reach"),
      "--patch_size", "8"], "/sim/packages/tiny-sim-reach: its config.json "
     "image.patch_size is 4, --config gives 8"),
    (["--init_from", "/nonexistent/pkg"], "--init_from /nonexistent/pkg: "),
    (["--rtc_shift_row_weights"], "--rtc_shift_row_weights needs "
     "--rtc_max_delay_steps >= 1"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_scale_min", "0.5"],
     "--rtc_prefix_scale_min needs --rtc_prefix_noise_m"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_noise_m", "0.03",
      "--rtc_prefix_scale_min", "-0.5"],
     "--rtc_prefix_scale_min must be in [0, 1], got -0.5"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_noise_m", "0.03",
      "--rtc_prefix_scale_min", "nan"],
     "--rtc_prefix_scale_min must be in [0, 1], got nan"),
    (["--rtc_prefix_noise_m", "0.02"], "--rtc_prefix_noise_m needs "
     "--rtc_max_delay_steps >= 1"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_noise_m", "-0.01"],
     "--rtc_prefix_noise_m must be in (0, 0.04] m, got -0.01"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_noise_m", "inf"],
     "--rtc_prefix_noise_m must be in (0, 0.04] m, got inf"),
    (["--rtc_max_delay_steps", "4", "--rtc_prefix_noise_m", "0.02",
      "--world", "mujoco"], "--rtc_prefix_noise_m needs --world kinematic"),
])
def test_recipe_refuses_bad_flags_naming_them(tmp_path, capsys, flags,
                                              named):
    with pytest.raises(SystemExit):
        train.main(["--config", TINY, "--out", str(tmp_path / "p")] + flags)
    assert named in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


def test_pruned_vlm_equals_the_full_forward_on_every_kept_token():
    """vlm_pruned drops the columns no row may attend to (text padding, the
    absent view's patches and GC slots); every token it keeps must come
    out as in Vlm.forward on the whole sequence."""
    config = tiny_config()
    model = train.init_model(config, 0)
    g = torch.Generator().manual_seed(1)
    images, present, text, state = vlm_inputs(
        ["reach the red cube", "touch the yellow cube", "reach"], g)
    with torch.no_grad():
        full, full_mask, full_gc, full_gc_valid = model.vlm(
            images, present, text, state)
        out = train.vlm_pruned(model.vlm, images, present, text, state)
    pruned, pruned_mask, pruned_gc = out.hidden, out.key_mask, out.gc_hidden
    kept = full_mask.any(0)
    assert pruned.size(1) == int(kept.sum()) < full.size(1)
    torch.testing.assert_close(pruned, full[:, kept], atol=1e-5, rtol=0)
    torch.testing.assert_close(pruned_mask, full_mask[:, kept])
    torch.testing.assert_close(pruned_gc, full_gc[:, full_gc_valid[0]],
                               atol=1e-5, rtol=0)
    # the full sequence: 32 text tokens, the state token, 3 views' patches
    p = config.num_patches_per_view
    torch.testing.assert_close(out.state_hidden, full[:, 32], atol=1e-5,
                               rtol=0)
    torch.testing.assert_close(out.patch_hidden, full[:, 33:33 + 2 * p],
                               atol=1e-5, rtol=0)


def test_per_row_velocity_equals_the_served_velocity_at_each_flow_time():
    """The training loss's velocity (one flow time per row) is the
    sampler's ActionExpert.velocity (one flow time per call)."""
    config = tiny_config()
    model = train.init_model(config, 0)
    with torch.no_grad():  # a non-trivial reader (a fresh one is a no-op)
        for block in model.reader.blocks:
            block.attn.out_proj.weight.normal_(0, 0.1)
    g = torch.Generator().manual_seed(2)
    b = 2
    images, present, text, state = vlm_inputs(["reach the red cube"] * b, g)
    x = torch.randn(b, config.action_horizon, config.action_dim, generator=g)
    with torch.no_grad():
        out = train.vlm_pruned(model.vlm, images, present, text, state)
        hidden, key_mask, gc_hidden = out.hidden, out.key_mask, out.gc_hidden
        gc_valid = torch.ones(gc_hidden.shape[:2], dtype=torch.bool)
        reader_prefix = model.reader.prepare(
            gc_hidden, gc_valid, torch.ones(b, dtype=torch.bool))
        prefix = model.action_expert.prepare(hidden, key_mask, state,
                                             reader_prefix)
        for tau in (0.0, 0.3, 0.9):
            served = model.action_expert.velocity(x, tau, prefix,
                                                  model.reader)
            rows = train.velocity_rows(model, x, torch.full((b,), tau),
                                       prefix)
            torch.testing.assert_close(rows, served, atol=1e-5, rtol=0)


SHIPPED = os.path.join(REPO, "sim/packages/tiny-sim-reach")


def test_shipped_package_is_the_recipes_default_run():
    """sim/packages/tiny-sim-reach is what `python -m gcvla_sim.train
    --config models/configs/tiny.json --out DIR --seed 0 --eval_states 50`
    wrote: its record's arguments are the recipe's defaults today (so the
    one command still makes it), and its fingerprint is the one the record
    and gcvla-model verify report."""
    with open(SHIPPED + ".train_meta.json", encoding="utf-8") as f:
        meta = json.load(f)
    defaults = vars(train.parser().parse_args(["--config", TINY, "--out",
                                                "x"]))
    recorded = dict(meta["args"])
    for name in ("out", "eval_states", "eval_gcrf_modes"):  # not training
        recorded.pop(name)
        defaults.pop(name)
    # trained before these flags existed; their defaults are that training
    for name, default in (("rtc_max_delay_steps", 0),
                          ("rtc_no_prefix_fraction", None),
                          ("rtc_prefix_noise_m", 0.0),
                          ("rtc_prefix_scale_min", 1.0),
                          ("rtc_shift_row_weights", False),
                          ("init_from", None)):
        recorded.setdefault(name, default)
        assert defaults[name] == default
    # the config by its place in the checkout it was trained in
    tail = os.path.join("models", "configs", "tiny.json")
    assert recorded.pop("config").endswith(tail)
    assert defaults.pop("config") == os.path.join(REPO, tail)
    assert recorded == defaults
    _, package = gcvla_ref.load_policy(SHIPPED)
    assert package.config.name == "tiny-sim-reach"
    assert_model_tool_verifies(SHIPPED, meta["fingerprint"])


# ---- training-time RTC (--rtc_max_delay_steps; issue #26) -----------------

def flow_batch(seed=4, rows=6):
    """A trained-shape draw batch: the model, its prefix for `rows`
    observations, normalized targets, x0, per-row tau and the recipe's row
    weights (5 executed rows at 1, the rest at 0.25)."""
    config = tiny_config()
    model = train.init_model(config, 0)
    g = torch.Generator().manual_seed(seed)
    images, present, text, state = vlm_inputs(["reach the red cube"] * rows,
                                              g)
    with torch.no_grad():
        out = train.vlm_pruned(model.vlm, images, present, text, state)
        gc_valid = torch.ones(out.gc_hidden.shape[:2], dtype=torch.bool)
        reader_prefix = model.reader.prepare(
            out.gc_hidden, gc_valid, torch.ones(rows, dtype=torch.bool))
        prefix = model.action_expert.prepare(out.hidden, out.key_mask, state,
                                             reader_prefix)
    shape = (rows, config.action_horizon, config.action_dim)
    phys = list(config.physical_dims)
    target = torch.zeros(shape)
    target[:, :, phys] = torch.randn(rows, shape[1], len(phys), generator=g)
    x0 = torch.randn(shape, generator=g)
    tau = torch.rand(rows, generator=g)
    row_w = torch.full((config.action_horizon,), 0.25)
    row_w[:5] = 1.0
    return model, prefix, target, x0, tau, row_w, phys


def test_flow_loss_without_rtc_is_the_recipes_loss_before_it_bit_for_bit():
    """--rtc_max_delay_steps 0 (delays None) computes the flow loss the
    recipe computed before training-time RTC existed, written out here as
    it was: the same number, bit for bit, for a fixed-seed batch."""
    model, prefix, target, x0, tau, row_w, phys = flow_batch()
    with torch.no_grad():
        loss, token_w = train.flow_loss(model, prefix, target, x0, tau,
                                        row_w, phys)
        xt = (1 - tau).view(-1, 1, 1) * x0 + tau.view(-1, 1, 1) * target
        ae = model.action_expert
        cross_kv, key_mask, state_condition, reader_prefix = prefix
        time_c = ae.time_mlp(train.time_embedding_rows(ae, tau)).unsqueeze(1)
        h = ae.in_proj(xt) + ae.pos_embed + time_c + state_condition
        for b, block in enumerate(ae.blocks):
            normed = block.ln1(h)
            h = h + block.self_attn(normed, normed, None)
            h = h + block.cross_attn.attend(block.ln2(h), cross_kv[b],
                                            key_mask)
            if ae.reader_index[b] >= 0:
                h = h + model.reader.update(ae.reader_index[b], h,
                                            reader_prefix)
            h = h + block.mlp(block.ln3(h))
        v = ae.out_proj(ae.final_norm(h))
        err = ((v - (target - x0)) ** 2)[:, :, phys].mean(2)
        before = (err * row_w).sum(1).mean() / row_w.sum()
    assert torch.equal(loss, before)
    assert torch.equal(token_w, row_w.expand(6, -1))


def test_rtc_prefix_inputs_are_the_ground_truth_clean_at_tau_one():
    """Row b's first d_b tokens are its target at flow time 1; the others
    keep their noised x_tau at the row's tau."""
    _, _, target, x0, tau, _, _ = flow_batch()
    xt = (1 - tau).view(-1, 1, 1) * x0 + tau.view(-1, 1, 1) * target
    delays = torch.tensor([0, 1, 2, 3, 4, 9])
    x, tau_tokens, keep = train.rtc_prefix_inputs(xt, tau, target, delays)
    assert tau_tokens.shape == keep.shape == (6, 10)
    for b, d in enumerate(delays.tolist()):
        assert torch.equal(x[b, :d], target[b, :d])
        assert torch.equal(x[b, d:], xt[b, d:])
        assert (tau_tokens[b, :d] == 1.0).all()
        assert (tau_tokens[b, d:] == tau[b]).all()
        assert keep[b].tolist() == [0.0] * d + [1.0] * (10 - d)


def test_rtc_flow_loss_leaves_out_exactly_the_first_d_tokens():
    """The clean prefix is given, not learned: the first d tokens weigh 0
    (x0 there does not enter the loss at all), token d onwards weighs what
    it weighs without RTC; and the prefix's ground truth is an input (the
    loss depends on it through the clean tokens)."""
    model, prefix, target, x0, tau, row_w, phys = flow_batch()
    delays = torch.tensor([0, 1, 2, 3, 4, 4])
    with torch.no_grad():
        loss, token_w = train.flow_loss(model, prefix, target, x0, tau,
                                        row_w, phys, delays)
        for b, d in enumerate(delays.tolist()):
            assert (token_w[b, :d] == 0).all()
            assert torch.equal(token_w[b, d:], row_w[d:])
        prefix_noise = x0.clone()
        for b, d in enumerate(delays.tolist()):
            prefix_noise[b, :d] += 5.0
        same, _ = train.flow_loss(model, prefix, target, prefix_noise, tau,
                                  row_w, phys, delays)
        assert torch.equal(same, loss)
        at_d = x0.clone()
        at_d[4, 4] += 5.0  # row 4's first learned token
        assert not torch.equal(train.flow_loss(
            model, prefix, target, at_d, tau, row_w, phys, delays)[0], loss)
        moved = target.clone()
        moved[4, 0, phys] += 1.0  # inside row 4's clean prefix
        assert not torch.equal(train.flow_loss(
            model, prefix, moved, x0, tau, row_w, phys, delays)[0], loss)


def test_shifted_row_weights_weigh_the_rows_a_late_chunk_executes():
    """--rtc_shift_row_weights: with delay d the executed rows are d ..
    d + 4, and they are the ones that weigh 1; the prefix still weighs 0,
    and a draw with d = 0 weighs as without the shift (the loss with all
    delays 0 is the unshifted one)."""
    model, prefix, target, x0, tau, row_w, phys = flow_batch()
    delays = torch.tensor([0, 1, 2, 3, 4, 4])
    with torch.no_grad():
        loss, token_w = train.flow_loss(model, prefix, target, x0, tau,
                                        row_w, phys, delays, True)
        for b, d in enumerate(delays.tolist()):
            assert token_w[b].tolist() == ([0.0] * d + [1.0] * 5 +
                                           [0.25] * (10 - 5 - d))
        plain, _ = train.flow_loss(model, prefix, target, x0, tau, row_w,
                                   phys, delays)
        assert not torch.equal(loss, plain)
        zero = torch.zeros(6, dtype=torch.int64)
        assert torch.equal(
            train.flow_loss(model, prefix, target, x0, tau, row_w, phys,
                            zero, True)[0],
            train.flow_loss(model, prefix, target, x0, tau, row_w, phys,
                            zero)[0])


def test_per_token_velocity_equals_the_served_velocity_with_a_clean_prefix():
    """The loss's per-token velocity is ActionExpert.velocity with the
    per-token tau the server's prefix mode uses (clean tokens at 1)."""
    model, prefix, target, x0, tau, _, _ = flow_batch()
    delays = torch.tensor([0, 1, 2, 3, 4, 4])
    xt = (1 - tau).view(-1, 1, 1) * x0 + tau.view(-1, 1, 1) * target
    x, tau_tokens, _ = train.rtc_prefix_inputs(xt, tau, target, delays)
    with torch.no_grad():
        rows = train.velocity_rows(model, x, tau_tokens, prefix)
        served = model.action_expert.velocity(x, tau_tokens, prefix,
                                              model.reader)
    # Not bitwise, nor 1e-5 at these uniform draws of tau: the recipe forms
    # 2 pi tau in float32 (as it always has; D = 0 must stay bit for bit),
    # the reference in double then float, as the C++. A last-bit difference
    # in 2 pi tau is ~1e-4 rad at the shortest period (4e-3).
    torch.testing.assert_close(rows, served, atol=1e-4, rtol=0)
    # The clean tokens' time is exactly 1 on both sides: there they agree
    # as the per-row forms do.
    ones = torch.ones(6, 10)
    with torch.no_grad():
        torch.testing.assert_close(
            train.velocity_rows(model, x, ones, prefix),
            model.action_expert.velocity(x, 1.0, prefix, model.reader),
            atol=1e-5, rtol=0)


def test_prefix_delays_are_uniform_over_zero_to_the_maximum():
    g = torch.Generator().manual_seed(0)
    delays = train.prefix_delays(5000, 4, g)
    counts = torch.bincount(delays, minlength=5)
    assert counts.numel() == 5  # nothing above 4
    assert (counts > 900).all() and (counts < 1100).all()


def test_prefix_delays_honour_the_no_prefix_fraction():
    """--rtc_no_prefix_fraction P: d = 0 in a fraction P of the draws, the
    rest uniform over 1..D; the draws are the seeded generator's (the same
    generator state gives the same delays), and unset is the first
    recipe's single randint draw."""
    for fraction in (0.0, 0.6):
        g = torch.Generator().manual_seed(5)
        delays = train.prefix_delays(20000, 4, g, fraction)
        counts = torch.bincount(delays, minlength=5).double() / 20000
        assert counts.numel() == 5  # nothing above 4
        assert abs(counts[0] - fraction) < 0.015
        for d in range(1, 5):
            assert abs(counts[d] - (1 - fraction) / 4) < 0.015
        again = train.prefix_delays(20000, 4,
                                    torch.Generator().manual_seed(5),
                                    fraction)
        assert torch.equal(delays, again)
    g = torch.Generator().manual_seed(5)
    assert torch.equal(train.prefix_delays(100, 4, g),
                       torch.randint(0, 5, (100,), generator=torch.Generator(
                       ).manual_seed(5)))


def test_prefix_chunks_continue_the_expert_after_a_perturbed_prefix():
    """For each d, the chunk's first d actions are the expert's plus
    bounded noise on dx dy dz only, and the rows after them are what the
    expert does from where those actions leave the arm (replayed here);
    the scene itself is left alone. At noise 0 every chunk is the expert's
    own (the demonstration row's)."""
    task = get_task("tabletop/reach_red_cube")
    scene = task.initial_state(3, HELD_OUT_SEED)
    before = json.dumps(scene.to_dict(), sort_keys=True)
    chunks = train.prefix_chunks(task, scene, 10, 4, 0.03,
                                 np.random.default_rng(1))
    assert json.dumps(scene.to_dict(), sort_keys=True) == before
    assert chunks.shape == (4, 10, 7) and chunks.dtype == np.float32
    moved = 0
    for d in range(1, 5):
        sim = scene.copy()
        for k in range(10):
            a = expert_action(task, sim)
            if k < d:
                np.testing.assert_array_equal(chunks[d - 1, k, 3:], a[3:])
                assert np.abs(chunks[d - 1, k, :3]).max() <= 0.04
                moved += int(np.abs(chunks[d - 1, k, :3] - a[:3]).max()
                             > 1e-4)
            else:
                np.testing.assert_allclose(chunks[d - 1, k], a, atol=1e-6)
            sim.step(chunks[d - 1, k])
    assert moved >= 5  # of the 10 prefix actions, most are perturbed
    plain = train._demo_row(task, scene, 32, 10, 5)["chunk"]
    exact = train.prefix_chunks(task, scene, 10, 4, 0.0,
                                np.random.default_rng(1))
    for d in range(4):
        np.testing.assert_array_equal(exact[d], plain)


def test_scaled_prefix_chunks_slow_the_prefix_and_the_expert_goes_on():
    """--rtc_prefix_scale_min: at noise 0 a prefix action is the expert's
    dx dy dz times one c in [m, 1] per chunk (its other dims the
    expert's), and the rows after it the expert's roll-out from there; at
    the default 1 the generator is drawn as before (the same chunks)."""
    task = get_task("tabletop/reach_red_cube")
    scene = task.initial_state(3, HELD_OUT_SEED)
    chunks = train.prefix_chunks(task, scene, 10, 4, 0.0,
                                 np.random.default_rng(1), 0.0)
    slowed = 0
    for d in range(1, 5):
        sim, scales = scene.copy(), []
        for k in range(10):
            a = expert_action(task, sim)
            if k < d:
                np.testing.assert_array_equal(chunks[d - 1, k, 3:], a[3:])
                moving = np.abs(a[:3]) > 1e-6
                np.testing.assert_allclose(chunks[d - 1, k, :3][~moving], 0)
                scales += list(chunks[d - 1, k, :3][moving] / a[:3][moving])
            else:
                np.testing.assert_allclose(chunks[d - 1, k], a, atol=1e-6)
            sim.step(chunks[d - 1, k])
        assert scales and np.ptp(scales) < 1e-5  # one c per chunk
        assert 0.0 <= scales[0] <= 1.0
        slowed += int(scales[0] < 0.99)
    assert slowed >= 3
    g1, g2 = np.random.default_rng(1), np.random.default_rng(1)
    np.testing.assert_array_equal(
        train.prefix_chunks(task, scene, 10, 4, 0.03, g1, 1.0),
        train.prefix_chunks(task, scene, 10, 4, 0.03, g2))


def test_collect_with_prefix_chunks_keeps_the_demonstrations():
    """collect's prefix chunks draw from their own generator: every other
    array is the one collect gives without them."""
    task = get_task("tabletop/reach_red_cube")
    plain = train.collect([task], 3, HELD_OUT_SEED, 32, 10, 5, 0.02,
                          np.random.default_rng(0), 0.0, keep_fraction=0.5)
    with_prefix = train.collect(
        [task], 3, HELD_OUT_SEED, 32, 10, 5, 0.02, np.random.default_rng(0),
        0.0, keep_fraction=0.5,
        prefix=(2, 0.03, np.random.default_rng(7)))
    assert set(with_prefix) == set(plain) | {"prefix_chunk"}
    for key, value in plain.items():
        np.testing.assert_array_equal(with_prefix[key], value)
    assert with_prefix["prefix_chunk"].shape == (len(plain["task"]), 2, 10, 7)


def test_prefixed_targets_pick_the_chunk_of_each_rows_delay():
    target = torch.zeros(4, 10, 3)
    prefixed = torch.arange(1.0, 3.0).view(1, 2, 1, 1).expand(4, 2, 10, 3)
    out = train.prefixed_targets(target, prefixed,
                                 torch.tensor([0, 1, 2, 1]))
    assert [float(out[r, 0, 0]) for r in range(4)] == [0.0, 1.0, 2.0, 1.0]
    assert torch.equal(out[2], prefixed[2, 1])


def test_recipe_trains_on_the_prefix_chunks_with_prefix_noise(tmp_path):
    """--rtc_prefix_noise_m reaches the flow loss: with the same seed,
    data, delays and draws, the first step's loss differs from the run
    without it (its prefixed draws learn other targets), and the rest of
    the first step (GC, grounding) is the same."""
    metas = []
    for extra in ([], ["--rtc_prefix_noise_m", "0.03"]):
        out = str(tmp_path / f"p{len(metas)}")
        assert run_recipe(out, extra=["--rtc_max_delay_steps", "4",
                                      "--flow_samples", "8"] + extra) == 0
        with open(out + ".train_meta.json", encoding="utf-8") as f:
            metas.append(json.load(f))
    assert metas[0]["first_flow_loss"] != metas[1]["first_flow_loss"]
    assert metas[0]["first_gc_ce"] == metas[1]["first_gc_ce"]
    assert metas[0]["dataset_ticks"] == metas[1]["dataset_ticks"]


def test_init_from_starts_from_the_packages_weights(tmp_path):
    """--init_from PKG at learning rate 0: the exported weights are PKG's
    bit for bit (nothing of the recipe's initialization is left) and so is
    its normalization, though this run's few demonstrations give other
    stats; the record names PKG's fingerprint. The same run without
    --init_from exports other weights."""
    from gcvla_ref.package import read_package
    base = read_package(SHIPPED)
    out = str(tmp_path / "ft")
    assert run_recipe(out, extra=["--init_from", SHIPPED, "--lr", "0",
                                  "--rtc_max_delay_steps", "4"]) == 0
    tuned = read_package(out)
    assert set(tuned.tensors) == set(base.tensors)
    for name, value in base.tensors.items():
        assert np.array_equal(tuned.tensors[name], value), name
    for name in ("state_mean", "state_std", "action_mean", "action_std"):
        assert getattr(tuned.config, name) == getattr(base.config, name)
    assert tuned.config.name == "tiny-sim-reach-rtc"
    assert tuned.config.rtc["prefix_max_delay_steps"] == 4
    with open(out + ".train_meta.json", encoding="utf-8") as f:
        meta = json.load(f)
    assert meta["init_from"] == {"package": SHIPPED,
                                 "fingerprint": base.fingerprint}
    fresh = str(tmp_path / "fresh")
    assert run_recipe(fresh, extra=["--lr", "0"]) == 0
    scratch = read_package(fresh)
    assert not np.array_equal(scratch.tensors["vlm.patch_pos"],
                              base.tensors["vlm.patch_pos"])
    assert scratch.config.action_mean != base.config.action_mean


def test_recipe_with_rtc_exports_a_prefix_trained_package(tmp_path):
    """--rtc_max_delay_steps 2: config.json says rtc.prefix_trained with
    prefix_max_delay_steps 2 (beta the default), the name ends in -rtc, the
    config round-trips through ModelConfig, the reference and the model
    tool load it."""
    out = str(tmp_path / "rtc")
    assert run_recipe(out, extra=["--rtc_max_delay_steps", "2"]) == 0
    with open(os.path.join(out, "config.json"), encoding="utf-8") as f:
        raw = json.load(f)
    assert raw["rtc"] == {"max_guidance_weight": 10.0,
                          "prefix_trained": True,
                          "prefix_max_delay_steps": 2}
    assert raw["name"] == "tiny-sim-reach-rtc"
    config = ModelConfig.from_json_dict(raw)
    assert ModelConfig.from_json_dict(config.to_json_dict()) == config
    assert config.rtc_settings["prefix_trained"] is True
    with open(out + ".train_meta.json", encoding="utf-8") as f:
        meta = json.load(f)
    assert meta["args"]["rtc_max_delay_steps"] == 2
    _, package = gcvla_ref.load_policy(out)
    assert package.config.rtc["prefix_max_delay_steps"] == 2
    assert_model_tool_verifies(out, meta["fingerprint"])


SHIPPED_RTC = os.path.join(REPO, "sim/packages/tiny-sim-reach-rtc")


def test_shipped_rtc_package_is_tiny_sim_reach_fine_tuned_for_delay_four():
    """sim/packages/tiny-sim-reach-rtc is sim/packages/tiny-sim-reach (the
    package as shipped, by fingerprint) fine-tuned for 600 steps at lr
    1e-3 with --rtc_max_delay_steps 4 (d uniform in 0..4), prefixes noised
    at --rtc_prefix_noise_m 0.03 and slowed (--rtc_prefix_scale_min 0),
    row weights shifted by the delay (--rtc_shift_row_weights), everything
    else tiny-sim-reach's recipe (same seed, data and loss weights; the
    thread count changes bits, not the recipe), and its config says so."""
    from gcvla_ref.package import read_package
    with open(SHIPPED_RTC + ".train_meta.json", encoding="utf-8") as f:
        meta = json.load(f)
    with open(SHIPPED + ".train_meta.json", encoding="utf-8") as f:
        plain = json.load(f)
    recorded, before = dict(meta["args"]), dict(plain["args"])
    for args in (recorded, before):
        for name in ("out", "config", "eval_states", "eval_gcrf_modes",
                     "threads"):
            args.pop(name)
    assert recorded.pop("rtc_max_delay_steps") == 4
    assert recorded.pop("rtc_no_prefix_fraction") is None
    assert recorded.pop("rtc_prefix_noise_m") == 0.03
    assert recorded.pop("rtc_prefix_scale_min") == 0.0
    assert recorded.pop("rtc_shift_row_weights") is True
    assert recorded.pop("init_from") == "sim/packages/tiny-sim-reach"
    assert (recorded.pop("steps"), before.pop("steps")) == (600, 650)
    assert (recorded.pop("lr"), before.pop("lr")) == (1e-3, 3e-3)
    assert recorded == before
    assert meta["dataset_ticks"] == plain["dataset_ticks"]
    assert meta["init_from"]["fingerprint"] == read_package(
        SHIPPED).fingerprint == plain["fingerprint"]
    _, package = gcvla_ref.load_policy(SHIPPED_RTC)
    assert package.config.name == "tiny-sim-reach-rtc"
    assert package.config.rtc == {"max_guidance_weight": 10.0,
                                  "prefix_trained": True,
                                  "prefix_max_delay_steps": 4}
    assert_model_tool_verifies(SHIPPED_RTC, meta["fingerprint"])
