"""Run configuration: one frozen dataclass, per-env presets, `key=value` parsing.

Precedence when resolving a config: explicit `key=value` overrides > algorithm
settings > per-env preset (docs/algorithm.md 2) > architecture preset > defaults.
algo=sac's architecture preset is "sac" unless arch= or the env preset names one,
and it ignores the env presets' lr.
Fields left at `None` are filled in by `resolve`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import numbers
import os
import re
import typing
from dataclasses import dataclass, field

from jbtd3 import envs as envs_lib
from jbtd3.envs import BRAX_ENVS, DISCRETE_ENVS, GRID_ENVS, TOY_ENVS


class ConfigError(ValueError):
    """A bad `key=value` or an impossible combination: a one-line message."""


ENVS = BRAX_ENVS + tuple(TOY_ENVS) + DISCRETE_ENVS
CONTINUOUS_ALGOS = ("btd3", "td3", "ddpg", "sac")
# Discrete actions (issue 13): one update path, update.DQN_FAMILY.
DISCRETE_ALGOS = ("dqn", "ddqn", "cdqn", "bdqn")
ALGOS = CONTINUOUS_ALGOS + DISCRETE_ALGOS
ARCHS = {
    # TD3 2018 code, which the paper extended (lr 1e-3 per the paper).
    "paper": dict(hidden=(400, 300), lr=1e-3, batch_size=100),
    # Later TD3 default.
    "td3": dict(hidden=(256, 256), lr=3e-4, batch_size=256),
    # Small nets for CPU tests on the toy envs.
    "tiny": dict(hidden=(64, 64), lr=1e-3, batch_size=64),
    # SAC's authors (Haarnoja et al. 2018): Adam 3e-4 for actor, critics and
    # temperature; algo=sac's default arch.
    "sac": dict(hidden=(256, 256), lr=3e-4, batch_size=256),
    # CleanRL's dqn_jax.py CartPole-v1 defaults (120-84 MLP, Adam 2.5e-4, batch
    # 128); the discrete envs' preset arch.
    "dqn": dict(hidden=(120, 84), lr=2.5e-4, batch_size=128),
    # MinAtar's DQN (Young & Tian 2019, examples/dqn.py): one 3x3 conv of 16
    # filters, a 128-unit layer, centered RMSProp 2.5e-4, batch 32.
    "minatar": dict(hidden=(128,), conv=16, lr=2.5e-4, batch_size=32, optimizer="rmsprop"),
}
# MinAtar's DQN protocol (Young & Tian 2019): 5M frames, buffer 100k, 5k random
# frames, epsilon 1 -> 0.1 over the next 100k, hard target copy every 1000
# updates, Huber loss, one update per frame. Episodes end at game over; the
# time limit is only a cap (freeway's own clock is 2500 frames), and truncation
# bootstraps. bdqn checks for a beta update every 1,000 steps, not 100: each check
# runs the conv nets over a window of about two episode caps.
_MINATAR = dict(arch="minatar", total_steps=5_000_000, eval_every=100_000,
                episode_length=10_000, buffer_size=100_000, warmup_steps=5_000, eps_end=0.1,
                eps_decay_steps=105_000, target_every=1_000, loss="huber",
                beta_check_every=1_000)
# Paper protocol per env (docs/algorithm.md 2).
ENV_PRESETS = {
    "halfcheetah": dict(warmup_steps=10_000),
    "ant": dict(warmup_steps=10_000),
    "humanoid": dict(warmup_steps=10_000, lr=1e-4, total_steps=2_000_000, seeds=5),
    "point": dict(arch="tiny", total_steps=20_000, eval_every=2_000, episode_length=50),
    "pendulum": dict(arch="tiny", total_steps=20_000, eval_every=2_000, episode_length=200),
    # gymnax classic control with CleanRL dqn_jax.py's CartPole-v1 protocol:
    # 500k steps, buffer 10k, 10k random steps before learning (README.md, "Discrete actions").
    "cartpole": dict(arch="dqn", total_steps=500_000, eval_every=10_000, episode_length=500,
                     buffer_size=10_000, warmup_steps=10_000),
    "acrobot": dict(arch="dqn", total_steps=500_000, eval_every=10_000, episode_length=500,
                    buffer_size=10_000, warmup_steps=10_000),
    "breakout_minatar": _MINATAR,
    "asterix_minatar": _MINATAR,
    "space_invaders_minatar": _MINATAR,
    "freeway_minatar": {**_MINATAR, "episode_length": 2_500},
}


@dataclass(frozen=True)
class Config:
    env: str = "hopper"
    """Environment: a Brax env (MJX backend), a toy pure-JAX env, or a gymnax
    discrete-action env (cartpole, acrobot, and MinAtar's breakout_minatar,
    asterix_minatar, space_invaders_minatar, freeway_minatar; with the dqn family).
    Your own: module:factory or path/to/file.py:factory, a function giving a
    jbtd3.envs.Env, an unwrapped Brax env or a gymnax env (README, "Your own env");
    no preset applies (set episode_length, total_steps, ...)."""
    algo: str = "btd3"
    """btd3 (learned beta), td3 (beta fixed at 0, actor on Q1), ddpg (one critic),
    sac (tanh-Gaussian actor, learned temperature; beta fixed at 0 unless set);
    discrete actions: dqn, ddqn (double DQN), cdqn (clipped double DQN, beta 0),
    bdqn (balanced, learned beta). A comma list of algorithms of one code path
    (btd3,td3; cdqn,bdqn; dqn,ddqn) runs them as one program, each writing
    <out>/<algo>."""
    seeds: int | None = None
    """Number of seeds, vmapped in one program (paper: 10; humanoid 5)."""
    seed: int = 0
    """Base PRNG seed; seed i uses fold_in(PRNGKey(seed), i)."""
    total_steps: int | None = None
    """Env steps per seed (paper: 1M; humanoid 2M); training ends at the iteration
    boundary nearest to it."""
    num_envs: int = 1
    """Envs per seed; each iteration collects num_envs x steps_per_iter
    transitions then does as many gradient steps (UTD 1)."""
    arch: str = "paper"
    """Network/optimizer preset: paper (400-300, lr 1e-3, batch 100), td3
    (256-256, lr 3e-4, batch 256), sac (256-256, lr 3e-4, batch 256: the default
    of algo=sac, its authors' settings), tiny (64-64, for toy envs), dqn (120-84,
    CleanRL's CartPole DQN), minatar (conv 16 + 128, RMSProp, batch 32: MinAtar's DQN)."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer sizes of actor and critics, e.g. hidden=256,256."""
    conv: int | None = None
    """Discrete algos on grid observations (MinAtar): filters of a 3x3 stride-1
    convolution in front of the Q nets' hidden layers (arch minatar: 16); 0: none."""
    lr: float | None = None
    """Learning rate of actor and critics."""
    optimizer: str | None = None
    """adam, rmsprop (centered, momentum 0.95, decay 0.95, eps 0.01: DQN's and
    MinAtar's; arch minatar), or adam_flat (Adam on one flat vector per network:
    the same arithmetic, rounding that differs from adam's; fewer ops on a CPU,
    but 7% slower per step than adam on an H100)."""
    batch_size: int | None = None
    """Minibatch size of each gradient step."""
    buffer_size: int = 1_000_000
    """Replay capacity per seed (transitions); with a learned beta (and
    beta_pairs=replay) at least the beta window."""
    store_sim_state: bool = False
    """Keep each transition's simulator state (qpos, qvel) for the bias probe (Fig. 1)."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Target network Polyak rate."""
    expl_noise: float = 0.1
    """Std of the Gaussian exploration noise added to actions (not sac: it samples
    its policy)."""
    policy_noise: float | None = None
    """Std of the target policy smoothing noise (TD3: 0.2; ddpg: 0)."""
    noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    policy_delay: int | None = None
    """Critic updates per actor/target update (2; ddpg 1)."""
    beta: float | None = None
    """Initial beta of eq. 4 (btd3 0.5, td3 0)."""
    beta_lr: float | None = None
    """Step size of the beta update, eq. 5 (btd3 0.05; 0 keeps beta fixed)."""
    beta_step: str = "literal"
    """literal: beta -= lr * g (the paper); normalized: g / running mean |g|."""
    beta_steps: str = "per_threshold"
    """How a due check updates beta: per_threshold (the paper's rule at any
    num_envs: the finished episodes in the order they ended, one update each
    time their pairs reach beta_update_every, later ones left for the next
    check) or per_check (one update over all the pairs found, as before this
    key existed: with num_envs > 1, several updates' worth merge into one)."""
    beta_update_every: int | None = None
    """Beta updates when the pairs (env steps) of episodes finished since the last
    update reach this many (eq. 5's threshold; default: the max episode length)."""
    beta_returns: str = "observed"
    """R_t of eq. 5: observed (the paper: discounted rewards to the episode's end,
    cut at a time limit, so near it R_t lacks the tail the critics' untruncated
    value includes) or bootstrap (at a time limit, plus the discounted mean critic value of
    the final state, as the critic targets bootstrap; not for sac)."""
    beta_pairs: str = "replay"
    """Whose episodes eq. 5 reads: replay (the paper: the training envs' recent
    episodes, from the replay buffer) or greedy (the episodes of `beta_envs` extra
    envs per seed that follow the current greedy / deterministic policy, neither
    stored nor counted in total_steps: the critics are compared with returns of the
    policy they estimate, not of the exploring one; not for sac)."""
    beta_envs: int | None = None
    """Envs per seed that run the current greedy policy (beta_pairs=greedy;
    default num_envs, so that eq. 5 gets its pairs as often as from the replay)."""
    beta_check_every: int = 100
    """Env steps (per env) between checks whether a beta update is due."""
    alpha: float = 1.0
    """Initial SAC temperature (learned, log_alpha = log(alpha); sac only)."""
    warmup_steps: int = 1_000
    """Random-action steps before learning (10k for halfcheetah, ant, humanoid)."""
    train_frequency: int = 1
    """Iterations per round of gradient steps: an iteration's gradient steps (one per
    transition) run on every train_frequency-th iteration only, so the update-to-data
    ratio is 1 / train_frequency (CleanRL's DQN: 10). 1 is the paper's protocol."""
    eval_every: int = 5_000
    """Env steps per seed between deterministic evaluations (taken at the iteration
    boundary nearest each multiple; labelled with their actual env step)."""
    eval_episodes: int = 10
    """Episodes per evaluation (run in parallel)."""
    episode_length: int = 1_000
    """Time limit of an episode (truncation: bootstraps, but ends the return)."""
    reset_pool: int = 0
    """0: a finished training episode restarts from a fresh env.reset (new noise
    every time). N > 0: from one of N reset states drawn once per seed at the
    start (uniformly at random), so the step program holds no reset: a speed
    lever that limits the initial states to N samples; Brax and toy envs only (a
    gymnax state carries its PRNG key, which a pool would replay)."""
    physics: str = "fast"
    """MJX solver preset: fast (per-env validated settings) or accurate (Brax's);
    your own env (module:factory) keeps its own settings."""
    fault_bound: float = 1e3
    """A training env step whose observation or reward has an entry beyond
    +-fault_bound (or a non-finite one: always) is a simulator fault: it ends its
    episode as a truncation, stores s' = s and reward 0, and is counted
    (train_faults); evaluations and the bias probe apply it too. The built-in Brax
    envs stay within +-120 under random actions (humanoid's actuator forces; every
    velocity within +-40), and the step before a blow-up often carries 1e3-1e25
    (experiments/blowup_probe.py). An env of larger healthy values needs a larger
    bound; 0: only non-finite values are faults."""
    matmul_precision: str = "default"
    """Precision of the networks' float32 matmuls (forward and gradients): default
    (JAX's setting, i.e. $JAX_DEFAULT_MATMUL_PRECISION, else XLA's choice: TF32 on
    NVIDIA GPUs from Ampere on, full float32 on a CPU), float32 (full float32
    everywhere, as the paper's PyTorch code) or bf16 (bfloat16 inputs, float32
    sums: JAX's BF16_BF16_F32; a CPU computes it in float32). The env's physics
    is left at JAX's setting either way."""
    out: str = ""
    """Output folder (default runs/<env>-<algo>-<time>, <time>-2 if a run of the same
    second took it; a leading ~ is the home folder, quoted or not); never overwritten
    or shared with another run."""
    devices: str = "auto"
    """Devices to shard the seeds over: auto (all) or a count N; seeds are padded
    up to a multiple of N and the extra seeds' results dropped."""
    checkpoint_every: int = 20
    """Evaluations between checkpoints of the whole train state (also written at
    the end, at time_limit and on Ctrl-C); 0: only those."""
    resume: str = ""
    """A run folder to continue from its checkpoint; with total_steps=N, to extend
    it to N steps (other keys: only time_limit, checkpoint_every, progress, compile_cache)."""
    tensorboard: bool = True
    """Also write TensorBoard event files under <out>/tb (tensorboardX)."""
    progress: str = "auto"
    """Per-chunk progress: bar (a rich progress bar), lines (plain lines, at most
    every 5 s), off, or auto (bar when stdout is a terminal, else lines)."""
    compile_cache: str = "auto"
    """Folder of JAX's persistent compilation cache: a rerun of the same program
    (same env, algo, schedule and shapes; any seed) loads its compiled XLA
    instead of compiling it again. auto: $JAX_COMPILATION_CACHE_DIR, else
    ~/.cache/jbtd3/xla; off: no cache (none, no, false, 0 are refused, not taken
    as folder names); a leading ~ is the home folder. Results do not depend on it."""
    wandb: bool = False
    """Also log the TensorBoard scalars to Weights & Biases (needs the wandb
    package; WANDB_MODE=offline/disabled as usual)."""
    wandb_project: str = "jbtd3"
    """W&B project."""
    wandb_entity: str = ""
    """W&B entity (team or user; default: the account's default)."""
    wandb_name: str = ""
    """W&B run name (default: the run folder's name)."""
    time_limit: float = 0.0
    """Stop after the chunk that passes this many seconds of training (0: none);
    the summary then covers the evaluations made so far."""
    eps_start: float = 1.0
    """Discrete algos: epsilon of the epsilon-greedy exploration at env step 0."""
    eps_end: float = 0.05
    """Discrete algos: final epsilon."""
    eps_decay_steps: int | None = None
    """Discrete algos: env steps of the linear epsilon decay (default: half of
    total_steps, CleanRL's exploration_fraction 0.5)."""
    target_update: str = "hard"
    """Discrete algos: hard (copy every target_every gradient steps) or polyak
    (rate tau at every step)."""
    target_every: int = 500
    """Discrete algos: gradient steps between hard target copies."""
    loss: str = "mse"
    """Discrete algos: TD loss, mse or huber (delta 1)."""
    n_critics: int = field(default=2, repr=False)
    """Critic ensemble size (set by algo: 2; ddpg 1)."""
    actor_q: str = field(default="mean", repr=False)
    """Actor objective over critics: mean (BTD3), first (TD3's Q1) or min (SAC)."""

    # ------------------------------------------------------------------
    @property
    def steps_per_iter(self) -> int:
        """Vectorized env steps per iteration, so an iteration's updates form
        whole (policy_delay critic + 1 actor) blocks."""
        return self.policy_delay // math.gcd(self.num_envs, self.policy_delay)

    @property
    def transitions_per_iter(self) -> int:
        return self.steps_per_iter * self.num_envs

    @functools.cached_property
    def eval_iters(self) -> tuple[int, ...]:
        """Iteration boundaries of the evaluations: 0, then the boundary nearest
        to each multiple of eval_every (exactly it where one iteration's env
        steps divide it; halves round up), the last one nearest to total_steps
        (dropped where that is the previous one). Training ends there."""
        t = self.transitions_per_iter
        targets = range(self.eval_every, self.total_steps + self.eval_every, self.eval_every)
        out = [0]
        for m in targets:
            b = (2 * min(m, self.total_steps) + t) // (2 * t)
            if b > out[-1]:
                out.append(b)
        return tuple(out)

    @property
    def eval_steps(self) -> tuple[int, ...]:
        """Env steps per seed at which each evaluation is taken (its label):
        eval_steps[c] for the policy evaluated at the start of chunk call c, and
        call c < num_chunks trains env steps eval_steps[c] .. eval_steps[c + 1]."""
        return tuple(b * self.transitions_per_iter for b in self.eval_iters)

    @property
    def total_iters(self) -> int:
        """Training iterations of a run (eval_steps[-1] env steps)."""
        return self.eval_iters[-1]

    @property
    def num_chunks(self) -> int:
        """Training chunk calls: one per evaluation interval."""
        return len(self.eval_iters) - 1

    @property
    def iters_per_chunk(self) -> int:
        """Iterations of the longest chunk (a drain call runs this many)."""
        return max(b - a for a, b in zip(self.eval_iters[:-1], self.eval_iters[1:]))

    @property
    def warmup_iters(self) -> int:
        return -(-self.warmup_steps // self.transitions_per_iter)

    @property
    def buffer_rows(self) -> int:
        """Ring buffer length in time steps; each row holds num_envs transitions."""
        return -(-self.buffer_size // self.num_envs)

    @property
    def beta_check_iters(self) -> int:
        return max(1, self.beta_check_every // self.steps_per_iter)

    @property
    def beta_pair_envs(self) -> int:
        """Envs per seed whose episodes eq. 5 reads: the training envs, or the
        greedy envs (beta_pairs=greedy)."""
        return self.beta_envs if self.beta_pairs == "greedy" else self.num_envs

    @property
    def beta_window_rows(self) -> int:
        """Rows that surely hold every pair of the episodes finished since the
        last beta update: while fewer than U = beta_update_every pairs have
        finished, fewer than U / E + episode_length rows passed (every env ends an
        episode at least every episode_length steps); one check later it is due;
        the oldest pair is up to one episode older than the last update."""
        rows_due = -(-self.beta_update_every // self.beta_pair_envs)
        check = self.beta_check_iters * self.steps_per_iter
        return rows_due + 2 * self.episode_length + check

    @property
    def chunk_iters(self) -> tuple[int, ...]:
        """Iterations of each chunk call: the training chunks', then
        iters_per_chunk for each call that only finishes evaluations."""
        e = self.eval_iters
        train = tuple(b - a for a, b in zip(e[:-1], e[1:]))
        return train + (self.iters_per_chunk,) * self.eval_slots

    @functools.cached_property
    def eval_slots(self) -> int:
        """Evaluations in flight: an evaluation started at a call's start gets
        `eval_slots` calls of env steps, enough to run its episodes to the time
        limit (the shortest such run of calls counts)."""
        need = -(-self.episode_length // self.steps_per_iter)
        e = self.eval_iters
        lengths = [b - a for a, b in zip(e[:-1], e[1:])]
        tail = self.iters_per_chunk  # calls after the last training chunk
        slots = 1
        for c in range(len(lengths) + 1):
            total, k = 0, 0
            while total < need:
                total += lengths[c + k] if c + k < len(lengths) else tail
                k += 1
            slots = max(slots, k)
        return slots

    @property
    def num_calls(self) -> int:
        """Chunk calls of a run: num_chunks that train, then eval_slots that only
        run the evaluations still in flight (the last one of the final policy)."""
        return self.num_chunks + self.eval_slots

    @property
    def env_steps_per_chunk(self) -> int:
        """Env steps of the longest chunk (eval_every where it divides evenly);
        the label of each evaluation is `eval_steps`."""
        return self.iters_per_chunk * self.transitions_per_iter


# Keys that may go with resume=<run> (total_steps extends the run); every other key
# must keep the run's recorded value.
RESUME_KEYS = ("resume", "total_steps", "time_limit", "checkpoint_every", "progress",
               "compile_cache")
FOLDER_KEYS = ("out", "resume", "compile_cache")  # folders, typed by hand on the command line
# Keys that change where and how a run reports or is stopped, never what it learns.
BOOKKEEPING_KEYS = ("out", "resume", "devices", "checkpoint_every", "tensorboard", "progress",
                    "compile_cache", "wandb", "wandb_project", "wandb_entity", "wandb_name",
                    "time_limit", "store_sim_state")


def learning_differences(asked: "Config", ran: "Config") -> list[str]:
    """The keys, outside BOOKKEEPING_KEYS, in which a run's config (ran) differs from
    the one asked for, each as 'key=ran (asked: value)'."""
    a, r = dataclasses.asdict(asked), dataclasses.asdict(ran)
    return [f"{k}={r[k]!r} (asked: {a[k]!r})" for k in a
            if k not in BOOKKEEPING_KEYS and a[k] != r[k]]


_DISCRETE = dict(policy_noise=0.0, policy_delay=1, actor_q="mean")
ALGO_SETTINGS = {
    "btd3": dict(beta=0.5, beta_lr=0.05, n_critics=2, policy_noise=0.2,
                 policy_delay=2, actor_q="mean"),
    "td3": dict(beta=0.0, beta_lr=0.0, n_critics=2, policy_noise=0.2,
                policy_delay=2, actor_q="first"),
    "ddpg": dict(beta=1.0, beta_lr=0.0, n_critics=1, policy_noise=0.0,
                 policy_delay=1, actor_q="mean"),
    # SAC: the clipped double-Q (min) soft target; beta=0.5 beta_lr=0.05 gives BSAC.
    # Its nets and Adam rates come from the "sac" arch (target entropy -|A|, update.py).
    "sac": dict(beta=0.0, beta_lr=0.0, n_critics=2, policy_noise=0.0,
                policy_delay=1, actor_q="min", tau=0.005),
    # Discrete (issue 13): one Q net with its own target (dqn max, ddqn online
    # argmax); two nets with the min (cdqn, beta 0) or the learned BCDQ mix (bdqn).
    "dqn": dict(beta=1.0, beta_lr=0.0, n_critics=1, **_DISCRETE),
    "ddqn": dict(beta=1.0, beta_lr=0.0, n_critics=1, **_DISCRETE),
    "cdqn": dict(beta=0.0, beta_lr=0.0, n_critics=2, **_DISCRETE),
    "bdqn": dict(beta=0.5, beta_lr=0.05, n_critics=2, **_DISCRETE),
}
_FIELDS = {f.name: f for f in dataclasses.fields(Config)}
_HINTS = typing.get_type_hints(Config)
INT_MAX = 2**31 - 1  # counts index int32 arrays and step counters
# Checked in this order: a key whose default comes from another (beta_update_every
# from episode_length) comes after it, so the error names the key that was given.
_POSITIVE = ("seeds", "total_steps", "num_envs", "batch_size", "buffer_size", "train_frequency",
             "policy_delay", "episode_length", "beta_update_every", "beta_check_every",
             "beta_envs", "eval_every", "eval_episodes", "alpha", "target_every",
             "eps_decay_steps")  # (eps_decay_steps: None, or positive)
_NONNEG = ("checkpoint_every", "time_limit", "warmup_steps", "lr", "beta_lr", "tau",
           "expl_noise", "policy_noise", "noise_clip", "conv", "reset_pool", "fault_bound")


def _kind(name: str):
    """The type of field `name`, without its None (`int | None` -> int)."""
    hint = _HINTS[name]
    return ([t for t in typing.get_args(hint) if t is not type(None)] or [hint])[0]


def _convert(name: str, text: str):
    kind = _kind(name)
    try:
        if kind is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        if kind is int:
            value = float(text.replace("_", ""))
            if value != int(value):
                raise ValueError
            return int(value)
        if kind is float:
            return float(text)
        if typing.get_origin(kind) is tuple:  # 400,300 or 400-300
            if not re.fullmatch(r"\d+([,-]\d+)*", text.replace(" ", "")):
                raise ValueError
            return tuple(int(x) for x in re.split("[,-]", text.replace(" ", "")))
        return text
    except (ValueError, OverflowError):  # OverflowError: int(inf), e.g. seeds=1e400
        tname = ("layer sizes, e.g. 400,300" if typing.get_origin(kind) is tuple
                 else getattr(kind, "__name__", str(kind)))
        raise ConfigError(f"{name}={text!r}: expected {tname}") from None


# Fields the algorithm sets (ALGO_SETTINGS), not keys of the command line.
INTERNAL = ("n_critics", "actor_q")


def keys() -> list[str]:
    """The keys `key=value` may set."""
    return [k for k in _FIELDS if k not in INTERNAL]


def parse_overrides(args: list[str]) -> dict:
    """`["env=hopper", "seeds=10"]` -> typed dict; ConfigError on bad input (an
    unknown key names the closest valid one; a key given twice is refused, not
    silently the last)."""
    out = {}
    for arg in args:
        key, sep, text = arg.partition("=")
        key = key.strip().lstrip("-").replace("-", "_")
        if not sep:
            raise ConfigError(f"{arg!r}: expected key=value")
        if key not in keys():
            raise _unknown(key)
        value = _convert(key, text)
        if key in FOLDER_KEYS:  # a leading ~ is the home folder, also where the shell left
            value = os.path.expanduser(value)  # it (quoted, or zsh's key=~/x)
        if key in out and out[key] != value:
            raise ConfigError(f"{key} given twice ({key}={out[key]!r} and {key}={value!r}); "
                              "keep one")
        out[key] = value
    return out


def _unknown(key: str) -> ConfigError:
    """The error for a key that is not a Config field, naming the closest one (also
    across case: ENV=hopper)."""
    import difflib

    close = difflib.get_close_matches(key.lower(), keys(), n=1, cutoff=0.5)
    return ConfigError(f"unknown key {key!r}; "
                       + (f"did you mean {close[0]!r}?" if close else
                          "python -m jbtd3.run --help lists the keys"))


def _typed(key: str, value):
    """A library caller's value for `key` (resolve's dict): a string is read as on
    the command line; a number, bool or sequence must fit the field's type."""
    if key not in _FIELDS:
        raise _unknown(key)
    if key in INTERNAL:  # as on the command line (keys)
        raise ConfigError(f"{key}: set by algo, not a key")
    kind = _kind(key)
    if value is None and type(None) in typing.get_args(_HINTS[key]):
        return value
    if isinstance(value, str):
        return value if kind is str else _convert(key, value)
    number = isinstance(value, numbers.Real) and not isinstance(value, bool)  # numpy's too
    if kind is bool and isinstance(value, bool):
        return value
    if kind is float and number:
        return float(value)  # a numpy scalar too: config.json is plain JSON
    if kind is int and number and math.isfinite(value) and value == int(value):
        return int(value)
    if typing.get_origin(kind) is tuple and isinstance(value, (tuple, list)) and all(
            isinstance(x, numbers.Integral) and not isinstance(x, bool) for x in value):
        return tuple(int(x) for x in value)
    tname = ("layer sizes, e.g. (400, 300)" if typing.get_origin(kind) is tuple
             else getattr(kind, "__name__", str(kind)))
    raise ConfigError(f"{key}={value!r}: expected {tname}")


def check_names(env, algo) -> None:
    """ConfigError unless env is a built-in env or an own env's spec (not built
    here) and algo a known algorithm."""
    if not envs_lib.is_custom(env) and env not in ENVS:
        raise ConfigError(f"env={env!r}: unknown; allowed: {', '.join(ENVS)}, or your own "
                          "env as module:factory")
    if algo not in ALGOS:
        raise ConfigError(f"algo={algo!r}: unknown; allowed: {', '.join(ALGOS)}")


def _known(env, algo) -> None:
    check_names(env, algo)
    discrete = _traits(env).discrete
    if discrete != (algo in DISCRETE_ALGOS):
        kind, allowed = (("discrete", DISCRETE_ALGOS) if discrete
                         else ("continuous", CONTINUOUS_ALGOS))
        raise ConfigError(f"algo={algo!r} does not fit env={env!r} ({kind} actions); "
                          f"allowed: {', '.join(allowed)}")


def _traits(env: str) -> envs_lib.Traits:
    """envs.traits of env; the user's own env is built here (envs.custom_env, once
    per process), so a spec that does not resolve is a ConfigError."""
    try:
        return envs_lib.traits(env)
    except ValueError as e:
        raise ConfigError(str(e)) from None


def resolve(overrides: dict | None = None) -> Config:
    """Build a full Config from overrides, applying presets; validate it.
    ConfigError for an unknown key or a value of another type (a string is read
    as on the command line: {"seeds": "10"} is seeds=10)."""
    overrides = {k: _typed(k, v) for k, v in (overrides or {}).items()}
    env = overrides.get("env", Config.env)
    algo = overrides.get("algo", Config.algo)
    _known(env, algo)
    values = dict(ENV_PRESETS.get(env, {}))
    if algo == "sac":  # its authors' Adam 3e-4 on every env (humanoid's 1e-4 is TD3's)
        values.pop("lr", None)
    # algo=sac defaults to its own arch; a toy env's preset arch (tiny) still wins.
    arch = overrides.get("arch", values.pop("arch", "sac" if algo == "sac" else Config.arch))
    if arch not in ARCHS:
        raise ConfigError(f"arch={arch!r}: unknown; allowed: {', '.join(ARCHS)}")
    merged = {**ARCHS[arch], **values, **ALGO_SETTINGS[algo], **overrides, "arch": arch}
    merged.setdefault("seeds", 10)
    merged.setdefault("conv", 0)
    merged.setdefault("optimizer", "adam")
    merged.setdefault("total_steps", 1_000_000)
    merged.setdefault("beta_update_every", merged.get("episode_length", 1_000))
    if algo in DISCRETE_ALGOS:
        merged.setdefault("eps_decay_steps", max(1, merged["total_steps"] // 2))
    if "beta_envs" in overrides and merged.get("beta_pairs", Config.beta_pairs) == "replay":
        raise ConfigError(f"beta_envs={overrides['beta_envs']}: only used with "
                          "beta_pairs=greedy")
    merged.setdefault("beta_envs", merged.get("num_envs", Config.num_envs))
    cfg = Config(**merged)
    validate(cfg)
    return cfg


# What the algorithms of one program may differ in: beta, its step size and the
# actor's critic weights are array leaves of the agent state, so btd3 and td3 (and
# fixed-beta variants) are one compiled program with different data.
GROUP_FREE = ("algo", "beta", "beta_lr", "actor_q")


def resolve_group(overrides: dict | None = None) -> list[Config]:
    """`algo=btd3,td3`: one Config per algorithm, in order, for one program whose
    members are algorithms x seeds. A single algo gives a list of one. Raises
    ConfigError for a repeated or unknown algo, or for algorithms whose resolved
    configs differ in anything but GROUP_FREE (a different code path: own program)."""
    overrides = {k: _typed(k, v) for k, v in (overrides or {}).items()}
    names = str(overrides.get("algo", Config.algo)).split(",")
    if len(names) == 1:
        cfgs = [resolve(overrides)]
    else:
        if "" in names or len(set(names)) != len(names):
            raise ConfigError(f"algo={overrides['algo']!r}: expected distinct algorithms, "
                              "comma-separated (e.g. algo=btd3,td3)")
        cfgs = [resolve({**overrides, "algo": a}) for a in names]
        _one_code_path(cfgs, overrides["algo"])
    if cfgs[0].beta_pairs == "greedy" and all(c.beta_lr == 0 for c in cfgs):
        raise ConfigError(f"beta_pairs=greedy with a fixed beta (algo={','.join(names)}, "
                          "beta_lr=0): nothing would read the greedy envs' episodes")
    return cfgs


def _one_code_path(cfgs: list[Config], algos: str) -> None:
    """Raises ConfigError unless the algorithms' configs differ only in GROUP_FREE."""
    first = dataclasses.asdict(cfgs[0])

    def family(algo):  # update.algorithm's code paths
        return "dqn" if algo in DISCRETE_ALGOS else "sac" if algo == "sac" else "td3"

    for cfg in cfgs[1:]:
        if family(cfg.algo) != family(cfgs[0].algo):
            raise ConfigError(
                f"algo={algos}: {cfgs[0].algo} and {cfg.algo} cannot share one "
                f"program: different agents ({family(cfgs[0].algo)} and {family(cfg.algo)} "
                "families); only algorithms of one code path (e.g. btd3,td3) run together")
        other = dataclasses.asdict(cfg)
        diff = [k for k in first if k not in GROUP_FREE and first[k] != other[k]]
        if diff:
            shown = ", ".join(f"{k} ({first[k]!r} vs {other[k]!r})" for k in diff[:3])
            raise ConfigError(
                f"algo={algos}: {cfgs[0].algo} and {cfg.algo} cannot share one "
                f"program: they differ in {shown}; only algorithms of one code path "
                "(e.g. btd3,td3) run together")


def program_config(cfgs: list[Config]) -> Config:
    """The Config a group's program is built from: the first algorithm that learns
    beta (so the beta update is in the program; the others' beta_lr of 0 keeps
    their beta fixed), else the first."""
    return next((c for c in cfgs if c.beta_lr > 0), cfgs[0])


def from_record(rec: dict, overrides: dict | None = None) -> Config:
    """The Config of a run folder's config.json, with resume-time overrides;
    ConfigError if the record is not a valid run's (a damaged file)."""
    values = {k: v for k, v in rec.items() if k in _FIELDS}
    try:
        values["hidden"] = tuple(values["hidden"])
        values.setdefault("conv", 0)  # runs written before these keys existed
        values.setdefault("optimizer", "adam")
        values.setdefault("beta_steps", "per_check")
        values.setdefault("beta_envs", values.get("num_envs", Config.num_envs))
        values.setdefault("fault_bound", 0.0)  # (before it: only non-finite steps faulted)
        values["time_limit"] = 0.0  # a limit applies to the session that set it
        cfg = Config(**{**values, **(overrides or {})})
        validate(cfg)
    except ConfigError:
        raise
    except (KeyError, TypeError, ValueError) as e:  # a key missing, a value of another type
        raise ConfigError(f"not a run's config ({type(e).__name__}: {e})") from None
    return cfg


def validate(cfg: Config) -> None:
    """ConfigError unless cfg is a valid, resolved run's Config."""
    _known(cfg.env, cfg.algo)  # (a config.json may name anything)
    unset = [f.name for f in dataclasses.fields(cfg) if getattr(cfg, f.name) is None
             and f.default is None and (f.name != "eps_decay_steps" or cfg.algo
                                        in DISCRETE_ALGOS)]
    if unset:  # e.g. Config(env="point"): the presets are resolve's
        raise ConfigError(f"{', '.join(unset)}: unset; build the Config with "
                          "jbtd3.resolve({...}), which fills in the env's and the "
                          "algorithm's settings")
    expected = ALGO_SETTINGS[cfg.algo]["n_critics"]
    if cfg.n_critics != expected:
        raise ConfigError(f"n_critics={cfg.n_critics} with algo={cfg.algo}: the algorithm "
                          f"sets it ({expected})")
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{f.name}={value}: must be a finite number")
        if type(value) is int and abs(value) > INT_MAX:
            raise ConfigError(f"{f.name}={value}: too large (at most {INT_MAX:,})")
    for name in _POSITIVE:
        if getattr(cfg, name) is not None and getattr(cfg, name) <= 0:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be positive")
    for name in _NONNEG:
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{name}={getattr(cfg, name)}: must be >= 0")
    if not cfg.hidden or min(cfg.hidden) <= 0:
        raise ConfigError(f"hidden={cfg.hidden}: need positive layer sizes")
    if not 0.0 <= cfg.beta <= 1.0:
        raise ConfigError(f"beta={cfg.beta}: must be in [0, 1]")
    if not 0.0 < cfg.gamma <= 1.0:
        raise ConfigError(f"gamma={cfg.gamma}: must be in (0, 1]")
    allowed_q = ("min",) if cfg.algo == "sac" else ("mean", "first")
    if cfg.actor_q not in allowed_q:
        raise ConfigError(f"actor_q={cfg.actor_q!r} with algo={cfg.algo}: allowed: "
                          f"{', '.join(allowed_q)}")
    if cfg.optimizer not in ("adam", "rmsprop", "adam_flat"):
        raise ConfigError(f"optimizer={cfg.optimizer!r}: allowed: adam, rmsprop, adam_flat")
    if cfg.conv and not _traits(cfg.env).grid:
        raise ConfigError(f"conv={cfg.conv} needs grid observations; env={cfg.env!r} has "
                          f"none (grid envs: {', '.join(GRID_ENVS)}, or your own Env with "
                          "grid=(H, W, C))")
    if cfg.store_sim_state and not _traits(cfg.env).probe:
        raise ConfigError(f"store_sim_state=true with env={cfg.env!r}: the env has no "
                          "sim_state / restore (Env fields) to store and rebuild its state")
    if cfg.target_update not in ("hard", "polyak"):
        raise ConfigError(f"target_update={cfg.target_update!r}: allowed: hard, polyak")
    if cfg.loss not in ("mse", "huber"):
        raise ConfigError(f"loss={cfg.loss!r}: allowed: mse, huber")
    if not (0.0 <= cfg.eps_end <= 1.0 and 0.0 <= cfg.eps_start <= 1.0):
        raise ConfigError(f"eps_start={cfg.eps_start}, eps_end={cfg.eps_end}: must be in [0, 1]")
    if cfg.reset_pool and _traits(cfg.env).keyed:
        raise ConfigError(f"reset_pool={cfg.reset_pool} with env={cfg.env!r}: the env's state "
                          "carries its PRNG key (gymnax; Env.keyed), so pooled restarts would "
                          "replay the same random stream; reset_pool is for Brax and the toy "
                          "envs")
    if cfg.beta_returns not in ("observed", "bootstrap"):
        raise ConfigError(f"beta_returns={cfg.beta_returns!r}: allowed: observed, bootstrap")
    if cfg.beta_pairs not in ("replay", "greedy"):
        raise ConfigError(f"beta_pairs={cfg.beta_pairs!r}: allowed: replay, greedy")
    if cfg.beta_returns == "bootstrap" and cfg.algo == "sac":
        raise ConfigError("beta_returns=bootstrap with algo=sac: the soft value of the final "
                          "state is not defined here; use observed")
    if cfg.beta_pairs == "greedy" and cfg.algo == "sac":
        raise ConfigError("beta_pairs=greedy with algo=sac: its critics estimate the soft "
                          "values of the stochastic policy, not of tanh(mean); use replay")
    if cfg.beta_steps not in ("per_threshold", "per_check"):
        raise ConfigError(f"beta_steps={cfg.beta_steps!r}: allowed: per_threshold, per_check")
    if cfg.beta_step not in ("literal", "normalized"):
        raise ConfigError(f"beta_step={cfg.beta_step!r}: allowed: literal, normalized")
    if cfg.devices != "auto" and not (cfg.devices.isdigit() and int(cfg.devices) > 0):
        raise ConfigError(f"devices={cfg.devices!r}: allowed: auto or a positive count")
    if cfg.physics not in ("fast", "accurate"):
        raise ConfigError(f"physics={cfg.physics!r}: allowed: fast, accurate")
    if cfg.matmul_precision not in ("default", "float32", "bf16"):  # train.NETWORK_PRECISION
        raise ConfigError(f"matmul_precision={cfg.matmul_precision!r}: allowed: default, "
                          "float32, bf16")
    if cfg.progress not in ("auto", "bar", "lines", "off"):
        raise ConfigError(f"progress={cfg.progress!r}: allowed: auto, bar, lines, off")
    if cfg.compile_cache.lower() in ("", "none", "no", "false", "0") or (
            cfg.compile_cache.lower() == "off" and cfg.compile_cache != "off"):
        raise ConfigError(f"compile_cache={cfg.compile_cache!r}: write compile_cache=off for no "
                          "cache, or a path (e.g. ./none) for a folder of that name")
    if cfg.batch_size > cfg.buffer_size:
        raise ConfigError(
            f"batch_size={cfg.batch_size} is larger than buffer_size={cfg.buffer_size}"
        )
    # (only a learned beta reads the window: a fixed one has no beta update in the program)
    if cfg.beta_pairs == "replay" and cfg.beta_lr > 0 and cfg.buffer_rows < cfg.beta_window_rows:
        raise ConfigError(
            f"buffer_size={cfg.buffer_size}: must hold the beta window of "
            f"{cfg.beta_window_rows * cfg.num_envs} transitions"
        )
    if cfg.eval_every < cfg.transitions_per_iter:
        raise ConfigError(
            f"eval_every={cfg.eval_every}: must be >= the {cfg.transitions_per_iter} env "
            f"steps of one iteration (num_envs x steps_per_iter)"
        )
    if cfg.warmup_steps < cfg.batch_size:
        raise ConfigError(
            f"warmup_steps={cfg.warmup_steps}: must be >= batch_size={cfg.batch_size}"
        )
