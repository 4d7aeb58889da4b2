"""Writes a servable package from a PyTorch state dict and a config.

    /usr/bin/python3 -m gcvla_ref.export_package --config cfg.json \
        --state_dict ckpt.pt --out DIR          # a trained checkpoint
    /usr/bin/python3 -m gcvla_ref.export_package --config cfg.json \
        --random_seed 3 --out DIR               # random weights (tests)
    /usr/bin/python3 -m gcvla_ref.export_package --config cfg.json \
        --safetensors OLD/model.safetensors --out DIR   # repackage weights

--precision bf16 stores the tensors a bf16 server multiplies in bf16 (the
Linear weights of the VLM, reader and action expert) as BF16, rounded to
nearest even, and the rest F32: byte-identical to `gcvla-model convert
--precision bf16` of the fp32 package. A state dict saved in bf16 or fp16
is taken as it is (widened exactly to float32 first).

The last form carries an existing package's weights into a new config, e.g.
one written before config.json stated its "conventions": add the section
(after checking the training code follows them) and repackage.

The state dict's keys must be the package's tensor names (those of
gcvla_ref.GcvlaPolicy, which are those of the C++ module tree); every
tensor is checked against the model built from the config before anything
is written. config.json is written in the canonical form, so the package is
byte-identical to what the C++ writer would produce from the same weights.
"""

import argparse
import json
import sys

import numpy as np
import torch

from . import safetensors_np
from .config import ModelConfig
from .model import GcvlaPolicy
from .package import write_package


def export_package(state_dict, config, out_dir, precision="fp32"):
    """state_dict: name -> tensor/array (float32, bfloat16 or float16);
    config: ModelConfig, a config.json dict, or its text; precision: "fp32"
    (every tensor F32) or "bf16" (see the module doc). Returns the package
    fingerprint."""
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision '{precision}' is not one of 'fp32', "
                         "'bf16'")
    if isinstance(config, str):
        config = ModelConfig.from_json_text(config)
    elif isinstance(config, dict):
        config = ModelConfig.from_json_dict(config)
    tensors = {}
    for name, value in state_dict.items():
        t = torch.as_tensor(value).detach().to("cpu")
        if t.dtype in (torch.bfloat16, torch.float16):
            t = t.to(torch.float32)  # exact
        if t.dtype != torch.float32:
            raise ValueError(f"tensor '{name}' has dtype {t.dtype}, expected "
                             "torch.float32")
        tensors[name] = t.contiguous().numpy()
    # The same checks the server's loader makes (names, shapes, finite).
    policy = GcvlaPolicy(config)
    policy.load_package_tensors(tensors)
    dtypes = {}
    if precision == "bf16":
        dtypes = {name: "BF16" for name in policy.bf16_tensor_names()}
    return write_package(out_dir, config, tensors, dtypes)


def random_state_dict(config, seed, scale=1.0):
    """Random weights with the package's names: every tensor
    N(0, scale / sqrt(fan_in)) for matrices, N(0, 0.02 * scale) otherwise,
    LayerNorm scales around 1 — small enough that the flow stays tame."""
    gen = torch.Generator().manual_seed(int(seed))
    out = {}
    for name, t in GcvlaPolicy(config).state_dict().items():
        if t.dim() >= 2:
            std = scale / (t[0].numel() ** 0.5)
        elif ".ln" in name or "norm" in name:
            out[name] = 1.0 + 0.1 * torch.randn(t.shape, generator=gen)
            continue
        else:
            std = 0.02 * scale
        out[name] = std * torch.randn(t.shape, generator=gen)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", required=True, help="config.json to export")
    p.add_argument("--out", required=True, help="package directory to write")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                   help="bf16: the matmul weights a bf16 server holds in "
                   "bf16 stored BF16, the rest F32")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--state_dict", help="torch.save()d state dict")
    src.add_argument("--random_seed", type=int,
                     help="export random weights from this seed")
    src.add_argument("--safetensors",
                     help="take the weights of an existing model.safetensors")
    args = p.parse_args(argv)
    with open(args.config, encoding="utf-8") as f:
        config = ModelConfig.from_json_dict(json.load(f))
    if args.state_dict:
        state = torch.load(args.state_dict, map_location="cpu")
        state = state.get("state_dict", state)
    elif args.safetensors:
        with open(args.safetensors, "rb") as f:
            views, _ = safetensors_np.parse(f.read(), args.safetensors)
        state = {name: np.array(view) for name, view in views.items()}
    else:
        state = random_state_dict(config, args.random_seed)
    fingerprint = export_package(state, config, args.out, args.precision)
    print(f"wrote {args.out} (config {config.name}) fingerprint {fingerprint}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
