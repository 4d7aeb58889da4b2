"""Closed-loop episodes against gcvla_server: a toy kinematic scene.

A single arm's end effector (a point with an orientation and a gripper)
moves over a table towards a cube. Each tick the scene is rendered with
numpy into a head view (top-down) and a wrist view (close-up around the
effector), the policy's next action [dp, drho, gripper] is applied through
an ActionChunkBroker (executes the first n actions of each chunk, then
replans), and the episode ends when the effector closes on the cube or at
--max_steps. E episodes run in parallel threads sharing one PolicyClient,
so the server batches their requests.

    build/server/gcvla_server &
    pip install ./client/python    # see client/python/README.md
    python3 client/python/examples/sim_loop.py --episodes 8

(The tiny model has untrained weights: expect episodes to run to
--max_steps; the point is the loop, the batching and the timing.)
"""

import argparse
import sys
import threading
import time

import numpy as np

import gcvla_client


class ToyScene:
    """A 1 m x 1 m table, the effector at height z, a cube on the table."""

    def __init__(self, rng, image_size):
        self.size = image_size
        self.position = np.array([0.5, 0.5, 0.3]) + rng.uniform(-0.2, 0.2, 3)
        self.rotation = np.zeros(3)
        self.gripper = 1.0  # open
        self.cube = np.array([*rng.uniform(0.15, 0.85, 2), 0.02])

    def state(self):
        return np.concatenate([self.position, self.rotation, [self.gripper],
                               [np.linalg.norm(self.position - self.cube)]])

    def _disc(self, image, center_px, radius_px, color):
        ys, xs = np.ogrid[:self.size, :self.size]
        mask = (ys - center_px[1]) ** 2 + (xs - center_px[0]) ** 2 <= \
            radius_px ** 2
        image[mask] = color

    def render(self):
        s = self.size
        head = np.full((s, s, 3), (200, 190, 170), np.uint8)  # table
        self._disc(head, self.cube[:2] * s, max(1, s // 16), (200, 30, 30))
        shade = int(255 * (1 - min(self.position[2], 1.0)))
        self._disc(head, self.position[:2] * s, max(1, s // 12),
                   (30, 30, 120 + shade // 2))
        # Wrist: the table around the effector, zoomed 4x.
        wrist = np.full((s, s, 3), (200, 190, 170), np.uint8)
        offset = (self.cube[:2] - self.position[:2]) * 4 * s + s / 2
        self._disc(wrist, offset, max(1, s // 4), (200, 30, 30))
        wrist[:, :, 1] = np.uint8(255 * self.gripper) // 2 + wrist[:, :, 1] // 2
        return {"head": head, "wrist_left": wrist}

    def apply(self, action):
        """action: [dx, dy, dz, drx, dry, drz, gripper] (metres, radians)."""
        self.position = np.clip(self.position + action[:3], 0.0, 1.0)
        self.rotation = self.rotation + action[3:6]
        self.gripper = float(np.clip(action[6], 0.0, 1.0))

    def done(self):
        return np.linalg.norm(self.position - self.cube) < 0.03


class Progress:
    def __init__(self, episodes):
        self.lock = threading.Lock()
        self.steps = 0
        self.finished = 0
        self.episodes = episodes

    def add(self, steps=0, finished=0):
        with self.lock:
            self.steps += steps
            self.finished += finished


def run_episode(client, index, args, progress, results):
    rng = np.random.default_rng(args.seed + index)
    info = client.model_info()
    scene = ToyScene(rng, info.image_size)
    episode = client.episode(f"sim-{args.seed}-{index}", stream=args.stream,
                             instruction="pick up the red cube",
                             image_encoding=args.image_encoding,
                             diagnostics="none")
    broker = gcvla_client.ActionChunkBroker(
        episode, args.actions_per_chunk, layout="single_arm")
    latencies = []
    start = time.monotonic()
    steps = 0
    try:
        while steps < args.max_steps and not scene.done():
            before = broker.replans
            state = np.zeros(info.state_dim, np.float32)
            raw = scene.state()[:info.state_dim]
            state[:raw.size] = raw
            action = broker.act(scene.render(), state)
            if broker.replans != before:
                latencies.append(broker.last_result.latency_s)
            scene.apply(action)
            steps += 1
            progress.add(steps=1)
    finally:
        episode.close()
        progress.add(finished=1)
    results[index] = dict(steps=steps, replans=broker.replans,
                          success=bool(scene.done()),
                          wall_s=time.monotonic() - start,
                          latency_ms=np.array(latencies) * 1e3)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--address", default="127.0.0.1:50051")
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--max_steps", type=int, default=50)
    p.add_argument("--actions_per_chunk", type=int, default=5)
    p.add_argument("--stream", action="store_true",
                   help="one StreamActions stream per episode")
    p.add_argument("--image_encoding", default="rgb8",
                   choices=("rgb8", "jpeg", "png"))
    p.add_argument("--timeout_s", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress line")
    args = p.parse_args(argv)

    client = gcvla_client.PolicyClient(args.address, timeout=args.timeout_s)
    info = client.model_info()
    print(f"model {info.config_name} {info.fingerprint[:19]}... at "
          f"{args.address}; {args.episodes} episodes x <= {args.max_steps} "
          f"steps, {args.actions_per_chunk} actions per chunk")
    progress = Progress(args.episodes)
    results = [None] * args.episodes
    errors = []

    def worker(i):
        try:
            run_episode(client, i, args, progress, results)
        except gcvla_client.GcvlaError as e:
            errors.append((i, e))

    threads = [threading.Thread(target=worker, args=(i,))
               for i in range(args.episodes)]
    start = time.monotonic()
    for t in threads:
        t.start()
    while any(t.is_alive() for t in threads):
        if not args.quiet:
            elapsed = time.monotonic() - start
            sys.stderr.write(
                f"\r{progress.finished}/{args.episodes} episodes done, "
                f"{progress.steps} steps, {progress.steps / max(elapsed, 1e-9):.1f}"
                f" steps/s   ")
            sys.stderr.flush()
        time.sleep(0.2)
    for t in threads:
        t.join()
    if not args.quiet:
        sys.stderr.write("\n")
    wall = time.monotonic() - start

    print(f"{'episode':>7} {'steps':>5} {'replans':>7} {'success':>7} "
          f"{'wall_s':>7} {'replan_ms_p50':>13} {'replan_ms_max':>13}")
    for i, r in enumerate(results):
        if r is None:
            continue
        lat = r["latency_ms"]
        print(f"{i:>7} {r['steps']:>5} {r['replans']:>7} "
              f"{str(r['success']):>7} {r['wall_s']:>7.2f} "
              f"{np.median(lat) if lat.size else 0:>13.1f} "
              f"{lat.max() if lat.size else 0:>13.1f}")
    total_steps = sum(r["steps"] for r in results if r)
    print(f"total: {total_steps} steps in {wall:.2f} s "
          f"({total_steps / wall:.1f} steps/s)")
    for i, e in errors:
        print(f"episode {i} failed: {e}", file=sys.stderr)
    client.close()
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
