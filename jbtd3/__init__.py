"""jbtd3: BTD3 (balanced clipped double Q-learning) in JAX on Brax/MJX."""

from jbtd3.beta import beta_gradient, beta_update
from jbtd3.config import Config, ConfigError, parse_overrides, resolve
from jbtd3.losses import bcdq_target
from jbtd3.returns import discounted_returns
from jbtd3.train import make_train
from jbtd3.update import init_agent, update_step

__all__ = [
    "Config",
    "ConfigError",
    "bcdq_target",
    "beta_gradient",
    "beta_update",
    "discounted_returns",
    "init_agent",
    "make_train",
    "parse_overrides",
    "resolve",
    "update_step",
]
