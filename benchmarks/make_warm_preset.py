"""Recompute the warm starts of DDPG-SOSP's first re-synthesis (sosrl/presets/):

    python benchmarks/make_warm_preset.py             # pendulum_warm_switched_deg2.json (the default)
    python benchmarks/make_warm_preset.py --single    # pendulum_warm_deg2.json (one backup polynomial)

Walls + quadratic h, synthesized for the true-plant pendulum model with a uniform bound of 0.03 (what a
learned model reaches after an episode of data). The default preset has the switched backup law (three
saturated-LQR regions) and the walls' condition with rate 1; `--single` the single linear backup law and
rate gamma for the walls. A warm start only: training re-synthesizes and certifies a barrier for its own
learned model before using it.
"""

import argparse
import time
from pathlib import Path

import numpy as np

from sosrl.barriers.synthesis import synthesize
from sosrl.models.polynomial_model import nominal_model
from sosrl.systems.pendulum import PendulumSystem

PRESETS = Path(__file__).resolve().parents[1] / "src" / "sosrl" / "presets"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--single", action="store_true", help="one backup polynomial, walls at rate gamma")
    args = ap.parse_args()
    model = nominal_model(PendulumSystem().with_true_nominal(), bound=0.03)
    t0 = time.perf_counter()
    if args.single:
        res = synthesize(model, degree=2, controller_degree=1, budget_s=150, cache=False)
        name = "pendulum_warm_deg2.json"
    else:
        res = synthesize(model, degree=2, controller_degree=1, budget_s=150, cache=False, regions=3, wall_gamma=1.0)
        name = "pendulum_warm_switched_deg2.json"
    starts = np.array([[x, y] for x in np.linspace(-0.8, 0.8, 21) for y in np.linspace(-1, 1, 21)])
    print(
        f"certified {res.certified}, area {res.area:.2f}, rounds {res.rounds}, {time.perf_counter() - t0:.1f} s, "
        f"start box inside: {bool(np.all(res.barrier.value(starts) >= 0))}"
    )
    res.barrier.save(PRESETS / name)


if __name__ == "__main__":
    main()
