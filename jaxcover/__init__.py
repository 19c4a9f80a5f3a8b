"""jaxcover: multi-agent coverage of polygons, the classical controller and learned policies (JAX).

The public face, for library use::

    import jaxcover

    cfg = jaxcover.load_config("configs/smoke.yaml")
    trainer = jaxcover.make_train(cfg)  # BC pre-training and PPO, jit-able
    env = jaxcover.CoverageEnv(cfg.env)

The modules hold the rest: :mod:`jaxcover.env` (the environment), :mod:`jaxcover.controller`,
:mod:`jaxcover.layout` and :mod:`jaxcover.planner` (classical policies),
:mod:`jaxcover.networks`, :mod:`jaxcover.bc` and :mod:`jaxcover.ppo` (learning),
:mod:`jaxcover.checkpoint` (policy files), :mod:`jaxcover.rollout`,
:mod:`jaxcover.evaluation` (the Table 1 protocol), :mod:`jaxcover.methods` (what it compares)
and :mod:`jaxcover.report` (tables and results files).
"""

from jaxcover.checkpoint import load_policy
from jaxcover.config import TrainConfig, load_config
from jaxcover.controller import make_controller_policy
from jaxcover.env import CoverageEnv, EnvConfig, make_params
from jaxcover.methods import evaluate_methods, evaluate_policy_file, load_policy_for_eval
from jaxcover.ppo import make_train

__all__ = [
    "CoverageEnv",
    "EnvConfig",
    "TrainConfig",
    "evaluate_methods",
    "evaluate_policy_file",
    "load_config",
    "load_policy",
    "load_policy_for_eval",
    "make_controller_policy",
    "make_params",
    "make_train",
]
