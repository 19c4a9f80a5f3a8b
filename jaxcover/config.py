"""Typed configuration: the schema (frozen dataclasses, one per YAML section), loaded from YAML
with strict validation.

Unknown keys, wrong types and bad values are errors that name the offending key. Dotted
overrides (``--set ppo.iterations=10``) are parsed as YAML scalars/lists
(:mod:`jaxcover.settings`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal

import yaml

from jaxcover.controller import ControllerConfig
from jaxcover.env import EnvConfig
from jaxcover.metrics import PHI_THRESHOLD
from jaxcover.networks import NetworkConfig
from jaxcover.settings import (  # noqa: F401  (parse_settings: re-exported)
    ConfigError,
    apply_overrides,
    parse_settings,
    parse_yaml,
)
from jaxcover.tasks import split_spec


def _check_specs(key: str, specs) -> None:
    """Each entry looks like 'domain:agents' (:func:`jaxcover.tasks.split_spec`) with a positive
    count (the domain names and the counts against env.max_agents are checked when the tasks
    are built)."""
    for spec in specs:
        try:
            n = split_spec(spec)[1]
        except ValueError:
            n = 0
        if n < 1:
            raise ConfigError(
                f"{key}: entry {spec!r} must look like 'domain:agents' with agents >= 1, "
                "e.g. 'square:9'"
            )


@dataclass(frozen=True)
class BCConfig:
    """Behaviour-cloning pre-training (Algorithm 1, line 1; eqn:bc_loss)."""

    enabled: bool = True
    trajectories: int = 10000  # expert trajectories (the classical controller by default)
    envs: tuple[str, ...] = ("square:6", "square:8", "square:9")  # "domain:agents"
    steps: int = 20000  # minibatch SGD steps (actor and critic together)
    batch_size: int = 512  # states per minibatch (all agents of each state)
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    critic: bool = True  # also pre-train the critic on individual MC returns
    # DAgger (beyond the paper; 0 = plain BC as in the paper): rounds of actor rollouts on
    # dagger_trajectories tasks, their states labelled by the expert (bc.expert) and added to
    # the data set, then dagger_steps more SGD steps on the aggregate.
    dagger_rounds: int = 0
    dagger_trajectories: int = 1000
    dagger_steps: int = 2000
    # The demonstrator (beyond the paper: "planner" is jaxcover.planner, minimum-Phi targets
    # with assignment and tracking, configured in the top-level planner section).
    expert: Literal["controller", "planner"] = "controller"

    def __post_init__(self):
        if self.trajectories <= 0 or self.steps < 0 or self.batch_size <= 0:
            raise ConfigError("bc.trajectories and bc.batch_size must be positive, bc.steps >= 0")
        if self.dagger_rounds < 0 or self.dagger_trajectories <= 0 or self.dagger_steps < 0:
            raise ConfigError(
                "bc.dagger_rounds and bc.dagger_steps must be >= 0, bc.dagger_trajectories > 0"
            )
        if self.actor_lr < 0 or self.critic_lr < 0:
            raise ConfigError("bc.actor_lr and bc.critic_lr must be >= 0")
        if self.enabled and self.steps == 0 and self.dagger_rounds > 0:
            raise ConfigError(
                "bc.dagger_rounds > 0 needs bc.steps > 0: with bc.steps = 0 pre-training, "
                "DAgger included, is skipped"
            )
        if self.enabled and not self.envs:
            raise ConfigError(
                "bc.envs must list at least one 'domain:agents' (or bc.enabled: false)"
            )
        _check_specs("bc.envs", self.envs)


# 12 environments across 6, 8 and 9 agents (paper Sec. V). Only (domain, n) pairs that admit an
# l_d-subcover (estimated min Phi < 0.15, jaxcover.subcover) are used: among the built-in domains
# that leaves 3 pairs at n = 9, 5 at n = 8 and 2 at n = 6, so two pairs appear twice.
PAPER_ENVS = (
    "square:9",
    "pentagon:9",
    "train_random104:9",
    "square:9",
    "heptagon:8",
    "square:8",
    "pentagon:8",
    "train_random107:8",
    "train_random108:8",
    "pentagon:6",
    "hexagon:6",
    "hexagon:6",
)


@dataclass(frozen=True)
class PPOConfig:
    """MAPPO with parameter sharing (Algorithm 1; eqn:clip, eqn:cli)."""

    iterations: int = 500
    envs: tuple[str, ...] = PAPER_ENVS  # one "domain:agents" per parallel environment
    episodes_per_env: int = 4
    actor_lr: float = 1e-4
    critic_lr: float = 5e-4
    clip_eps: float = 0.2
    gamma: float = 0.99
    epochs: int = 4
    minibatches: int = 4
    subsample: float = 1.0  # fraction of the collected states used in each epoch (random)
    ent_coef: float = 0.01
    actor_grad_clip: float = 200.0
    critic_grad_clip: float = 500.0
    advantage: Literal["mc", "gae"] = "mc"
    gae_lambda: float = 0.95
    normalize_advantage: bool = True
    # Scope of the advantage standardisation: "batch" (all samples), "env" (per environment,
    # the released code's choice) or "timestep" (each time step weighs equally, so the late,
    # small-reward phase of an episode is not drowned by the early outside penalties).
    advantage_norm: Literal["batch", "env", "timestep"] = "batch"
    # Every eval_every iterations (0: never) the actor's mean action is rolled out on the
    # training environments from fixed start states (seed eval_seed): eval_success_rate and
    # eval_convergence_time in metrics.jsonl.
    eval_every: int = 1
    eval_seed: int = 12345
    reward_scale: float = 0.01  # rewards are multiplied by this before returns are formed
    # "potential": the env's R^i (eqn:reward-i). "time" (beyond the paper): -1 per step with
    # Phi >= 0.15, shared by the agents (losses.time_reward), i.e. the convergence time itself.
    objective: Literal["potential", "time"] = "potential"
    # objective "time": coef of the shaping coef * (gamma psi' - psi), psi = -log(max(Phi, 0.15)
    # / 0.15) (losses.log_phi_shaping; 0: off); ~ the steps per e-fold of Phi (controller: 17)
    phi_shaping: float = 0.0
    # objective "time": an episode still at Phi >= 0.15 after its last step (a failure) costs
    # this many steps more (losses.failure_penalty), so that PPO does not buy a lower mean time
    # with fewer successes (0: off).
    fail_penalty: float = 0.0
    # Beyond the paper, with network.learn_gains: each episode draws the controller's log-gains
    # once, from N(gain_rate * theta, gain_noise^2), and the gains learn from an episodic
    # clipped surrogate on its return (losses.episodic_gain_loss); 0: theta learns from the
    # per-step surrogate alone.
    gain_noise: float = 0.0
    anneal_lr: bool = False
    # Beyond the paper: the first actor_warmup iterations update the critic only (a fresh critic
    # learns the warm-started actor's values before the actor follows its advantages).
    actor_warmup: int = 0

    def __post_init__(self):
        if self.iterations < 0 or self.episodes_per_env <= 0 or self.epochs <= 0:
            raise ConfigError("ppo.iterations >= 0, ppo.episodes_per_env and ppo.epochs > 0")
        if self.actor_warmup < 0:
            raise ConfigError(f"ppo.actor_warmup must be >= 0, got {self.actor_warmup}")
        if self.minibatches <= 0:
            raise ConfigError("ppo.minibatches must be positive")
        if not 0 < self.subsample <= 1:
            raise ConfigError(f"ppo.subsample must be in (0, 1], got {self.subsample}")
        if not 0 < self.gamma <= 1:
            raise ConfigError(f"ppo.gamma must be in (0, 1], got {self.gamma}")
        if self.objective not in ("potential", "time"):
            raise ConfigError(
                f"ppo.objective must be 'potential' or 'time', got {self.objective!r}"
            )
        if self.advantage_norm not in ("batch", "env", "timestep"):
            raise ConfigError(
                f"ppo.advantage_norm must be 'batch', 'env' or 'timestep', got {self.advantage_norm!r}"
            )
        if self.phi_shaping < 0:
            raise ConfigError(f"ppo.phi_shaping must be >= 0, got {self.phi_shaping}")
        if self.fail_penalty < 0:
            raise ConfigError(f"ppo.fail_penalty must be >= 0, got {self.fail_penalty}")
        if self.gain_noise < 0:
            raise ConfigError(f"ppo.gain_noise must be >= 0, got {self.gain_noise}")
        if self.eval_every < 0:
            raise ConfigError(f"ppo.eval_every must be >= 0, got {self.eval_every}")
        if self.advantage not in ("mc", "gae"):
            raise ConfigError(f"ppo.advantage must be 'mc' or 'gae', got {self.advantage!r}")
        if not self.envs:
            raise ConfigError("ppo.envs must list at least one 'domain:agents'")
        _check_specs("ppo.envs", self.envs)
        if self.clip_eps <= 0:
            raise ConfigError(f"ppo.clip_eps must be > 0, got {self.clip_eps}")
        if self.actor_lr < 0 or self.critic_lr < 0:
            raise ConfigError("ppo.actor_lr and ppo.critic_lr must be >= 0")
        if not 0 <= self.gae_lambda <= 1:
            raise ConfigError(f"ppo.gae_lambda must be in [0, 1], got {self.gae_lambda}")
        if self.ent_coef < 0:
            raise ConfigError(f"ppo.ent_coef must be >= 0, got {self.ent_coef}")
        if self.actor_grad_clip <= 0 or self.critic_grad_clip <= 0:
            raise ConfigError("ppo.actor_grad_clip and ppo.critic_grad_clip must be positive")
        if self.reward_scale <= 0:
            raise ConfigError(f"ppo.reward_scale must be > 0, got {self.reward_scale}")


@dataclass(frozen=True)
class EvalConfig:
    episodes: int = 1000
    agents: tuple[int, ...] = (5, 6, 7, 8, 9)
    domains: str = "train"

    def __post_init__(self):
        if self.episodes < 1:
            raise ConfigError(f"eval.episodes must be >= 1, got {self.episodes}")
        if not self.agents or min(self.agents) < 2 or len(set(self.agents)) < len(self.agents):
            raise ConfigError(f"eval.agents must list distinct counts >= 2, got {self.agents}")


@dataclass(frozen=True)
class PlannerConfig:
    """The planner expert (:mod:`jaxcover.planner`, ``bc.expert: planner``)."""

    gain: float = 4.0  # k: velocity-tracking gain (1/s)
    alpha: float = 0.5  # braking margin: plan with alpha * a_max
    blend: float = 0.5  # metres from the target where the controller takes over
    sweeps: int = 3  # pairwise-swap passes per agent
    seed: int = 0  # of the multi-start minimum-Phi descent that gives the targets

    def __post_init__(self):
        if self.gain <= 0 or not 0 < self.alpha <= 1 or self.blend <= 0 or self.sweeps < 0:
            raise ValueError(
                "planner needs gain > 0, 0 < alpha <= 1, blend > 0 and sweeps >= 0, got "
                f"gain={self.gain}, alpha={self.alpha}, blend={self.blend}, sweeps={self.sweeps}"
            )


@dataclass(frozen=True)
class LayoutConfig:
    """The per-episode layout (:mod:`jaxcover.layout`): its planning and its tracking law."""

    # Defaults chosen on seed 1's start lines (Table 1's are seed 0): a 64-point lattice, 60
    # Lloyd iterations and 2000 descent steps with 1 restart planned 64% of the n = 7 episodes
    # usable in 16 s; these with 12 restarts 97.6% in 26 s (select "lowest") or 6.2 s
    # ("first"), and with up to 48 ("first") 100.0% in 7.3 s, 2.5 restarts drawn per episode.
    grid: int = 32  # lattice points per side for the Voronoi cells
    jitter: float = 0.05  # fixed offsets (x l_d) that break a collinear start's symmetry
    restarts: int = 48  # at most this many fixed offset draws (see select)
    lloyd_iters: int = 30
    descent_steps: int = 250
    lr: float = 0.05  # Adam's initial step (m), cosine-decayed to 1e-3 of it
    select: str = "first"  # "first" usable restart in draw order, or the "lowest" Phi of all
    # A layout is usable below Phi = 0.15 - margin. 0: the settle profile below ends the
    # tracking chatter that would fail near-threshold plans; 0.01 makes train_random107/5 (min
    # Phi 0.1447) unusable: 50% at n = 5 on seed 1.
    margin: float = 0.0
    sweeps: int = 10  # assignment swap passes per agent (enough to converge from a start line)
    gain: float = 8.0  # tracking law: k (1/s)
    alpha: float = 0.4  # tracking law: braking margin
    # tracking law: v_ref <= settle |e| near the target (1/s; 0: the sqrt profile alone, which
    # chatters by ~4 mm at dt = 0.1 s and fails near-threshold layouts)
    settle: float = 6.0

    def __post_init__(self):
        numbers = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        bad = [k for k, v in numbers.items() if isinstance(v, float) and not math.isfinite(v)]
        if bad:  # NaN passes every "< 0" below: a NaN margin or lr left no plan usable
            raise ValueError(f"layout settings {bad} must be finite numbers, got {self}")
        if (
            min(self.grid, self.lloyd_iters, self.restarts) < 1
            or min(self.descent_steps, self.sweeps, self.jitter, self.margin, self.settle) < 0
        ):
            raise ValueError(
                "layout needs grid, lloyd_iters, restarts >= 1 and descent_steps, sweeps, jitter, "
                "margin, settle >= 0, "
                f"got {self}"
            )
        if self.lr <= 0 or self.gain <= 0 or not 0 < self.alpha <= 1:
            raise ValueError(f"layout needs lr > 0, gain > 0 and 0 < alpha <= 1, got {self}")
        if self.select not in SELECT_MODES:
            raise ValueError(f"layout select must be one of {SELECT_MODES}, got {self.select!r}")

    @property
    def usable_below(self) -> float:
        """A layout with Phi below this is usable (the success threshold less the margin)."""
        return PHI_THRESHOLD - self.margin


SELECT_MODES = ("first", "lowest")


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    env: EnvConfig = field(default_factory=EnvConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)  # for bc.expert = planner
    # the per-episode layout of network.obs_plan actors (and of eval.py --layout switch)
    layout: LayoutConfig = field(default_factory=LayoutConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    bc: BCConfig = field(default_factory=BCConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint_every: int = 25  # iterations between checkpoints (and host syncs)
    log_every: int = 1  # iterations between rows of metrics.jsonl (the last one is always written)
    # Warm start: actor and critic from this checkpoint (or a run directory's newest one)
    # instead of BC pre-training; fresh optimiser states. E.g. sweep PPO settings from one BC.
    init_from: str | None = None
    # The source's network section, its observation settings (env.obs_rays, env.obs_ray_range)
    # and, for a residual actor, its base controller's gains must equal this run's (they
    # change what the same weights compute); false loads it anyway.
    init_from_strict: bool = True

    def __post_init__(self):
        if self.network.a_max != self.env.a_max:
            raise ConfigError(
                f"network.a_max ({self.network.a_max}) must equal env.a_max ({self.env.a_max})"
            )
        if self.ppo.gain_noise > 0 and not self.network.learn_gains:
            raise ConfigError("ppo.gain_noise needs network.learn_gains: true")
        if not 0 <= self.seed < 2**32:  # a PRNGKey keeps 32 bits: larger seeds repeat smaller ones
            raise ConfigError(f"seed must be in 0..{2**32 - 1}, got {self.seed}")
        if self.checkpoint_every <= 0:
            raise ConfigError("checkpoint_every must be positive")
        if self.log_every <= 0:
            raise ConfigError("log_every must be positive")
        checked = [("ppo.envs", self.ppo.envs)]  # the tasks make_train builds
        if self.bc.enabled:
            checked.append(("bc.envs", self.bc.envs))
        for key, specs in checked:
            for spec in specs:
                if split_spec(spec)[1] > self.env.max_agents:
                    raise ConfigError(
                        f"{key}: entry {spec!r} has more agents than env.max_agents="
                        f"{self.env.max_agents}; raise env.max_agents or drop the entry"
                    )


# --------------------------------------------------------------------------------------------
# Conversion
# --------------------------------------------------------------------------------------------


# the float keys that may be .inf (no bound); every other float must be finite
_INFINITE_OK = frozenset({"env.v_max", "env.a_max", "network.a_max"})


def _coerce(tp, value, path: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"config key {path!r} must be a mapping, got {value!r}")
        return from_dict(tp, value, path)
    if origin is Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(
                f"config key {path!r} must be one of {typing.get_args(tp)}, got {value!r}"
            )
        return value
    if origin is tuple:
        if isinstance(value, str) or not isinstance(value, list | tuple):
            raise ConfigError(f"config key {path!r} must be a list, got {value!r}")
        (elt,) = typing.get_args(tp)[:1]
        return tuple(_coerce(elt, v, f"{path}[{i}]") for i, v in enumerate(value))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(args[0], value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {path!r} must be true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {path!r} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"config key {path!r} must be a number, got {value!r}")
        value = float(value)
        # NaN passes every "x <= 0" check below it; infinity is meaningful only as an absent
        # bound on the dynamics (the released code's unbounded double integrator)
        if math.isnan(value) or (math.isinf(value) and path not in _INFINITE_OK):
            raise ConfigError(f"config key {path!r} must be a finite number, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key {path!r} must be a string, got {value!r}")
        return value
    return value


# Options that no longer exist, with the value that meant "off". Saved configs (policy files,
# a run's config.yaml) still hold them: at that value the key is dropped on reading, at any
# other the config is refused (what it describes cannot be built any more).
REMOVED_OPTIONS: dict[str, Any] = {
    "network.actor_encoder": "lstm",
    "network.lstm_nearest": 0,
    "network.ld_units": False,
    "network.residual_gate_phi": 0.0,
    "network.residual_settle": 1.0,
    "network.residual_settle_ratio": 4.0,
    "bc.expert_avoid": 0.0,
    "ppo.reward_log_scale": 0.0,
    # s^i's unit vector is the paper's d/|d|; policy files and configs saved with the option
    # carry obs_direction: paper in both sections
    "env.obs_direction": "paper",
    "controller.obs_direction": "paper",
}
# Options folded into another key: old key -> (new key in the same section, {old value: new
# value}). A saved config with the old key reads as the new one; both at odds is refused.
RENAMED_OPTIONS: dict[str, tuple[str, dict]] = {
    "ppo.per_timestep_advantage": ("advantage_norm", {True: "timestep", False: None}),
}


def _is_removed_default(key: str, value) -> bool:
    """Whether ``value`` of the removed option ``key`` is its old default (bools and numbers
    are not mixed up: 0 is not false)."""
    old = REMOVED_OPTIONS[key]
    return isinstance(value, bool) == isinstance(old, bool) and value == old


def from_dict(cls, data: dict[str, Any], path: str = ""):
    """Build dataclass ``cls`` from a nested dict; unknown keys are errors, except a
    :data:`REMOVED_OPTIONS` key at its old default, which is dropped."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    data = dict(data)
    for k in list(data):
        if k not in names:
            full = f"{path}.{k}" if path else k
            if full in RENAMED_OPTIONS:
                new, values = RENAMED_OPTIONS[full]
                old = data.pop(k)
                if not isinstance(old, bool) or old not in values:
                    raise ConfigError(f"config key {full!r} must be true or false, got {old!r}")
                value = values[old]
                if value is not None:
                    if data.get(new, value) != value:
                        raise ConfigError(
                            f"config key {full!r}: {old!r} means {new}: {value!r}, but "
                            f"{path}.{new} is {data[new]!r}"
                        )
                    data[new] = value
                continue
            if full in REMOVED_OPTIONS:
                if not _is_removed_default(full, data[k]):
                    raise ConfigError(
                        f"config key {full!r} sets a removed option to {data[k]!r}: only its "
                        f"default {REMOVED_OPTIONS[full]!r} can still be read"
                    )
                del data[k]
                continue
            raise ConfigError(f"unknown config key {full!r} (known: {', '.join(sorted(names))})")
    kwargs = {k: _coerce(hints[k], v, f"{path}.{k}" if path else k) for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(f"bad value in config section {path or 'top level'!r}: {e}") from None


def to_dict(cfg) -> dict[str, Any]:
    def conv(x):
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple):
            return [conv(v) for v in x]
        return x

    return conv(cfg)


def load_config(path: str | None = None, overrides: list[str] | None = None) -> TrainConfig:
    data: dict[str, Any] = {}
    if path is not None:
        try:
            with open(path) as f:
                text = f.read()
        except OSError as e:
            raise ConfigError(f"cannot read config file {path!r}: {e}") from None
        data = parse_yaml(text, f"config file {path!r}", "is not valid YAML", sep=" ")
        if data is None:  # an empty file (or comments only) would run every default silently
            raise ConfigError(
                f"config file {path!r} is empty: it sets nothing, and the defaults are a full "
                f"run ({PPOConfig.iterations} PPO iterations after BC on "
                f"{BCConfig.trajectories} trajectories); write the settings in it (e.g. start "
                "from configs/fast.yaml), or '{}' to train with every default"
            )
        if not isinstance(data, dict):
            raise ConfigError(f"config file {path!r} must hold a mapping at the top level")
    data = apply_overrides(data, overrides or [])
    for section in ("env", "network", "controller"):
        if not isinstance(data.get(section) or {}, dict):
            raise ConfigError(f"config key {section!r} must be a mapping, got {data[section]!r}")
    # a_max is shared by env and network unless set explicitly for the network
    env_amax = (data.get("env") or {}).get("a_max")
    if env_amax is not None and "a_max" not in (data.get("network") or {}):
        data.setdefault("network", {})
        data["network"] = {**data["network"], "a_max": env_amax}
    return from_dict(TrainConfig, data)


def save_config(cfg: TrainConfig, path: str) -> None:
    with open(path, "w") as f:
        yaml.safe_dump(to_dict(cfg), f, sort_keys=False)
