"""Train a coverage policy: BC pre-training, then MAPPO (Algorithm 1).

    python train.py --config configs/fast_ppo.yaml [--set ppo.iterations=50 ...] [--seeds K]
                    [--out runs/NAME] [--resume] [--no-eval] [--devices N]

Writes into the run directory: config.yaml, metrics.jsonl (one line per seed and iteration),
bc_metrics.json, checkpoints/ (atomic, every ``checkpoint_every`` iterations), policy.msgpack
(policy_seedK.msgpack for K > 0), with DAgger rounds dagger/round_RR.msgpack (the actor after
round RR) and eval/ (the success/convergence table beside the
controller). ``--resume`` continues from the newest readable checkpoint;
``--set init_from=RUN_DIR_OR_CKPT`` starts PPO from another run's actor and critic (BC skipped);
a policy file (e.g. ``policies/residual.msgpack``) gives the actor only, with a fresh critic
(``--set ppo.actor_warmup=K`` fits it alone for the first K iterations).

``--devices N`` (default: all visible) trains data-parallel: the environment batch is split over
the devices, parameters are replicated and gradients all-reduced (same result as one device).
Multi-host: with JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID (or under Slurm /
Open MPI) every host runs this same command; process 0 writes the run directory.
"""

from jaxcover.traincli import (  # noqa: F401  (the names tests and tools use from train.py)
    Logger,
    check_out_dir,
    main,
    parse_args,
    trim_metrics,
    write_dagger_actors,
)

if __name__ == "__main__":
    main()
