"""The named settings a configuration is resolved from: the algorithms' presets and the learning recipes."""

from __future__ import annotations

ALGOS = ("ddpg", "ddpg-qp", "ddpg-sosp")


#: per-algorithm defaults: the filter, and whether the compensator is used
PRESETS = {
    "ddpg": {"filter": {"kind": "none"}, "compensator.enabled": False},
    # Cheng et al.'s k_d = 1.5 chooses the action; the step is certified at the calibrated k_delta 2 only
    "ddpg-qp": {"filter": {"kind": "qp", "certify_k_delta": 2.0}, "model.k_delta": 1.5},
    "ddpg-sosp": {
        "filter": {"kind": "sos"},
        # round limits make the barriers, hence the run, reproducible; the budgets only guard
        "barrier": {
            "resynthesize": True,
            "degree": 2,
            "controller_degree": 1,
            "initial_budget_s": 120.0,
            "update_budget_s": 60.0,
            "initial_max_rounds": 20,
            "update_max_rounds": 6,
            "resynthesize_at": [1, 3, 10, 30, 100],
            "warm_start": None,  # None: the system's
            # switched backup law, walls at rate 1: C about 87% of the kernel (60% without)
            "regions": 3,
            "wall_gamma": 1.0,
            # certificates for the bound widened by a quarter of its half-width per side: a
            # refit that moves the bound less than that needs no re-certification
            "bound_headroom": 0.25,
        },
    },
}


#: the td3 recipe's settings (chosen from the ablation: benchmarks/ablation.py, README "Recipes"): TD3 with small
#: networks, SB3-like rates, Gaussian exploration decayed to 0 over the first 20,000 steps, and the
#: agent-coordinate action that was effectively applied (applied minus the compensator) in the replay buffer
_TD3 = {
    "agent.kind": "td3",
    "agent.actor_layers": [64, 64],
    "agent.critic_layers": [64, 64],
    "agent.actor_lr": 1e-3,
    "agent.critic_lr": 1e-3,
    "agent.tau": 0.005,
    "agent.batch_size": 256,
    "agent.noise_kind": "gaussian",
    "agent.noise_sigma": 0.1,
    "agent.noise_final_sigma": 0.0,
    "agent.noise_decay_steps": 20000,
    "agent.replay_action": "applied_minus_compensator",
}
#: learning recipes: what the agent learns from and how, applied alike to every algorithm (a fair comparison).
#: `paper` is the paper's setting exactly (the defaults above); see the README's recipes section.
RECIPES: dict[str, dict] = {
    "paper": {},
    "td3": _TD3,
    # td3 with the compensator refit on the filter's correction alone: its output fades where the filter stops
    # correcting (with the accumulated target it keeps the early, small-set corrections and the actor pushes
    # against it); the default before td3-proposal
    "td3-correction": {**_TD3, "compensator.target": "correction"},
    # td3-correction with the agent's own proposal replayed beside the applied action on intervened steps (the
    # shield's proposal, reward unchanged): the critic sees where an outward push leads instead of extrapolating
    # to it; the default (README "Recipes")
    "td3-proposal": {**_TD3, "compensator.target": "correction", "agent.replay_proposal": True},
}
#: one line per recipe, for reports and `--help`
RECIPE_NOTES: dict[str, str] = {
    "paper": "the paper's DDPG: 400-300 networks, Adam 1e-4 / 1e-3, tau 0.001, batch 64, OU noise sigma 0.3 never "
    "decayed, the agent's own action in the replay buffer, the compensator on",
    "td3": "TD3 64-64, Adam 1e-3, tau 0.005, batch 256, Gaussian noise sigma 0.1 decayed to 0 over 20,000 steps, "
    "the applied action minus the compensator's output in the replay buffer, the compensator on",
    "td3-correction": "td3, with the compensator refit on the filter's correction a_CBF alone (not its own output "
    "plus the correction), so it fades where the filter stops correcting",
    "td3-proposal": "td3-correction, and on every intervened step the replay buffer also stores the agent's own "
    "proposal with the same next state and reward, beside the applied action",
}
#: the recipe `sosrl train` and `sosrl reproduce` run without `--recipe`
DEFAULT_RECIPE = "td3-proposal"
