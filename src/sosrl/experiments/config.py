"""Run configuration (the module's former home; the code is `sosrl.config`, re-exported here unchanged)."""

from sosrl.config import *  # noqa: F403  (the public names, __all__ of sosrl.config)
from sosrl.config import __all__  # noqa: F401
from sosrl.config.values import choice as _choice  # noqa: F401  (names some callers still import)
from sosrl.config.values import nonneg as _nonneg  # noqa: F401
from sosrl.config.values import positive as _positive  # noqa: F401
