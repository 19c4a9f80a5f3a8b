"""The run directory's files: metrics.jsonl (the logger of the in-jit metrics, and its trim on
``--resume``) and the DAgger rounds' policy files."""

from __future__ import annotations

import json
import os
import time

import jax
import numpy as np
from tqdm import tqdm

from jaxcover import checkpoint as ckpt
from jaxcover.config import to_dict


class Logger:
    """Host side of the in-jit logging: JSONL metrics and a progress bar."""

    def __init__(self, path, total, seeds, env_steps_per_iter, start=0, every=1):
        self.f = open(path, "a")
        self.every = every  # config log_every: JSONL rows every k iterations, and the last
        self.seeds = seeds
        self.steps = env_steps_per_iter * seeds
        self.total, self.start = total, start
        self.bar = None  # opened at the first PPO iteration, so that BC's output comes first
        self.last = time.perf_counter()
        self.eval_success = float("nan")

    def write(self, m):
        """One row as it is (e.g. the BC start's evaluation, iteration 0)."""
        m = {k: (float(v) if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in m.items()}
        m["seed"], m["iteration"], m["time"] = int(m["seed"]), int(m["iteration"]), time.time()
        self.f.write(json.dumps(m) + "\n")
        self.f.flush()

    def __call__(self, m):
        m = {k: (float(v) if np.ndim(v) == 0 else np.asarray(v).tolist()) for k, v in m.items()}
        m["seed"] = int(m["seed"])
        m["iteration"] = int(m["iteration"])
        now = time.perf_counter()
        if m["seed"] == 0:
            if self.bar is None:
                self.bar = tqdm(
                    total=self.total, initial=self.start, desc="ppo", unit="it", dynamic_ncols=True
                )
            if np.isfinite(m.get("eval_success_rate", float("nan"))):
                self.eval_success = m["eval_success_rate"]  # the latest mean-action success
            m["env_steps_per_s"] = self.steps / max(now - self.last, 1e-9)
            self.last = now
            self.bar.update(1)
            self.bar.set_postfix(
                ret=f"{m['episode_return']:.0f}",
                phi=f"{m['final_phi']:.3f}",
                succ=f"{m['success_rate']:.2f}",
                eval=f"{self.eval_success:.2f}",
                sps=f"{m['env_steps_per_s']:.0f}",
            )
        if m["iteration"] % self.every and m["iteration"] != self.total:
            return
        m["time"] = time.time()
        self.f.write(json.dumps(m) + "\n")
        self.f.flush()

    def close(self):
        if self.bar is not None:
            self.bar.close()
        self.f.close()


def trim_metrics(path: str, upto: int) -> int:
    """Drop the rows of metrics.jsonl past iteration ``upto``, atomically: on ``--resume`` they
    were logged after the checkpoint resumed from, and the resumed run logs them again. Rows
    without an iteration are kept as they are, as is any other line that does not parse,
    except a last line cut off by a kill (no newline, not JSON). Returns the rows dropped."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        return 0
    lines = data.split(b"\n")
    torn = lines.pop()  # b"" when the file ends with a newline
    cut = 0
    if torn:
        try:
            json.loads(torn)
            lines.append(torn)  # a whole row without its newline: judged as the others
        except ValueError:
            cut = 1  # a row whose write the kill cut off

    def past(line):
        try:
            row = json.loads(line)
        except ValueError:
            return False
        it = row.get("iteration") if isinstance(row, dict) else None
        return isinstance(it, int) and not isinstance(it, bool) and it > upto

    kept = [line for line in lines if not past(line)]
    dropped = len(lines) - len(kept) + cut
    if dropped or torn:
        ckpt.atomic_write(path, b"".join(line + b"\n" for line in kept))
    return dropped


def check_out_dir(out: str) -> None:
    """ValueError unless the run directory ``out`` can be written (or created): checked
    before anything is built, so that an unwritable --out is a one-line error."""
    ckpt.check_creatable("--out", out, directory=True, kind="run directory")


def write_dagger_actors(out, stacked, cfg, dagger_log):
    """The actor after each DAgger fit as a policy file: ``OUT/dagger/round_RR.msgpack``
    (``round_RR_seedS.msgpack`` for seed index S of ``--seeds``), with the wall-clock at which
    its rollout ended, for ``bench/time_to_bar.py`` and ``eval.py --policy``."""
    leaves = jax.tree.leaves(stacked)
    seeds, rounds = leaves[0].shape[:2]  # (seed, round, ...)
    when = {(int(r.get("seed", 0)), int(r["round"])): r for r in dagger_log}
    os.makedirs(os.path.join(out, "dagger"), exist_ok=True)
    cfg_dict = to_dict(cfg)
    for s in range(seeds):
        for r in range(rounds):
            actor = jax.tree.map(lambda x, s=s, r=r: np.asarray(x[s, r]), stacked)
            row = when.get((s, r), {})
            extra = {"seed": cfg.seed, "seed_index": s, "dagger_round": r}
            for k in ("seconds", "seconds_since_start", "success_rate", "convergence_time"):
                if k in row:
                    extra[k] = np.asarray(row[k]).tolist()
            name = f"round_{r:02d}.msgpack" if s == 0 else f"round_{r:02d}_seed{s}.msgpack"
            ckpt.save_policy(os.path.join(out, "dagger", name), actor, cfg_dict, extra)
