"""Milliseconds per simulate-only world (built, then rolled 20 frames), as the estimators build them.

The baseline, measured in the same run on the same spheres and states, is the same world on a DIRECT
client that keeps PyBullet's renderer plugin (as every world was built before): the plugin builds a visual
mesh for each body from its collision shape, which a world that is never rendered does not need. The ratio
is simulate-only / baseline; the final states of both must be the same bits (checked, printed).

    .venv/bin/python benchmarks/physics.py [--repeats 100] [--frames 20]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(args: argparse.Namespace) -> None:
    import numpy as np

    import pipeline.physics as physics
    from pipeline.camera import Camera
    from pipeline.generate import simulate
    from pipeline.physics import Ball, World
    from tests.conftest import composed

    params = composed([])
    info, states, _, _ = simulate(params, "mass", "val", 0)
    camera, fps, world = Camera.from_json(info["camera"]), int(info["fps"]), params["world"]
    spheres = [Ball.from_json(info[str(i)]) for i in range(info["num_balls"])]
    start = states[:, 10]  # frame 10's state: the spheres mid-roll

    def run(n: int) -> np.ndarray:
        """n spheres (the scene's, repeated, side by side as `apart` hypotheses), rolled args.frames frames."""
        balls = [spheres[i % len(spheres)] for i in range(n)]
        rows = start[[i % len(spheres) for i in range(n)]]
        with World(world, camera, balls, fps, 0, apart=True) as sim:
            sim.reset(rows[:, 0:3], rows[:, 7:10], rows[:, 10:13], rows[:, 3:7])
            for _ in range(args.frames):
                sim.step_frame()
            return sim.state()

    plain, pools = physics._client, physics._IDLE_CLIENTS
    # the baseline: every world on a client that keeps the renderer plugin, from a pool of its own
    baseline = {True: [], False: []}
    baseline[False] = baseline[True]

    print(f"simulate-only worlds, median ms per world built and rolled {args.frames} frames "
          f"({args.repeats} repeats)")
    for n in (1, 3, 6, 12):
        samples, ends = {"baseline": [], "simulate-only": []}, {}
        for k in range(args.repeats + 1):  # the two interleaved, so that the machine's drift hits both alike
            for name in samples:
                if name == "baseline":
                    physics._client, physics._IDLE_CLIENTS = (lambda rendered: plain(True)), baseline
                t = time.perf_counter()
                ends[name] = run(n)
                if k:  # the first: a warm-up, a client of each kind in its idle pool
                    samples[name].append(time.perf_counter() - t)
                physics._client, physics._IDLE_CLIENTS = plain, pools
        times = {name: 1e3 * float(np.median(s)) for name, s in samples.items()}
        same = np.array_equal(ends["baseline"], ends["simulate-only"])
        print(f"  {n:2d} spheres: simulate-only {times['simulate-only']:6.2f} ms, baseline {times['baseline']:6.2f} ms, "
              f"ratio {times['simulate-only'] / times['baseline']:.2f}, same bits {same}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=100)
    ap.add_argument("--frames", type=int, default=20)
    main(ap.parse_args())
