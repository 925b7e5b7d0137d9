"""jbtd3: BTD3 (balanced clipped double Q-learning) in JAX on Brax/MJX.

The names below are imported on first use (PEP 562), so that the tools that need
no JAX (jbtd3.compare, jbtd3.plot, jbtd3.stats) start without importing it.
"""

import importlib
import importlib.util

_HOME = {
    "Config": "jbtd3.config",
    "ConfigError": "jbtd3.config",
    "bcdq_target": "jbtd3.losses",
    "beta_gradient": "jbtd3.beta",
    "beta_update": "jbtd3.beta",
    "discounted_returns": "jbtd3.returns",
    "init_agent": "jbtd3.update",
    "make_train": "jbtd3.train",
    "parse_overrides": "jbtd3.config",
    "resolve": "jbtd3.config",
    "update_step": "jbtd3.update",
}

__all__ = sorted(_HOME)


def __getattr__(name: str):
    if name in _HOME:
        value = getattr(importlib.import_module(_HOME[name]), name)
    elif importlib.util.find_spec(f"jbtd3.{name}") is not None:  # `jbtd3.envs` after
        value = importlib.import_module(f"jbtd3.{name}")  # `import jbtd3`, as before
    else:
        raise AttributeError(f"module 'jbtd3' has no attribute {name!r}")
    globals()[name] = value  # once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
