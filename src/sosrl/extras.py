"""Optional dependencies (the package's extras): import one when a feature needs it, or say how to install it."""

from __future__ import annotations

import importlib
from types import ModuleType


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the feature and the pip command."""


def require(module: str, extra: str, feature: str) -> ModuleType:
    """Import `module` for `feature`, or raise MissingExtraError naming `pip install 'sosrl[extra]'`.

    Only the absence of `module` itself is translated; an import error inside it is raised as is.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as err:
        top = module.split(".")[0]
        if err.name not in (module, top):
            raise
        raise MissingExtraError(
            f"{feature} needs the optional package {top!r}, which is not installed: "
            f"pip install 'sosrl[{extra}]' (or pip install {top})"
        ) from None
