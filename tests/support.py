"""Shared settings of the suite's runs (importable from every test folder: tests/ is on the path via conftest.py)."""

#: a small and fast training run: small networks, a short episode, few compensator iterations
SMALL_RUN = {
    "agent.actor_layers": [16, 16],
    "agent.critic_layers": [16, 16],
    "agent.learning_starts": 30,
    "agent.buffer_size": 5000,
    "env.episode_steps": 40,
    "compensator.max_iter": 30,
}
