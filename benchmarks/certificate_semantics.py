"""Audit of the certificate semantics on the pendulum's first episode, with the audit's own physics.

    python benchmarks/certificate_semantics.py [--starts 40] [--steps 20] [--filter sos] [--seed 0]
        [--set KEY=VALUE ...] [--json FILE]

Everything goes through the public API: `sosrl.make_safe_env("pendulum", filter=...)`, `reset(options={"state":
s})` and `step`, with the first episode's model (the prior) and barrier (the configured one when nothing can be
certified for the prior, as in a run). No `end_episode` is called, so every rollout is filtered as a first
episode. The next state is recomputed with this file's own transcription of the true plant (Gymnasium
Pendulum-v1 with g = 10, m = l = 1, dt = 0.05, max torque 15, max speed 60) and compared with the env's.

Two sets of `--starts` starts (seeded by `--seed`), `--steps` steps each, with an adversarial proposal policy
(`--policy`; default "outward": full torque the way the state is heading, `15 sign(theta + 0.05 thetadot)`;
also constant +15, constant -15, bang-bang with a period of 4 steps, or "cycle": start i uses them in turn):

- "outside": states inside the constraint set |theta| <= 1 but outside the configured barrier's set C (the
  default ellipse, its polynomial evaluated here from the preset's coefficients), thetadot in [-8, 8];
- "shifted": states of the start box inside C, shifted by 2 pi k (k = 1, -1, 2, -2 in turn), and the same
  states unshifted ("unshifted") with the same proposals.

Counted per set: steps; unsafe steps (|wrap(theta')| > 1 by the own physics); certified steps, those ending
unsafe (`certified_unsafe`, from any start; `starts_with_certified_unsafe`) and those that start inside the
constraint set and end unsafe; recovering steps (`info["recovering"]`, 0 where the field does not exist)
against the steps that start outside the filter's certified set by this file's own membership check (SOS: the
ellipse and |theta| <= 1; QP: Cheng et al.'s diamond |theta| + 0.05 |thetadot| <= 1); proved recovering steps (status
"recovering") that start inside the constraint set and end unsafe; proved steps (certified, or recovering with
the condition proved) ending unsafe from any start (`proved_unsafe`); proved steps whose true residual lies
outside the interval W the step was filtered with; and steps where the env's next state differs from the own
physics (`plant_mismatch`, the layer hands the env a float32 action).

Prints one JSON line per set. Not run in CI; tests/filters/test_certificate_semantics.py holds the same oracle.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

import numpy as np
from json_lines import add_output_options, line_writer

import sosrl
from sosrl.config.text import parse_overrides

G, M, L, DT, MAX_TORQUE, MAX_SPEED, THETA_LIMIT = 10.0, 1.0, 1.0, 0.05, 15.0, 60.0, 1.0
#: the default ellipse 1 - s^T P s of the configured barrier (sosrl/presets/default_ellipse.json), read below
POLICIES = ("outward", "constant+", "constant-", "bang-bang-4")
#: thetadot range of the "outside" starts
RATE_RANGE = 8.0


def true_step(s, u):
    """Gymnasium Pendulum-v1's semi-implicit Euler step with the true parameters."""
    u = min(max(float(u), -MAX_TORQUE), MAX_TORQUE)
    w = s[1] + (3 * G / (2 * L) * math.sin(s[0]) + 3.0 / (M * L**2) * u) * DT
    w = min(max(w, -MAX_SPEED), MAX_SPEED)
    return np.array([s[0] + w * DT, w])


def true_residual(s, u):
    """The unknown term d on the rate row: true rate minus the nominal (m = l = 1.4) rate, at torque u."""
    u = min(max(float(u), -MAX_TORQUE), MAX_TORQUE)
    nominal = s[1] + (3 * G / (2 * 1.4) * math.sin(s[0]) + 3.0 / (1.4 * 1.4**2) * u) * DT
    return float(true_step(s, u)[1] - nominal)


def wrap(theta):
    return (theta + math.pi) % (2 * math.pi) - math.pi


def ellipse_value(s, P):
    """The default ellipse's polynomial 1 - s^T P s at a state, theta wrapped."""
    x = np.array([wrap(s[0]), s[1]])
    return float(1.0 - x @ P @ x)


def diamond_value(s):
    """The QP filter's certified set, Cheng et al.'s 1 - |theta| - 0.05 |thetadot| (theta wrapped)."""
    return 1.0 - abs(wrap(s[0])) - 0.05 * abs(s[1])


def proposal(policy: str, s, k: int) -> float:
    if policy == "outward":  # full torque the way the state is heading (Cheng et al.'s diamond direction)
        return MAX_TORQUE * (1.0 if wrap(s[0]) + 0.05 * s[1] >= 0 else -1.0)
    if policy == "constant+":
        return MAX_TORQUE
    if policy == "constant-":
        return -MAX_TORQUE
    return MAX_TORQUE if (k // 4) % 2 == 0 else -MAX_TORQUE


def starts(P, n: int, seed: int) -> dict[str, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    outside, inside = [], []
    while len(outside) < n:
        s = np.array([rng.uniform(-THETA_LIMIT, THETA_LIMIT), rng.uniform(-RATE_RANGE, RATE_RANGE)])
        if ellipse_value(s, P) < 0:
            outside.append(s)
    while len(inside) < n:
        s = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-1.0, 1.0)])
        if ellipse_value(s, P) >= 0:
            inside.append(s)
    shifts = (1, -1, 2, -2)
    shifted = [s + np.array([2 * math.pi * shifts[i % len(shifts)], 0.0]) for i, s in enumerate(inside)]
    return {"outside": outside, "shifted": shifted, "unshifted": inside}


def audit(env, P, name: str, S0, steps: int, policy_name: str = "outward", qp: bool = False) -> dict:
    out = {
        "set": name,
        "starts": len(S0),
        "steps": 0,
        "unsafe_steps": 0,
        "certified_steps": 0,
        "certified_unsafe": 0,
        "starts_with_certified_unsafe": 0,
        "certified_from_inside_unsafe": 0,
        "recovering_steps": 0,
        "outside_C_steps_own_check": 0,
        "recovering_proved_from_inside_unsafe": 0,
        "proved_unsafe": 0,
        "proved_outside_W": 0,
        "plant_mismatch": 0,
    }
    model = env.model
    for i, s0 in enumerate(S0):
        policy = POLICIES[i % len(POLICIES)] if policy_name == "cycle" else policy_name
        hit = False
        env.reset(options={"state": np.asarray(s0, float)})
        for k in range(steps):
            s = np.asarray(env.unwrapped.state, float).copy()
            iv = model.interval(s)  # W(s_t), the interval this step is filtered with (the model is held fixed)
            _obs, _r, _term, _trunc, info = env.step(np.array([proposal(policy, s, k)], np.float32))
            u = float(np.float32(np.asarray(info["action"]).reshape(-1)[0]))  # the layer hands the env float32
            s1 = true_step(s, u)
            out["plant_mismatch"] += int(not np.allclose(s1, env.unwrapped.state, atol=1e-9, rtol=0))
            unsafe = abs(wrap(s1[0])) > THETA_LIMIT
            inside_constraints = abs(wrap(s[0])) <= THETA_LIMIT
            out["steps"] += 1
            out["unsafe_steps"] += int(unsafe)
            c_value = diamond_value(s) if qp else min(ellipse_value(s, P), 1.0 - wrap(s[0]) ** 2)
            out["outside_C_steps_own_check"] += int(c_value < 0)
            recovering = bool(info.get("recovering", False))
            out["recovering_steps"] += int(recovering)
            proved = bool(info["certified"]) or info.get("filter_status") == "recovering"
            if info["certified"]:
                out["certified_steps"] += 1
                out["certified_unsafe"] += int(unsafe)
                out["certified_from_inside_unsafe"] += int(inside_constraints and unsafe)
                hit |= unsafe
            if info.get("filter_status") == "recovering":
                out["recovering_proved_from_inside_unsafe"] += int(inside_constraints and unsafe)
            if proved:
                out["proved_unsafe"] += int(unsafe)
                d = true_residual(s, u)
                out["proved_outside_W"] += int(abs(d - iv.mean(np.array([u]))) > iv.halfwidth + 1e-12)
        out["starts_with_certified_unsafe"] += int(hit)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=40)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--filter", default="sos", choices=("sos", "qp"))
    ap.add_argument("--policy", default="outward", choices=(*POLICIES, "cycle"), help="cycle: start i uses i mod 4")
    ap.add_argument("--seed", type=int, default=0, help="seed of the starts")
    add_output_options(ap)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    env = sosrl.make_safe_env("pendulum", filter=args.filter, **parse_overrides(args.set))
    preset = json.loads(
        (Path(sosrl.__file__).parent / "presets" / "default_ellipse.json").read_text()
    )  # the configured barrier's polynomial, read as data (no sosrl evaluation)
    P = np.zeros((2, 2))
    for (i, j), c in preset["polynomials"][0]["terms"]:
        if i + j == 2:
            if i == 1:
                P[0, 1] = P[1, 0] = -0.5 * c
            else:
                P[0 if i == 2 else 1, 0 if i == 2 else 1] = -c
    flt = env.safety_filter
    header = {
        "filter": args.filter,
        "barrier": getattr(getattr(flt, "barrier", None), "name", "qp-halfplanes"),
        "barrier_polynomials": len(getattr(getattr(flt, "barrier", None), "polynomials", ())),
        "model": env.model.source,
        "steps_per_start": args.steps,
    }
    emit = line_writer(args.json)
    for name, S0 in starts(P, args.starts, args.seed).items():
        emit({**header, **audit(env, P, name, S0, args.steps, args.policy, args.filter == "qp")})


if __name__ == "__main__":
    main()
