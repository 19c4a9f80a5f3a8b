"""Subprocess side of ``test_faults.py``: train.py killed with SIGKILL at a chosen point.

    python tests/fault_worker.py WHEN K TRAIN_ARGS...

runs ``train.py TRAIN_ARGS`` and sends the process SIGKILL (kill -9: no cleanup, no finally)

- ``checkpoint``: just after checkpoint K is written (on a checkpoint);
- ``row``: just after metrics.jsonl's row of iteration K is written (between checkpoints);
- ``writing``: while checkpoint K is being written, its temporary file half full (the atomic
  write's rename never happens).

The point is hit exactly, not raced against a timer, so the test is the same on any machine.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def kill_9():
    sys.stdout.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def main():
    when, k, argv = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    spec = importlib.util.spec_from_file_location("train_script", os.path.join(ROOT, "train.py"))
    train = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(train)
    from jaxcover import checkpoint as ckpt

    if when == "checkpoint":
        save = ckpt.save_checkpoint

        def save_then_die(run_dir, state, iteration):
            path = save(run_dir, state, iteration)
            if iteration == k:
                kill_9()
            return path

        ckpt.save_checkpoint = save_then_die
    elif when == "row":
        log = train.Logger.__call__

        def log_then_die(self, m):
            log(self, m)
            if int(m["iteration"]) == k and int(m["seed"]) == self.seeds - 1:
                kill_9()

        train.Logger.__call__ = log_then_die
    elif when == "writing":
        replace = os.replace
        target = f"ckpt_{k:06d}.msgpack"

        def die_before_rename(src, dst, *args, **kwargs):
            if os.path.basename(dst) == target:
                with open(src, "r+b") as f:  # the write got halfway
                    f.truncate(os.path.getsize(src) // 2)
                kill_9()
            return replace(src, dst, *args, **kwargs)

        os.replace = die_before_rename
    else:
        sys.exit(f"unknown fault {when!r}")
    train.main(argv)
    sys.exit(f"the run finished: fault {when} {k} never happened")


if __name__ == "__main__":
    main()
