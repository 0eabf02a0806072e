"""sosrl: barrier-certified safe reinforcement learning (DDPG with SOS and QP control-barrier filters)."""

from sosrl.envs import SafeControlEnv, register_all, register_system
from sosrl.safe_env import make_safe_env

register_all()

__version__ = "0.1.0"

__all__ = ["SafeControlEnv", "__version__", "make_safe_env", "register_system"]
