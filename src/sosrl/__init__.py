"""sosrl: barrier-certified safe reinforcement learning (DDPG with SOS and QP control-barrier filters)."""

from sosrl.envs import SafeControlEnv, register_all, register_system

register_all()

__version__ = "0.1.0"

__all__ = ["SafeControlEnv", "__version__", "make_safe_env", "register_system"]


def __getattr__(name: str):
    # imported on first use: `import sosrl` stays light (make_safe_env pulls in torch and the learning stack)
    if name == "make_safe_env":
        from sosrl.safe_env import make_safe_env

        return make_safe_env
    raise AttributeError(f"module 'sosrl' has no attribute {name!r}")
