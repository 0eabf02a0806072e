"""sosrl: barrier-certified safe reinforcement learning (DDPG with SOS and QP control-barrier filters)."""
from sosrl.envs import register_all as _register_all

_register_all()

__version__ = "0.1.0"
