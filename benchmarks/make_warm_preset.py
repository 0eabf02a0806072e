"""Recompute sosrl/presets/pendulum_warm_deg2.json: the warm start of DDPG-SOSP's first re-synthesis.

Walls + quadratic h with a linear backup increment, synthesized for the true-plant pendulum model with a
uniform bound of 0.03 (what a learned model reaches after an episode of data). It is a warm start only:
training re-synthesizes and certifies a barrier for its own learned model before using it.
"""
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.synthesis import pendulum_model, synthesize
from sosrl.envs.pendulum import PendulumParams


def main() -> None:
    model = pendulum_model(PendulumParams(nominal_mass=1.0, nominal_length=1.0), bound=0.03)
    t0 = time.perf_counter()
    res = synthesize(model, degree=2, controller_degree=1, budget_s=150, cache=False)
    starts = np.array([[x, y] for x in np.linspace(-0.8, 0.8, 21) for y in np.linspace(-1, 1, 21)])
    print(f"certified {res.certified}, area {res.area:.2f}, rounds {res.rounds}, {time.perf_counter() - t0:.1f} s, "
          f"start box inside: {bool(np.all(res.barrier.value(starts) >= 0))}")
    res.barrier.save(Path(__file__).resolve().parents[1] / "src" / "sosrl" / "presets" / "pendulum_warm_deg2.json")


if __name__ == "__main__":
    main()
