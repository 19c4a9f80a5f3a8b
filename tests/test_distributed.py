"""Data-parallel training and evaluation on emulated CPU devices, in subprocesses.

The pytest process stays single-device; ``tests/dist_worker.py`` runs with
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` (and a 2-process ``jax.distributed`` run
with 2 devices each). All workers start at once when the first test of this module needs them.

Same global batch and seed on 1, 2 and 4 devices must give the same parameters to float
tolerance (the order of the cross-device sums differs) and identical evaluation tables.

To keep the module well under 90 s on a 2-core machine, the workers compile with
``--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false`` (3-4x faster
compiles; identical flags for every device count). With them, per-step Phi curves of the
evaluation agree to ~1e-6 relative; with default flags they are bit-identical.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # multi-process runs: minutes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(ROOT, "tests", "dist_worker.py")
# the compile-speed XLA flags conftest chose for this run ("" when the suite runs optimised)
COMPILE_SPEED_FLAGS = os.environ.get("JAXCOVER_TEST_XLA_FLAGS", "")
TIMEOUT = 900  # a hang detector: six worker processes share the CPU
# Row fields that must match exactly; the others (Phi medians, lower bounds) are continuous.
EXACT = {
    "success_rate",
    "success_ci_low",
    "success_ci_high",
    "convergence_time_mean",
    "convergence_time_ci_low",
    "convergence_time_ci_high",
}


def _env(n_devices: int, extra_flags: str) -> dict:
    env = dict(os.environ)
    flags = f"--xla_force_host_platform_device_count={n_devices} {extra_flags}".strip()
    env.update(XLA_FLAGS=flags, JAX_PLATFORMS="cpu", JAXCOVER_NO_DISTRIBUTED="")
    for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        env.pop(k, None)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def workers(tmp_path_factory):
    """Start every worker process at once; returns {name: (Popen, output path)}."""
    tmp = tmp_path_factory.mktemp("dist")
    flags = COMPILE_SPEED_FLAGS
    procs = {}
    for part in ("ppo", "bc", "eval", "seeds"):
        out = str(tmp / f"{part}.json")
        procs[part] = (
            subprocess.Popen(
                [sys.executable, WORKER, part, out],
                env=_env(2 if part == "seeds" else 4, flags),
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            ),
            out,
        )
    port = _free_port()
    for i in range(2):
        env = _env(2, flags)
        env.update(
            JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}",
            JAX_NUM_PROCESSES="2",
            JAX_PROCESS_ID=str(i),
        )
        out = str(tmp / f"multihost{i}.npz")
        procs[f"multihost{i}"] = (
            subprocess.Popen(
                [sys.executable, WORKER, "multihost", out],
                env=env,
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            ),
            out,
        )
    t0 = time.monotonic()
    yield procs, t0
    for p, _ in procs.values():
        if p.poll() is None:
            p.kill()
            p.wait()


def _result(workers, name):
    procs, t0 = workers
    p, out = procs[name]
    try:
        log, _ = p.communicate(timeout=max(1.0, TIMEOUT - (time.monotonic() - t0)))
    except subprocess.TimeoutExpired:
        p.kill()
        log, _ = p.communicate()
        pytest.fail(f"worker {name} timed out:\n{log[-3000:]}")
    assert p.returncode == 0, f"worker {name} failed:\n{log[-3000:]}"
    if out.endswith(".json"):
        with open(out) as f:
            return json.load(f)
    return dict(np.load(out))


def test_ppo_same_parameters_on_1_2_4_devices(workers):
    r = _result(workers, "ppo")
    for d in (1, 2, 4):
        assert r[f"replicated_{d}"], "parameters and optimiser states must stay replicated"
    for d in (2, 4):
        assert r[f"actor_diff_{d}"] < 1e-5, r
        assert r[f"critic_diff_{d}"] < 1e-4, r
        assert r[f"opt_diff_{d}"] < 1e-4, r
        assert r[f"return_rel_{d}"] < 1e-5, r
        assert r[f"key_equal_{d}"], r
    # the environment batch (axis 1 of the (T, B, ...) rollout) is split over 4 devices
    assert r["rollout_spec_4"] == "P(None, 'data')", r
    assert r["rollout_shards_4"] == 4, r


def test_bc_pretraining_sharded_and_lr_sweep(workers):
    r = _result(workers, "bc")
    assert r["bc_actor_diff_4"] < 1e-5, r
    assert r["bc_critic_value_rel_4"] < 1e-4, r
    assert r["lr_sweep_diff"] > 1e-4, r  # a 10x learning rate trains differently
    # inject_hyperparams at the config's learning rate == plain Adam (part_ppo, 1 device)
    _result(workers, "ppo")
    procs, _ = workers
    swept = dict(np.load(procs["bc"][1] + ".npz"))
    plain = dict(np.load(procs["ppo"][1] + ".npz"))
    for k, v in plain.items():
        np.testing.assert_allclose(swept[k], v, atol=1e-6, err_msg=k)


def test_evaluation_identical_on_1_2_4_devices(workers):
    r = _result(workers, "eval")
    ref = r["rows_1"]
    assert any(row["successes"] > 0 for row in ref)  # the controller covers within 30 s
    for d in (1, 2, 4):  # the hybrid took the host-side planned path on every mesh
        planned = [row for row in r[f"rows_{d}"] if row["method"] == "planned"]
        assert len(planned) == 1 and 0 < planned[0]["plan_usable_rate"] <= 1, planned
    for d in (2, 4):
        # Rounding differences between per-device batch sizes stay at ~3e-7 of the curves' scale
        # over the first 20 s; later, an unconverged 4-agent episode amplifies them (measured
        # 3.0e-5 at step 244 after an unrelated change to the boundary tolerance re-fused the
        # program). A sharding bug shows from the first steps and moves curves by >= 1e-2.
        assert r[f"phi_rel_20s_{d}"] < 1e-5, r
        assert r[f"phi_rel_{d}"] < 1e-3, r
        for a, b in zip(ref, r[f"rows_{d}"], strict=True):
            for k, v in a.items():
                if isinstance(v, float) and k not in EXACT:
                    # Per-device batch sizes change XLA's float32 rounding and the closed loop
                    # amplifies it over whole episodes: with the coincident-agent tie-break in
                    # the controller's program, measured 9.4e-4 absolute in a final-Phi median
                    # (~0.1) and 1.7e-4 relative in a mean path length (~16 m). The Phi curves
                    # still agree to 1e-5 over the first 20 s (checked above), which is where a
                    # sharding bug shows; it moves these statistics by >= 1e-2.
                    assert np.isclose(v, b[k], rtol=1e-3, atol=2e-3, equal_nan=True), (
                        d,
                        k,
                        v,
                        b[k],
                    )
                else:  # counts, success rates, intervals and times (multiples of dt)
                    assert v == b[k] or (v != v and b[k] != b[k]), (d, k, v, b[k])


def test_two_processes_match_one_device(workers):
    """jax.distributed over 2 local processes x 2 devices == one device (gloo collectives):
    PPO's parameters, and the hybrid's evaluation rows."""
    _result(workers, "ppo")  # waits for the 1-device reference
    procs, _ = workers
    ref_params = dict(np.load(procs["ppo"][1] + ".npz"))
    outs = [_result(workers, f"multihost{i}") for i in range(2)]
    for o in outs:
        assert list(o.pop("__devices")) == [4, 2]
    # the hybrid planned host-side over both processes == part_eval's on one device
    want = next(r for r in _result(workers, "eval")["rows_1"] if r["method"] == "planned")
    for o in outs:
        got = json.loads(str(o.pop("__planned_row")))
        assert got["plan_usable_rate"] == want["plan_usable_rate"]  # host-side statistics
        assert got["plan_draws_mean"] == want["plan_draws_mean"]
        for k in EXACT | {"episodes", "successes"}:
            assert got[k] == want[k] or (got[k] != got[k] and want[k] != want[k]), (k, got, want)
    assert list(outs[0].pop("__logged")) == [1, 2]  # metrics are logged once, on process 0
    assert list(outs[1].pop("__logged")) == []
    for k, v in ref_params.items():
        np.testing.assert_array_equal(outs[0][k], outs[1][k])
        np.testing.assert_allclose(outs[0][k], v, atol=1e-5, err_msg=k)


def test_train_cli_seeds_on_two_devices(workers):
    """`train.py --seeds 2 --devices 2` (which once hung in the vmapped initialisation) trains
    the same two actors as on one device, and the warm-up iteration skips the actor."""
    r = _result(workers, "seeds")
    assert r["seed_actor_diff_2"] < 1e-5, r
    assert r["seeds_differ"] > 1e-3, r  # two seeds, not one trained twice
    # rows: (iteration 1, seeds 0 and 1), then iteration 2: NaN while the actor is frozen
    for d in (1, 2):
        assert r[f"warmup_loss_nan_{d}"] == [True, True, False, False], r


def test_single_device_cli_flags_and_mesh_errors():
    """In the pytest process (one CPU device): --devices 1 means no mesh; too many is an error."""
    from jaxcover import parallel

    assert parallel.make_mesh(1) is None
    with pytest.raises(ValueError, match="xla_force_host_platform_device_count"):
        parallel.make_mesh(64)
    assert parallel.distributed_launch_requested({}) is None
    env = {"JAX_COORDINATOR_ADDRESS": "h:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert parallel.distributed_launch_requested(env) == "env"
    assert parallel.distributed_launch_requested({**env, "JAX_NUM_PROCESSES": "1"}) is None
    assert parallel.distributed_launch_requested({**env, "JAXCOVER_NO_DISTRIBUTED": "1"}) is None
    no_id = {k: v for k, v in env.items() if k != "JAX_PROCESS_ID"}
    with pytest.raises(ValueError, match="JAX_PROCESS_ID is not"):  # all would be process 0
        parallel.distributed_launch_requested(no_id)
    slurm = {"SLURM_JOB_ID": "1", "SLURM_STEP_NODELIST": "n[1-2]", "SLURM_NTASKS": "2"}
    assert parallel.distributed_launch_requested({**slurm, "SLURM_PROCID": "0"}) == "slurm"
    assert (
        parallel.distributed_launch_requested({**slurm, "SLURM_PROCID": "0", "SLURM_NTASKS": "1"})
        is None
    )

    class FakeMesh:
        size = 3

    with pytest.raises(ValueError, match="divisible by the number of devices"):
        parallel.check_divisible(4, FakeMesh(), "envs")


def test_eval_cli_several_policies(workers):
    """eval.py --policy A,B --devices 4: per-policy rows plus mean and spread across them."""
    r = _result(workers, "eval")
    assert r["cli_methods"] == ["policy", "policy_seed1", "controller"], r
    assert r["cli_devices"] == 4
    s = r["cli_summary"]
    assert [x["agents"] for x in s] == [3] and s[0]["policies"] == 2
    assert r["cli_table"].startswith("| agents | policies |")
