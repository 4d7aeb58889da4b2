"""Stage 4 (GCRF post-training) from the server's rollout log: trains the
router, the residual policy mu_theta and the value head Q_omega of a frozen
package and writes a new package.

    /usr/bin/python3 -m gcvla_ref.stage4 --package PKG \\
        --rollouts LOGDIR --out NEWPKG [--seed 0 --epochs 20 --margin M]

Everything but gcrf.router.*, gcrf.residual.* and gcrf.value.* is frozen
and written back bit for bit (the VLM, GC head, reader, ActionExpert and
the GCRF context projections: the logged contexts stay valid). The log
must come from this package (its fingerprint) and is read with
gcvla_ref.rollouts.load_rollouts. Episodes are split by episode id:
`--holdout` (20 %) of them are held out and only used for the report.

Per labeled step: context c, logged latent z, b = intervened, y = the
episode's success, sigma = the collection sigma. The latent the step
applied is z_a = z if b else 0 (a b = 0 step ran the base policy: the
no-op latent; so did a b = 1 step whose selection kept z = 0). Each
minibatch takes three separate optimizer steps (Adam, one per head):

value head (paper: BCE on observed outcomes; successful samples impose a
margin between the sampled residual and the no-op value):
    L_Q = BCE(Q(c, z_a), y)
          + hinge_weight * mean_{y = 1, z_a != 0}
                max(0, m - (Q(c, z_a) - Q(c, 0)))
m = --margin (default: the package's selection_margin, the m of the
selection rule Q(c, mu) > Q(c, 0) + m, so that a latent that succeeded
would pass the rule).

residual policy (paper: centered value differences weight the
log-likelihood of sampled latents, plus a term favoring higher value at the
policy mean), with the value head frozen for both terms:
    A = Q(c, z) - Q(c, 0)   (detached: centered on the no-op value)
    log p = -sum_j (z_j - mu_theta(c)_j)^2 / (2 sigma^2)
    L_pi = -mean_{b = 1, sigma > 0} max(A, 0) * log p
           - mean_value_weight * mean_all Q(c, mu_theta(c))
log p is the log-likelihood of z under N(mu_theta(c), sigma^2 I) without
its constant terms (sigma is the record's, not learned). Rows with
sigma = 0 (no sampling: z is mu or 0) have no likelihood and feed only the
value terms. A is clipped at 0: under a Gaussian likelihood a negative
weight pushes mu away from that sample without bound (on a planted log
like the tests', unclipped weights took mean |mu| from 0.5 to 12 in 100
epochs; clipped, it stays at 0.56), so mu imitates the samples that beat
the no-op, in proportion to by how much; where no sample does, the
selection rule keeps z = 0.

router (paper: trained separately from closed-loop outcome supervision),
BCE on its logit with the target
    t = y if a else 1 - y,   a = (b = 1 and z_a != 0): a correction ran
An intervention that ended in success, or a base rollout that ended in
failure, is evidence that intervening there is right; an intervention that
failed, or a base rollout that succeeded, is evidence against. Rows are
weighted so that the a = 1 and the a = 0 rows each carry half the total
weight (when both occur): how many rollouts the collection ran with the
GCRF forced on or off must not set the router's base rate. Where both kinds
of rollout fail alike the targets cancel to 0.5: the outcome says nothing
about intervening there.

The run is deterministic for a --seed (split, minibatch order; no other
randomness: training starts from the package's weights). It writes the new
package with export_package (same config, new fingerprint) and
`stage4_report.json` into --out next to the package's files (the manifest
lists only the package's own files, so the server ignores the report).
"""

import argparse
import dataclasses
import json
import math
import os
import sys
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from . import load_policy
from .export_package import export_package
from .rollouts import load_rollouts

TRAINED_MODULES = ("router", "residual", "value")
TRAINED_PREFIXES = tuple(f"gcrf.{m}." for m in TRAINED_MODULES)
REPORT_FILE = "stage4_report.json"


@dataclasses.dataclass
class Stage4Options:
    seed: int = 0
    epochs: int = 20
    lr: float = 1e-3
    batch_size: int = 256
    margin: Optional[float] = None  # None: config's selection_margin
    hinge_weight: float = 1.0
    mean_value_weight: float = 1.0
    holdout: float = 0.2            # fraction of episodes held out
    log_tolerance: float = 1e-3     # logged mu/Q vs the package's


def split_episodes(episode_ids, fraction, seed):
    """-> bool mask over rows, True = held out: round(fraction * E) of the
    E distinct episodes (at least one training episode), chosen by a
    permutation of the sorted ids seeded with `seed`. An id may be any
    sortable key: the loader's episodes are (tenant, episode_id)."""
    episodes = sorted(set(episode_ids))
    n = len(episodes)
    held = min(int(round(fraction * n)), max(n - 1, 0))
    order = np.random.default_rng(seed).permutation(n)
    out = {episodes[i] for i in order[:held]}
    return np.array([e in out for e in episode_ids], dtype=bool)


def router_targets(corrected, success):
    """-> (target, weight) float32 tensors; see the module docstring.
    corrected: bool, a correction was applied; success: float 0/1."""
    target = torch.where(corrected, success, 1.0 - success)
    weight = torch.ones_like(success)
    n_on = int(corrected.sum())
    n_off = corrected.numel() - n_on
    if n_on and n_off:
        total = float(corrected.numel())
        weight = torch.where(corrected,
                             torch.full_like(weight, 0.5 * total / n_on),
                             torch.full_like(weight, 0.5 * total / n_off))
    return target, weight


class _Data:
    """The rollouts as tensors."""

    def __init__(self, r, rows=None):
        def pick(a):
            return a if rows is None else a[rows]

        self.context = torch.from_numpy(pick(r.context))
        self.latent = torch.from_numpy(pick(r.latent))
        self.intervened = torch.from_numpy(pick(r.intervened))
        self.success = torch.from_numpy(pick(r.success)).float()
        self.sigma = torch.from_numpy(pick(r.sigma))
        b = self.intervened.unsqueeze(1).to(self.latent.dtype)
        self.applied = self.latent * b
        # b = 1 and a non-zero latent: a correction was applied.
        self.corrected = self.intervened & self.latent.ne(0).any(1)
        self.hinge_rows = self.success.bool() & self.corrected
        self.policy_rows = self.intervened & self.sigma.gt(0)
        self.router_target, self.router_weight = router_targets(
            self.corrected, self.success)

    def __len__(self):
        return self.context.size(0)

    def batch(self, index):
        out = _Data.__new__(_Data)
        for k, v in vars(self).items():
            setattr(out, k, v[index])
        return out


def _q(gcrf, context, z):
    return gcrf.value(torch.cat([context, z], 1)).squeeze(1)


def value_loss(gcrf, d, margin, hinge_weight):
    """-> (total, bce, hinge) for the value head on batch d."""
    bce = F.binary_cross_entropy_with_logits(_q(gcrf, d.context, d.applied),
                                             d.success)
    hinge = bce.new_zeros(())
    if d.hinge_rows.any():
        c, z = d.context[d.hinge_rows], d.applied[d.hinge_rows]
        gap = _q(gcrf, c, z) - _q(gcrf, c, torch.zeros_like(z))
        hinge = F.relu(margin - gap).mean()
    return bce + hinge_weight * hinge, bce, hinge


def policy_loss(gcrf, d, mean_value_weight):
    """-> (total, weighted log-likelihood term, mean-value term) for
    mu_theta on batch d; the value head must be frozen by the caller."""
    mu = gcrf.residual(d.context)
    likelihood = mu.new_zeros(())
    rows = d.policy_rows
    if rows.any():
        c, z = d.context[rows], d.latent[rows]
        with torch.no_grad():
            advantage = _q(gcrf, c, z) - _q(gcrf, c, torch.zeros_like(z))
        sigma = d.sigma[rows].unsqueeze(1)
        log_p = -((z - mu[rows]) ** 2 / (2.0 * sigma ** 2)).sum(1)
        likelihood = -(advantage.clamp_min(0.0) * log_p).mean()
    mean_value = -_q(gcrf, d.context, mu).mean()
    return likelihood + mean_value_weight * mean_value, likelihood, \
        mean_value


def router_loss(gcrf, d):
    logit = gcrf.router(d.context).squeeze(1)
    return (d.router_weight * F.binary_cross_entropy_with_logits(
        logit, d.router_target, reduction="none")).mean()


@torch.no_grad()
def evaluate(gcrf, d, margin, hinge_weight):
    """Held-out metrics: value BCE and accuracy (success iff
    Q(c, z_a) > 0) against the majority-class rate, router loss, and how
    often the package's selection rule would keep mu."""
    if len(d) == 0:
        return None
    q = _q(gcrf, d.context, d.applied)
    _, bce, hinge = value_loss(gcrf, d, margin, hinge_weight)
    rate = float(d.success.mean())
    mu = gcrf.residual(d.context)
    gap = _q(gcrf, d.context, mu) - _q(gcrf, d.context, torch.zeros_like(mu))
    return {
        "rows": len(d),
        "value_bce": float(bce),
        "value_hinge": float(hinge),
        "value_accuracy": float(q.gt(0).float().eq(d.success).float().mean()),
        "majority_accuracy": max(rate, 1.0 - rate),
        "router_loss": float(router_loss(gcrf, d)),
        "router_fires_fraction": float(
            gcrf.router(d.context).squeeze(1).sigmoid()
            .ge(gcrf.c.router_threshold).float().mean()),
        "mu_selected_fraction": float(gap.gt(gcrf.c.selection_margin)
                                      .float().mean()),
    }


@torch.no_grad()
def log_consistency(gcrf, r):
    """Max |logged - recomputed| of mu, Q(c, mu), Q(c, 0) and the router
    probability, from the logged contexts under the package: a log whose
    contexts the package does not reproduce was not written by it."""
    c = torch.from_numpy(r.context)
    mu = gcrf.residual(c)
    recomputed = {
        "mu": mu,
        "q_mu": _q(gcrf, c, mu),
        "q_zero": _q(gcrf, c, torch.zeros_like(mu)),
        "router_probability": gcrf.router(c).squeeze(1).sigmoid(),
    }
    return {k: float((v - torch.from_numpy(getattr(r, k))).abs().max())
            if len(r) else 0.0 for k, v in recomputed.items()}


def _finite(value):
    """The report as strict JSON: a non-finite float (--log_tolerance inf)
    becomes null."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _set_trainable(gcrf, names):
    for name in TRAINED_MODULES:
        for p in getattr(gcrf, name).parameters():
            p.requires_grad_(name in names)


def train_stage4(package_dir, rollouts_dir, out_dir, options=None,
                 log=print):
    """Trains and exports; returns the report (also written as
    out_dir/stage4_report.json). ValueError for a log that does not belong
    to the package, has no labeled step, or an out_dir that is the input
    package."""
    o = options or Stage4Options()
    if os.path.realpath(out_dir) == os.path.realpath(package_dir):
        raise ValueError(f"--out {out_dir} is the input package: write the "
                         "trained package to another directory")
    policy, package = load_policy(package_dir)
    config = package.config
    model = policy.model
    for p in model.parameters():
        p.requires_grad_(False)
    gcrf = model.gcrf
    margin = config.selection_margin if o.margin is None else o.margin

    rollouts = load_rollouts(
        rollouts_dir, context_dim=config.gcrf_context_dim,
        latent_dim=config.action_horizon * config.action_dim)
    if rollouts.fingerprints and rollouts.fingerprints != {
            package.fingerprint}:
        raise ValueError(
            f"rollout log {rollouts_dir} was written by package "
            f"{rollouts.fingerprint}, not by {package_dir} "
            f"({package.fingerprint})")
    if len(rollouts) == 0:
        raise ValueError(
            f"rollout log {rollouts_dir} has no labeled step "
            f"({rollouts.unlabeled_steps} steps without an outcome): report "
            "outcomes with ReportOutcome")

    consistency = log_consistency(gcrf, rollouts)
    worst = max(consistency.values())
    if not worst <= o.log_tolerance:
        raise ValueError(
            f"rollout log {rollouts_dir}: the package does not reproduce "
            f"the logged values from the logged contexts (max differences "
            f"{json.dumps(consistency)}, tolerance {o.log_tolerance})")

    episodes = list(zip(rollouts.tenant, rollouts.episode_id))
    held = split_episodes(episodes, o.holdout, o.seed)
    train = _Data(rollouts, np.flatnonzero(~held))
    test = _Data(rollouts, np.flatnonzero(held))
    before = evaluate(gcrf, test, margin, o.hinge_weight)
    log(f"stage4: {len(train)} training steps "
        f"({len({e for e, h in zip(episodes, held) if not h})} episodes), "
        f"{len(test)} held out; value rows {len(train)}, margin rows "
        f"{int(train.hinge_rows.sum())}, policy rows "
        f"{int(train.policy_rows.sum())}; margin m={margin:g}")

    optimizers = {name: torch.optim.Adam(getattr(gcrf, name).parameters(),
                                         lr=o.lr)
                  for name in TRAINED_MODULES}
    generator = torch.Generator().manual_seed(o.seed)
    history = []
    for epoch in range(o.epochs):
        sums = dict.fromkeys(("value", "value_bce", "value_hinge", "policy",
                              "policy_likelihood", "policy_mean_value",
                              "router"), 0.0)
        order = torch.randperm(len(train), generator=generator)
        for start in range(0, len(train), o.batch_size):
            d = train.batch(order[start:start + o.batch_size])
            share = len(d) / len(train)

            _set_trainable(gcrf, ("value",))
            optimizers["value"].zero_grad()
            loss, bce, hinge = value_loss(gcrf, d, margin, o.hinge_weight)
            loss.backward()
            optimizers["value"].step()
            sums["value"] += share * float(loss)
            sums["value_bce"] += share * float(bce)
            sums["value_hinge"] += share * float(hinge)

            _set_trainable(gcrf, ("residual",))
            optimizers["residual"].zero_grad()
            loss, likelihood, mean_value = policy_loss(gcrf, d,
                                                       o.mean_value_weight)
            loss.backward()
            optimizers["residual"].step()
            sums["policy"] += share * float(loss)
            sums["policy_likelihood"] += share * float(likelihood)
            sums["policy_mean_value"] += share * float(mean_value)

            _set_trainable(gcrf, ("router",))
            optimizers["router"].zero_grad()
            loss = router_loss(gcrf, d)
            loss.backward()
            optimizers["router"].step()
            sums["router"] += share * float(loss)
        _set_trainable(gcrf, ())
        entry = {"epoch": epoch + 1, **sums}
        held_out = evaluate(gcrf, test, margin, o.hinge_weight)
        if held_out:
            entry["heldout_value_bce"] = held_out["value_bce"]
            entry["heldout_value_accuracy"] = held_out["value_accuracy"]
        history.append(entry)
        log(f"epoch {epoch + 1}/{o.epochs}: value {sums['value']:.4f} "
            f"(bce {sums['value_bce']:.4f}, margin "
            f"{sums['value_hinge']:.4f}), policy {sums['policy']:.4f} "
            f"(likelihood {sums['policy_likelihood']:.4f}, mean value "
            f"{sums['policy_mean_value']:.4f}), router {sums['router']:.4f}"
            + (f"; held out value bce {held_out['value_bce']:.4f} acc "
               f"{held_out['value_accuracy']:.3f}" if held_out else ""))
    after = evaluate(gcrf, test, margin, o.hinge_weight)

    trained = model.state_dict()
    state = {}
    for name, array in package.tensors.items():
        if name.startswith(TRAINED_PREFIXES):
            state[name] = trained[name].detach().clone()
        else:  # frozen: the package's bytes, not a round trip
            state[name] = torch.from_numpy(array.copy())
    # The GCRF is trained now (a base package says gcrf.trained = false).
    fingerprint = export_package(
        state, dataclasses.replace(config, gcrf_trained=True), out_dir)

    report = {
        "package": {"in": package.fingerprint, "out": fingerprint,
                    "config_name": config.name},
        "trained_tensors": sorted(n for n in state
                                  if n.startswith(TRAINED_PREFIXES)),
        "options": {**dataclasses.asdict(o), "margin": margin},
        "counts": {
            "labeled_steps": len(rollouts),
            "episodes": rollouts.episodes,
            "successful_episodes": rollouts.successful_episodes,
            "unlabeled_steps": rollouts.unlabeled_steps,
            "unlabeled_episodes": rollouts.unlabeled_episodes,
            "duplicate_steps": rollouts.duplicate_steps,
            "skipped_lines": rollouts.skipped_lines,
            "outcomes_without_steps": rollouts.outcomes_without_steps,
            "shards": len(rollouts.files),
            "train_steps": len(train),
            "heldout_steps": len(test),
            "heldout_episodes": len({e for e, h in zip(episodes, held) if h}),
            "intervened_steps": int(rollouts.intervened.sum()),
            "margin_rows": int(train.hinge_rows.sum()),
            "policy_rows": int(train.policy_rows.sum()),
        },
        "log_consistency_max_abs_diff": consistency,
        "heldout_before": before,
        "heldout_after": after,
        "epochs": history,
    }
    with open(os.path.join(out_dir, REPORT_FILE), "w",
              encoding="utf-8") as f:
        json.dump(_finite(report), f, indent=2, sort_keys=True,
                  allow_nan=False)
        f.write("\n")
    log(f"wrote {out_dir} fingerprint {fingerprint} (from "
        f"{package.fingerprint})" + (
            f"; held out value accuracy {before['value_accuracy']:.3f} -> "
            f"{after['value_accuracy']:.3f} (majority "
            f"{after['majority_accuracy']:.3f})" if after else ""))
    return report


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--package", required=True,
                   help="the frozen package the rollouts were served by")
    p.add_argument("--rollouts", required=True,
                   help="the server's --rollout_log_dir")
    p.add_argument("--out", required=True, help="package directory to write")
    d = Stage4Options()
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--batch_size", type=int, default=d.batch_size)
    p.add_argument("--margin", type=float, default=None,
                   help="value margin m (default: the package's "
                   "gcrf.selection_margin)")
    p.add_argument("--hinge_weight", type=float, default=d.hinge_weight)
    p.add_argument("--mean_value_weight", type=float,
                   default=d.mean_value_weight,
                   help="weight of -Q(c, mu_theta(c)) in the policy loss")
    p.add_argument("--holdout", type=float, default=d.holdout,
                   help="fraction of episodes held out for the report")
    p.add_argument("--log_tolerance", type=float, default=d.log_tolerance,
                   help="max |logged - recomputed| of mu, Q and the router "
                   "probability ('inf' skips the check)")
    p.add_argument("--threads", type=int, default=0,
                   help="torch threads (0: torch's default)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    options = Stage4Options(
        seed=args.seed, epochs=args.epochs, lr=args.lr,
        batch_size=args.batch_size, margin=args.margin,
        hinge_weight=args.hinge_weight,
        mean_value_weight=args.mean_value_weight, holdout=args.holdout,
        log_tolerance=args.log_tolerance)
    try:
        train_stage4(args.package, args.rollouts, args.out, options)
    except ValueError as e:
        print(f"stage4: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
