#!/usr/bin/python3
"""An openpi-style websocket policy server, the baseline of
tests/bench/openpi_bench.py (issue #31): what openpi's own server does, on
the same weights as gcvla_server. One asyncio event loop; each connection's
handler sends the metadata, then for every observation runs the policy
synchronously inside the handler, blocking the loop, so the server computes
one inference at a time and never batches across clients (as openpi's
WebsocketPolicyServer does, openpi #717). The policy is the PyTorch
reference gcvla_ref (models/python) on a package directory, with LIBERO's
keys ("observation/image", "observation/wrist_image" at the model's image
size, "observation/state", "prompt"); per connection it keeps the episode's
step and h_flow, as gcvla_server's EpisodeState does, and seeds x_0 the
same way (gcvla_ref.default_seed).

  /usr/bin/python3 tests/bench/openpi_style_server.py --package /tmp/tiny \\
      --port 0 [--torch_threads 1]

Prints `openpi-style server listening on 127.0.0.1 (port N)` once it
accepts connections. Needs PYTHONPATH with models/python and
tests/testing (for the msgpack NumPy convention of gcvla_testing.openpi_ws).
"""

import argparse
import asyncio
import itertools
import secrets
import sys
import time

import numpy as np
import torch
import websockets

import gcvla_ref
from gcvla_testing.openpi_ws import packb, unpackb

_CONNECTIONS = itertools.count()


class OneAtATimePolicy:
    """The reference policy with openpi's per-observation infer(): one
    observation, one model call (batch of 1). Not thread-safe; the one event
    loop is its only caller."""

    def __init__(self, package_dir):
        self.policy, self.package = gcvla_ref.load_policy(package_dir)
        c = self.policy.config
        self.physical_dims = list(c.physical_dims)
        self.metadata = {"server": "openpi-style (tests/bench)",
                         "action_horizon": c.action_horizon,
                         "action_dims": self.physical_dims,
                         "state_dim": c.state_dim,
                         "image_size": c.image_size}

    def warm_up(self):
        """One replan before the port opens (gcvla_server warms up too)."""
        size, dim = self.metadata["image_size"], self.metadata["state_dim"]
        self.infer({"observation/image": np.zeros((size, size, 3), np.uint8),
                    "observation/state": np.zeros(dim, np.float32)},
                   {"id": "warm-up", "step": 0, "h_flow": None})

    def infer(self, obs, episode):
        # Copies: unpacked arrays are read-only views of the message.
        images = {"head": np.array(obs["observation/image"])}
        if "observation/wrist_image" in obs:
            images["wrist_left"] = np.array(obs["observation/wrist_image"])
        observation = gcvla_ref.Observation(
            images=images, state=np.asarray(obs["observation/state"],
                                            np.float32),
            instruction=obs.get("prompt", ""),
            seed=gcvla_ref.default_seed(episode["id"], episode["step"]),
            h_flow=episode["h_flow"])
        with torch.inference_mode():
            out = self.policy.replan(observation)
        episode["h_flow"] = out["next_h_flow"]
        episode["step"] += 1
        return np.ascontiguousarray(
            out["action_chunk"][:, self.physical_dims], np.float32)


async def serve_connection(ws, policy):
    episode = {"id": f"openpi-style-{secrets.token_hex(8)}-"
                     f"{next(_CONNECTIONS)}", "step": 0, "h_flow": None}
    await ws.send(packb(policy.metadata))
    async for message in ws:
        start = time.monotonic()
        try:
            obs = unpackb(message)
            actions = policy.infer(obs, episode)  # blocks the loop
        except Exception as e:  # openpi answers a text frame and goes on
            await ws.send(f"INTERNAL: {type(e).__name__}: {e}")
            continue
        await ws.send(packb({
            "actions": actions,
            "server_timing": {"infer_ms": (time.monotonic() - start) * 1e3}}))


async def main(args):
    torch.set_num_threads(args.torch_threads)
    policy = OneAtATimePolicy(args.package)
    policy.warm_up()
    async with websockets.serve(lambda ws, path=None:
                                serve_connection(ws, policy),
                                "127.0.0.1", args.port, compression=None,
                                max_size=None) as server:
        port = server.sockets[0].getsockname()[1]
        print(f"openpi-style server listening on 127.0.0.1 (port {port})",
              flush=True)
        await asyncio.Future()  # until killed


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--package", required=True,
                        help="a gcvla package directory (gcvla-model init)")
    parser.add_argument("--port", type=int, default=0)
    # One thread by default: on the shared 2-vCPU machine two intra-op
    # threads made a replan slower (150 -> 200-1400 ms), not faster.
    parser.add_argument("--torch_threads", type=int, default=1,
                        help="libtorch intra-op threads")
    try:
        asyncio.run(main(parser.parse_args()))
    except KeyboardInterrupt:
        sys.exit(0)
