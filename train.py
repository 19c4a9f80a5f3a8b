"""Train a coverage policy: BC pre-training, then MAPPO (Algorithm 1).

    python train.py --config configs/mappo.yaml [--set KEY=VALUE ...] [--seeds K] [--out DIR]
                    [--resume] [--no-eval] [--devices N]

The run directory and every option: ``python train.py --help`` (jaxcover.traincli).
"""

from jaxcover.rundir import (  # noqa: F401  (the names tests and tools use from train.py)
    Logger,
    check_out_dir,
    trim_metrics,
    write_dagger_actors,
)
from jaxcover.traincli import main, parse_args  # noqa: F401

if __name__ == "__main__":
    main()
