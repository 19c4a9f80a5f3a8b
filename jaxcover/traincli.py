"""``python train.py``: train a coverage policy: BC pre-training, then MAPPO (Algorithm 1).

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

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from jaxcover import checkpoint as ckpt
from jaxcover import domains as D
from jaxcover import parallel, ppo, tasks
from jaxcover.config import ConfigError, load_config, save_config, to_dict
from jaxcover.methods import evaluate_policy_file
from jaxcover.report import format_table
from jaxcover.rundir import Logger, check_out_dir, trim_metrics, write_dagger_actors


def parse_args(argv=None):
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--config", default="configs/fast.yaml", help="YAML config (default: configs/fast.yaml)"
    )
    ap.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key"
    )
    ap.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="train K seeds at once with jax.vmap (seed index 0 is the single-seed run)",
    )
    ap.add_argument("--out", default=None, help="run directory (default: runs/<config>-seed<seed>)")
    ap.add_argument(
        "--resume", action="store_true", help="continue from the newest checkpoint in --out"
    )
    ap.add_argument("--no-eval", action="store_true", help="skip the final evaluation table")
    ap.add_argument("--eval-episodes", type=int, default=None, help="override eval.episodes")
    ap.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="N",
        help="data-parallel over N devices (default: all visible; on CPU emulate them with "
        "XLA_FLAGS=--xla_force_host_platform_device_count=N)",
    )
    return ap.parse_args(argv)


def main(argv=None):
    t_proc = time.perf_counter()  # time-to-bar counts from here (bench/time_to_bar.py)
    args = parse_args(argv)
    try:
        multihost = parallel.maybe_initialize_distributed()  # before any device is touched
        parallel.enable_compilation_cache()
    except ValueError as e:
        sys.exit(f"error: {e}")
    main_proc = parallel.is_main_process()

    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as e:
        sys.exit(f"config error: {e}")
    if args.seeds < 1:
        sys.exit("--seeds must be >= 1")
    if args.eval_episodes is not None and args.eval_episodes < 1:
        sys.exit(f"--eval-episodes must be >= 1, got {args.eval_episodes}")
    try:
        mesh = parallel.make_mesh(args.devices)
        parallel.check_divisible(
            tasks.count_envs(cfg.ppo.envs, cfg.ppo.episodes_per_env),
            mesh,
            "the environment batch (ppo.envs, sets expanded, x ppo.episodes_per_env)",
        )
    except ValueError as e:
        sys.exit(f"error: {e}")
    stem = os.path.splitext(os.path.basename(args.config))[0]
    out = args.out or os.path.join("runs", f"{stem}-seed{cfg.seed}")
    try:
        check_out_dir(out)
    except ValueError as e:
        sys.exit(f"error: {e}")
    if not args.no_eval:  # the final evaluation's settings, checked before training
        try:
            D.load_domains(cfg.eval.domains)
        except ValueError as e:
            sys.exit(f"config error: eval.domains: {e}")
        if max(cfg.eval.agents) > cfg.env.max_agents:
            sys.exit(
                f"config error: eval.agents: wrong agent count {max(cfg.eval.agents)}, "
                f"env.max_agents is {cfg.env.max_agents}"
            )
    existing = ckpt.list_checkpoints(out)
    if existing and not args.resume:
        sys.exit(
            f"run directory {out!r} already has checkpoints: pass --resume, or choose another --out"
        )

    K = args.seeds
    n_env = tasks.count_envs(cfg.ppo.envs, cfg.ppo.episodes_per_env)
    steps_per_iter = n_env * cfg.env.max_steps
    # seed index 0 of --seeds K is the single-seed run of the same config; the others get
    # independent keys (ppo.seed_keys)
    keys = ppo.seed_keys(cfg.seed, K)
    tags = jnp.arange(K, dtype=jnp.int32)
    logger = None  # attached once the start iteration is known (after --resume)
    if cfg.bc.enabled and cfg.bc.expert == "planner" and not cfg.init_from:
        try:
            bc_pairs = tasks.spread_specs(cfg.bc.envs, cfg.bc.trajectories)
        except ValueError as e:
            sys.exit(f"config error: {e}")
    dagger_log, bc_clock = [], [time.perf_counter()]  # the learner after each DAgger fit

    def bc_log(m):  # called from inside the jitted BC + DAgger (one call per fit, per seed)
        row = {k: np.asarray(v).tolist() for k, v in m.items()}
        row["seconds"] = round(time.perf_counter() - bc_clock[0], 1)
        row["seconds_since_start"] = round(time.perf_counter() - t_proc, 1)  # train.py's start
        dagger_log.append(row)
        who = f"seed index {row.get('seed', 0)}, " if K > 1 else ""  # of --seeds K
        print(
            f"  {who}after {row['round']}/{cfg.bc.dagger_rounds} DAgger "
            f"rounds ({row['seconds']:.0f}s): learner success {row['success_rate']:.1%}, "
            f"convergence time {row['convergence_time']:.2f} s",
            flush=True,
        )

    try:  # what the config alone cannot check: domain names, counts, batch sizes
        trainer = ppo.make_train(
            cfg,
            log_fn=(lambda m: logger(m)) if main_proc else None,
            mesh=mesh,
            bc_log_fn=bc_log if main_proc else None,
        )
    except ValueError as e:
        sys.exit(f"config error: {e}")

    # One fresh state per seed. lax.map, not vmap: on a multi-device mesh the vmapped network
    # initialisation never returned (jax 0.10, emulated CPU devices, --seeds 2 --devices 2),
    # while the mapped one runs and gives bit-identical states (checked: planner, fast, fast_ppo,
    # paper and smoke configs).
    def init_all(keys, tags):
        return jax.lax.map(lambda kt: trainer.init_bc_free(kt[0]).replace(tag=kt[1]), (keys, tags))

    template = jax.eval_shape(init_all, keys, tags)  # shapes only: nothing is computed
    warm = None
    if cfg.init_from and not (args.resume and existing):  # checked before anything is written
        try:
            warm = ckpt.load_init_params(cfg.init_from, template, cfg)
        except ValueError as e:
            sys.exit(f"error: {e}")
    cfg_path = os.path.join(out, "config.yaml")
    if args.resume and os.path.exists(cfg_path):
        try:
            saved = load_config(cfg_path)
        except ConfigError as e:
            sys.exit(f"--resume: the saved config cannot be read: {e}")
        a, b = to_dict(saved), to_dict(cfg)
        a["ppo"]["iterations"] = b["ppo"]["iterations"]
        if a != b:
            sys.exit(
                f"--resume: config differs from the one saved in {cfg_path}; resume with that config"
            )
        if saved.ppo.iterations != cfg.ppo.iterations:
            # Extending a run is exact unless the learning rate is annealed over the planned
            # number of iterations (shortening one past its newest checkpoint is refused below).
            if cfg.ppo.anneal_lr:
                sys.exit(
                    "--resume: ppo.iterations differs from the saved run and ppo.anneal_lr is on "
                    "(the schedule depends on it); resume with the saved ppo.iterations"
                )
            if main_proc:
                print(f"--resume: ppo.iterations {saved.ppo.iterations} -> {cfg.ppo.iterations}")

    # --resume: the newest checkpoint that fits this run, read before anything is written. If
    # checkpoints exist but none fits, stop: starting over would overwrite them.
    start, found = 0, None
    if args.resume:
        code = -1  # -1: no checkpoint, -2: checkpoints but none readable, else the iteration
        if main_proc and existing:
            found = ckpt.latest_checkpoint(out, template)
            code = found[0] if found is not None else -2
        if multihost:  # process 0's checkpoint for everyone (no shared filesystem needed)
            code = int(multihost_utils.broadcast_one_to_all(np.int32(code)))
            if code >= 0:
                zeros = jax.tree.map(lambda x: np.zeros(x.shape, x.dtype), template)
                found = (code, multihost_utils.broadcast_one_to_all(found[1] if found else zeros))
        if code == -2:
            sys.exit(
                f"--resume: none of the {len(existing)} checkpoints in {out}/checkpoints can be "
                "read into this run (reasons above); nothing was changed. Resume with the "
                "run's own --seeds and config, or choose another --out"
            )
        if code > cfg.ppo.iterations:
            sys.exit(
                f"--resume: the newest checkpoint in {out} is at iteration {code}, past "
                f"ppo.iterations={cfg.ppo.iterations}; nothing was changed. For an earlier "
                f"iteration's actor: python -m jaxcover.export {out} --iteration N --out FILE"
            )
    if main_proc:
        try:
            os.makedirs(out, exist_ok=True)
            save_config(cfg, cfg_path)
        except OSError as e:
            sys.exit(f"error: cannot write the run directory {out!r}: {e}")
        print(f"devices: {parallel.describe(mesh)}")

    keys, tags = parallel.replicate((keys, tags), mesh)  # inputs of the sharded programs
    state = None
    if found is not None:
        start, state = found
        state = parallel.replicate(state, mesh)
        if main_proc:
            print(f"resumed from iteration {start} ({out}/checkpoints)")
    metrics_path = os.path.join(out, "metrics.jsonl")
    if main_proc and args.resume:
        for path in ckpt.remove_stray_tmp(out):
            print(f"--resume: removed {path} (a write that a killed run left unfinished)")
        # rows logged after the checkpoint are logged again; iteration 0's row (the start's
        # evaluation) is written after checkpoint 0, so a resume from there writes it again
        dropped = trim_metrics(metrics_path, start if start > 0 else -1)
        if dropped:
            print(
                f"--resume: dropped {dropped} rows of metrics.jsonl logged after the checkpoint "
                f"at iteration {start} (they are logged again)"
            )
    elif main_proc and os.path.exists(metrics_path):
        # a fresh run in a directory without checkpoints: an earlier run's rows are not its own
        dropped = trim_metrics(metrics_path, -1)
        if dropped:
            print(f"dropped {dropped} rows of metrics.jsonl from an earlier run with no checkpoint")
    if main_proc:
        logger = Logger(
            metrics_path,
            cfg.ppo.iterations,
            K,
            steps_per_iter,
            start,
            cfg.log_every,
        )
    if state is None and warm is None and cfg.bc.enabled and cfg.bc.steps > 0:
        # BC will run: its expert first (a planner's minimum-Phi targets, host-side), outside
        # the training clocks below, as when make_train built it; a resume past BC skips it
        if main_proc and cfg.bc.expert == "planner":
            n_pairs = len({(d.name, n) for d, n in bc_pairs})
            print(f"planner expert: minimum-Phi targets for {n_pairs} pairs (about 1 s each) ...")
        trainer.bc_expert()
    # training time over every segment of a resumed run (train_seconds.json, rewritten at each
    # checkpoint), so that policy.msgpack's train_seconds is the whole run's
    clock_path = os.path.join(out, "train_seconds.json")
    prior = 0.0
    policy_path = os.path.join(out, "policy.msgpack")
    if state is not None and os.path.exists(clock_path):
        try:
            with open(clock_path) as f:
                prior = float(json.load(f)["seconds"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            print(f"warning: unreadable {clock_path} ({e}); train_seconds counts this run only")
    elif state is not None and os.path.exists(policy_path):  # a run from before the clock file
        try:
            prior = float(ckpt.load_policy(policy_path)[2].get("train_seconds", 0.0))
        except (ValueError, TypeError) as e:
            print(f"warning: {e}; train_seconds counts this run only")
    t_start = time.perf_counter()

    def save_clock(iteration):
        seconds = prior + time.perf_counter() - t_start
        ckpt.atomic_write(
            clock_path, json.dumps({"seconds": seconds, "iteration": iteration}).encode()
        )
        return seconds

    if state is None:
        t0 = time.perf_counter()
        state = jax.jit(init_all)(keys, tags)
        if warm is not None:
            state = ppo.warm_start(state, *parallel.replicate(warm, mesh))
            if main_proc:
                print(f"warm start from {cfg.init_from} (BC skipped)")
        elif cfg.bc.enabled and cfg.bc.steps > 0:
            if main_proc:
                print(
                    f"behaviour cloning: {cfg.bc.trajectories} expert trajectories, {cfg.bc.steps} steps ..."
                )
            bc_keys = jax.jit(jax.vmap(lambda k: ppo.role_keys(k).bc))(keys)
            bc_clock[0] = time.perf_counter()
            state, bcm = jax.jit(jax.vmap(trainer.pretrain))(state, bc_keys)
            bcm = parallel.to_host(bcm)
            la, lc = np.asarray(bcm["bc_actor_loss"]), np.asarray(bcm["bc_critic_loss"])
            if main_proc:
                bc_json = {"actor_loss": la.tolist(), "critic_loss": lc.tolist()}
                if "dagger_success_rate" in bcm:  # per seed, after 0..dagger_rounds rounds
                    bc_json["dagger_success_rate"] = np.asarray(bcm["dagger_success_rate"]).tolist()
                    bc_json["dagger_convergence_time"] = np.asarray(
                        bcm["dagger_convergence_time"]
                    ).tolist()
                    bc_json["dagger_progress"] = dagger_log  # with seconds since BC started
                    write_dagger_actors(out, bcm["dagger_actor_params"], cfg, dagger_log)
                with open(os.path.join(out, "bc_metrics.json"), "w") as f:
                    json.dump(bc_json, f)
                print(
                    f"  done in {time.perf_counter() - t0:.0f}s; BC actor loss {la[:, :50].mean():.4f} -> "
                    f"{la[:, -50:].mean():.4f}, critic loss {lc[:, :50].mean():.3f} -> {lc[:, -50:].mean():.3f}"
                )
        host_state = parallel.to_host(state)
        if main_proc:
            ckpt.save_checkpoint(out, host_state, 0)
            save_clock(0)
    # the start is iteration 0 (also on a resume from checkpoint 0, whose row trim_metrics
    # dropped: a kill may have come between the checkpoint and the row)
    if main_proc and start == 0 and cfg.ppo.eval_every > 0 and cfg.ppo.iterations > 0:
        m0 = parallel.to_host(jax.jit(jax.vmap(trainer.evaluate))(state))
        for s in range(K):
            logger.write({k: np.asarray(v)[s] for k, v in m0.items()})
    # the iteration goes in unbatched, so that ppo.actor_warmup skips the frozen actor's passes
    run = jax.jit(jax.vmap(trainer.run, in_axes=(0, None, None)), static_argnums=1)
    it = start
    try:
        while it < cfg.ppo.iterations:
            n = min(cfg.checkpoint_every, cfg.ppo.iterations - it)
            state, _ = run(state, n, np.int32(it))
            jax.block_until_ready(state)
            it += n
            host_state = parallel.to_host(state)
            if main_proc:
                ckpt.save_checkpoint(out, host_state, it)
                save_clock(it)
    finally:
        if logger is not None:
            logger.close()
    wall = save_clock(it) if main_proc else prior + time.perf_counter() - t_start
    cfg_dict = to_dict(cfg)
    actors = parallel.to_host(state.actor_params)
    if main_proc:
        print(f"training finished: {it} iterations in {wall:.0f}s ({out})")
        for s in range(K):
            actor = jax.tree.map(lambda x, s=s: x[s], actors)
            name = "policy.msgpack" if s == 0 else f"policy_seed{s}.msgpack"
            ckpt.save_policy(
                os.path.join(out, name),
                actor,
                cfg_dict,
                {"seed": cfg.seed, "seed_index": s, "iterations": it, "train_seconds": wall},
            )
        if K > 1:
            print(f"all {K} seeds: python eval.py --policy {out}  (mean and spread across seeds)")
        try:
            # matplotlib: imported only here, when the curves are drawn
            from jaxcover.curves import fig_dagger_progress, fig_training_curves

            if it > 0:  # PPO curves; a BC-only run has its losses in bc_metrics.json
                fig_training_curves(os.path.join(out, "training_curves.png"), out)
            if dagger_log:  # the learner's success after each DAgger fit, against wall-clock
                fig_dagger_progress(os.path.join(out, "dagger_progress.png"), out)
        except Exception as e:  # a figure must never cost a finished run
            print(f"warning: training curves not drawn: {e}")
    if multihost:
        multihost_utils.sync_global_devices("policy files written")
    if not args.no_eval:
        episodes = cfg.eval.episodes if args.eval_episodes is None else args.eval_episodes
        rows, excluded = evaluate_policy_file(
            os.path.join(out, "policy.msgpack"),
            episodes=episodes,
            out_dir=os.path.join(out, "eval") if main_proc else None,
            mesh=mesh,
        )
        if not main_proc:
            return
        print(format_table(rows))
        if excluded:
            print(
                "excluded (no l_d-subcover): "
                + ", ".join(f"{e['domain']}:{e['agents']}" for e in excluded)
            )
