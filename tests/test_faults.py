"""Faults and bad inputs: kill -9 and --resume, broken checkpoints, and the inputs that must be
one-line errors (exit status 1, no traceback) before anything is trained or compiled.

The kill -9 tests (each runs a few tiny trainings) and the bad inputs given to real processes
(the default run calls the scripts' main in this process) are marked slow: ``pytest -m slow``.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct
from test_training import TINY

from jaxcover import batched, domains
from jaxcover import checkpoint as ckpt
from jaxcover.config import ConfigError, load_config
from jaxcover.controller import (
    ControllerConfig,
    controller_action,
    make_controller_policy,
    potential_force,
)
from jaxcover.env import CoverageEnv, EnvConfig, make_params, stack_params
from jaxcover.rollout import rollout

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMOKE = os.path.join(ROOT, "configs", "smoke.yaml")
ENV = dict(os.environ, JAX_PLATFORMS="cpu")


def _load_script(relpath: str):
    import importlib.util

    name = os.path.splitext(os.path.basename(relpath))[0] + "_faults"
    spec = importlib.util.spec_from_file_location(name, os.path.join(ROOT, relpath))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ------------------------------------------------------------------------------------------
# Bad inputs: one line on stderr, exit status 1, nothing written
# ------------------------------------------------------------------------------------------


def _run(script, args, env=ENV, timeout=120):
    cmd = [sys.executable, os.path.join(ROOT, script), *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout)


def _call(script, args, capfd):
    """``script``'s main(args) in this process, as ``_run`` reports it: a string SystemExit is
    what the interpreter prints on stderr with exit status 1; any other exception a traceback."""
    main = _load_script(script).main
    capfd.readouterr()
    code = 0
    try:
        main(args)
    except SystemExit as e:
        code = e.code
    except Exception as e:  # reported as the interpreter would
        code = f"Traceback (most recent call last):\n{type(e).__name__}: {e}"
    err = capfd.readouterr().err
    if isinstance(code, str):
        err, code = err + code + "\n", 1
    return subprocess.CompletedProcess([script, *args], code or 0, "", err)


# The bad-input cases run in this process; as real processes (exit status and stderr of the
# interpreter itself) with -m slow.
HOW = [
    pytest.param("call", id="call"),
    pytest.param("process", id="process", marks=pytest.mark.slow),
]


def _run_as(how, script, args, capfd):
    return _run(script, args) if how == "process" else _call(script, args, capfd)


def _assert_one_line_error(r, match):
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(lines) == 1, r.stderr[-2000:]
    assert match in lines[0], lines[0]
    return lines[0]


def _square(offset=0, side=10, as_str=False):
    v = [[offset, 0], [offset + side, 0], [offset + side, side], [offset, side]]
    if as_str:
        v[1] = [str(v[1][0]), v[1][1]]  # "10": a string, not a number
    return v


BAD_TRAIN = {
    "yaml_in_set": (
        ["--set", "ppo.envs=[square:9"],
        "override 'ppo.envs=[square:9': the value is not valid YAML",
    ),
    "empty_config": ([], "is empty: it sets nothing"),
    "duplicate_key": ([], "duplicate key 'steps' (lines 3 and 6)"),
    "string_coordinate": ([], "vertex 1 has x = '10', not a number"),
    "out_under_a_file": ([], "cannot be created"),
}


@pytest.mark.parametrize("how", HOW)
@pytest.mark.parametrize("case", sorted(BAD_TRAIN))
def test_train_bad_input_is_a_one_line_error(case, how, tmp_path, capfd):
    args, match = BAD_TRAIN[case]
    config, out = SMOKE, tmp_path / "run"
    if case == "empty_config":
        config = tmp_path / "empty.yaml"
        config.write_text("# nothing but a comment\n")
    elif case == "duplicate_key":
        config = tmp_path / "dup.yaml"
        config.write_text("seed: 0\nbc:\n  steps: 10\n  batch_size: 8\n\n  steps: 3\n")
    elif case == "string_coordinate":
        polys = tmp_path / "polys.json"
        polys.write_text(json.dumps([_square(as_str=True)]))
        args = ["--set", f"eval.domains={polys}"]
    elif case == "out_under_a_file":
        (tmp_path / "a_file").write_text("keep")
        out = tmp_path / "a_file" / "run"
    r = _run_as(how, "train.py", ["--config", str(config), "--out", str(out), *args], capfd)
    _assert_one_line_error(r, match)
    assert not (tmp_path / "run").exists()  # refused before anything was written


def _unwritable_dir(tmp_path):
    """A directory that this process cannot write into, even as root (sysfs refuses new
    files), or None."""
    if os.geteuid() != 0:
        d = tmp_path / "read_only"
        d.mkdir()
        d.chmod(0o555)
        return d
    try:
        fd, probe = tempfile.mkstemp(dir="/sys")
    except OSError:
        return "/sys"
    os.close(fd)
    os.remove(probe)
    return None


@pytest.mark.parametrize("how", HOW)
def test_unwritable_out_is_a_one_line_error(how, tmp_path, capfd):
    d = _unwritable_dir(tmp_path)
    if d is None:
        pytest.skip("no unwritable directory on this machine")
    out = os.path.join(str(d), "jaxcover_run")
    r = _run_as(how, "train.py", ["--config", SMOKE, "--out", out], capfd)
    _assert_one_line_error(r, f"error: --out {out!r} cannot be created: cannot write into")
    args = ["--policy", "controller", "--domains", "square", "--agents", "9", "--out", out]
    r = _run_as(how, "eval.py", args, capfd)
    _assert_one_line_error(r, f"error: --out {out!r} cannot be created: cannot write into")


def test_run_dir_that_fails_when_created_is_a_clear_error(tmp_path, monkeypatch):
    """A run directory whose creation fails after the early check (a race, or a file system
    that refuses only some writes) is still an error message, not a traceback."""
    train = _load_script("train.py")

    def refuse(path, *a, **k):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(os, "makedirs", refuse)
    out = tmp_path / "run"
    with pytest.raises(SystemExit, match="cannot write the run directory .*Permission denied"):
        train.main(["--config", SMOKE, "--out", str(out), "--no-eval"])


BAD_EVAL = {
    "float32_collapse": ([_square(offset=1e9)], "once the vertices are rounded to float32"),
    "string_coordinate": ([_square(as_str=True)], "vertex 1 has x = '10', not a number"),
}


@pytest.mark.parametrize("how", HOW)
@pytest.mark.parametrize("case", sorted(BAD_EVAL))
def test_eval_bad_domains_file_is_a_one_line_error(case, how, tmp_path, capfd):
    polys, match = BAD_EVAL[case]
    f = tmp_path / "F.json"
    f.write_text(json.dumps(polys))
    out = tmp_path / "eval"
    args = ["--policy", "controller", "--domains", str(f), "--out", str(out)]
    r = _run_as(how, "eval.py", args, capfd)
    line = _assert_one_line_error(r, match)
    assert line.startswith(f"error: domains file {str(f)!r}, polygon 0: bad polygon")
    assert not out.exists()


def test_config_refuses_duplicate_keys_and_empty_files(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("seed: 1\nppo:\n  iterations: 3\n  epochs: 2\nseed: 2\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'seed' \(lines 1 and 5\)"):
        load_config(str(f))
    f.write_text("ppo: {iterations: 3, iterations: 4}\n")
    with pytest.raises(ConfigError, match=r"duplicate key 'iterations' \(lines 1 and 1\)"):
        load_config(str(f))
    with pytest.raises(ConfigError, match="override 'ppo=.*duplicate key 'epochs'"):
        load_config(None, ["ppo={epochs: 1, epochs: 2}"])
    for text in ("", "\n# comments only\n"):
        f.write_text(text)
        with pytest.raises(ConfigError, match="is empty"):
            load_config(str(f))
    f.write_text("{}\n")  # every default, said explicitly
    assert load_config(str(f)).ppo.iterations == load_config(None).ppo.iterations
    for bad in ("ppo.envs=[square:9", "seed=: :", "bc={a: 1"):
        with pytest.raises(ConfigError, match="not valid YAML") as e:
            load_config(None, [bad])
        assert "\n" not in str(e.value)  # one line, not PyYAML's caret drawing
    f.write_text("ppo:\n  envs: [square:9\n")
    with pytest.raises(ConfigError, match="not valid YAML") as e:
        load_config(str(f))
    assert "\n" not in str(e.value)


def test_domains_file_refuses_strings_and_float32_collapse(tmp_path):
    f = tmp_path / "d.json"
    for polys, match in (
        ([_square(as_str=True)], "vertex 1 has x = '10', not a number"),
        ([[[0, 0], [1, 0], [True, 1]]], "vertex 2 has x = True, not a number"),
        ([[[0, 0], [1, 0], [1]]], "vertex 2 must be an [x, y] pair"),
        ([{"name": "far", "vertices": _square(offset=1e9)}], "rounded to float32"),
    ):
        f.write_text(json.dumps(polys))
        with pytest.raises(ValueError, match="polygon 0: bad polygon") as e:
            domains.load_domains(str(f))
        assert match in str(e.value)
    f.write_text(json.dumps([_square(offset=1e3), _square(offset=0.5, side=3)]))
    assert len(domains.load_domains(str(f))) == 2  # numbers, ints and floats, still load


# ------------------------------------------------------------------------------------------
# Coincident agents under the controller
# ------------------------------------------------------------------------------------------


def _old_potential_force(obs, l_d, a_h, a_i):
    """potential_force as it was without the tie-break (the paper's direction)."""
    own = obs.own
    unit, dist, ind = own[:, 4:6], own[:, 6], own[:, 7]
    f_h = -a_h * jax.nn.relu(ind * dist + 0.5 * l_d)[:, None] * (ind[:, None] * unit)
    rel = obs.others
    r = jnp.sqrt(jnp.maximum(jnp.sum(rel * rel, -1), 0.0))
    coef = jnp.where(obs.others_mask, jax.nn.relu(l_d - r) / jnp.maximum(r, 1e-9), 0.0)
    return f_h + a_i * jnp.sum(coef[..., None] * rel, axis=1)


def test_coincident_ties_by_index():
    from jaxcover.controller import coincident_ties

    pos = jnp.array([[1.0, 2.0], [1.0, 2.0], [0.0, 0.0], [1.0, 2.0], [0.0, 0.0]])
    mask = jnp.array([True, True, True, True, False])  # agent 4 is padding at the origin
    np.testing.assert_array_equal(np.asarray(coincident_ties(pos, mask)), [-2, 0, 0, 2, 0])


@pytest.mark.slow
def test_coincident_agents_separate_under_the_controller():
    """Two agents started at one point stay together forever without a tie-break (their
    forces are equal by symmetry); with it they separate and Phi falls, in the library env and
    in the batch-minor kernel alike. Agents that do not coincide get the force they had."""
    cfg = EnvConfig(max_agents=4, max_steps=150)
    env = CoverageEnv(cfg)
    ccfg = ControllerConfig()
    params = make_params(cfg, domains.square().polygon(), 3)
    l_d = float(params.l_d)
    start, obs = env.reset_to(jnp.array([[0.0, 0.0], [0.0, 0.0], [2.0, 3.0]]), params)
    f = np.asarray(potential_force(obs, params.l_d, ccfg.a_h, ccfg.a_i))
    old = np.asarray(_old_potential_force(obs, params.l_d, ccfg.a_h, ccfg.a_i))
    np.testing.assert_array_equal(old[0], old[1])  # the symmetry that kept them together
    # apart along TIE_DIRECTION, by index, with the pair force's limit a_I l_d as r -> 0
    push = ccfg.a_i * l_d * np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(f - old, push, rtol=1e-6)

    traj = jax.jit(
        lambda k: rollout(env, make_controller_policy(ccfg), k, params, True, start=start)
    )(jax.random.PRNGKey(0))
    pos, phi = np.asarray(traj.pos), np.asarray(traj.phi)
    assert np.linalg.norm(pos[-1, 0] - pos[-1, 1]) > 0.5 * l_d
    assert phi[-1] < 0.1 * phi[0], (phi[0], phi[-1])

    # the batch-minor controller (evaluation's kernel) takes the same first action and runs
    # the same episode
    ps = stack_params([params])
    bp = batched.from_env_params(ps)
    bs = batched.from_env_state(jax.tree.map(lambda x: x[None], start))
    bobs = batched.observe(cfg, bs, bp)
    a_env = np.asarray(controller_action(obs, params, ccfg))
    a_b = np.asarray(batched.to_env_action(batched.controller_action(bobs, bp, ccfg)))[0]
    np.testing.assert_allclose(a_b, a_env, atol=1e-6)
    assert a_env[0, 0] < 0 < a_env[1, 0]
    _, b_phi = jax.jit(lambda s: batched.controller_rollout(cfg, ccfg, s, bp))(bs)
    np.testing.assert_allclose(np.asarray(b_phi)[:, 0], phi[1:], rtol=0, atol=1e-3 * phi.max())

    # no coincident agents: bit for bit the force without the tie-break
    rng = np.random.default_rng(0)
    for n in (2, 3, 4):
        p = make_params(cfg, domains.square().polygon(), n)
        pts = jnp.asarray(rng.uniform(-6, 6, (n, 2)), jnp.float32)
        _, o = env.reset_to(pts, p)
        np.testing.assert_array_equal(
            np.asarray(potential_force(o, p.l_d, ccfg.a_h, ccfg.a_i)),
            np.asarray(_old_potential_force(o, p.l_d, ccfg.a_h, ccfg.a_i)),
        )


def test_residual_base_separates_coincident_agents():
    """A policy built on the controller (a residual actor's base) inherits the tie-break."""
    from jaxcover.networks import NetworkConfig, base_action

    cfg = EnvConfig(max_agents=3)
    params = make_params(cfg, domains.square().polygon(), 2)
    _, obs = CoverageEnv(cfg).reset_to(jnp.zeros((2, 2)), params)
    net = NetworkConfig(residual=True)
    a = np.asarray(base_action(net, ControllerConfig(), obs, params))
    assert a[0, 0] < 0 < a[1, 0], a


# ------------------------------------------------------------------------------------------
# Checkpoints and metrics.jsonl
# ------------------------------------------------------------------------------------------


@struct.dataclass
class _State:
    w: jax.Array
    iteration: jax.Array


def test_truncated_newest_checkpoint_is_skipped_with_a_warning(tmp_path, capsys):
    run = str(tmp_path)
    for it in (2, 4):
        ckpt.save_checkpoint(run, _State(w=jnp.full((64,), it, jnp.float32), iteration=it), it)
    newest = tmp_path / "checkpoints" / "ckpt_000004.msgpack"
    data = newest.read_bytes()
    template = _State(w=jnp.zeros(64), iteration=jnp.zeros((), jnp.int32))
    for cut in (len(data) // 2, len(data) - 1, 1):
        newest.write_bytes(data[:cut])
        it, state = ckpt.latest_checkpoint(run, template)
        assert it == 2 and float(state.w[0]) == 2.0
        printed = capsys.readouterr().out
        assert "warning: skipping unreadable checkpoint" in printed and "ckpt_000004" in printed


def test_stray_tmp_files_of_dead_writers_are_removed(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stray = [
        tmp_path / "checkpoints" / f"ckpt_000004.msgpack.tmp-{dead.pid}-1-0123abcd",
        tmp_path / f"train_seconds.json.tmp-{dead.pid}-7-deadbeef",
    ]
    live = tmp_path / "checkpoints" / f"ckpt_000006.msgpack.tmp-{os.getpid()}-1-0123abcd"
    other = tmp_path / "notes.tmp-1-2"  # not an atomic write's name
    for p in (*stray, live, other):
        p.write_bytes(b"half")
    assert sorted(ckpt.remove_stray_tmp(str(tmp_path))) == sorted(map(str, stray))
    assert live.exists() and other.exists() and not any(p.exists() for p in stray)


def test_trim_metrics_keeps_rows_up_to_the_checkpoint(tmp_path):
    trim = _load_script("train.py").trim_metrics
    f = tmp_path / "metrics.jsonl"
    rows = [{"iteration": i, "seed": s, "x": i * 10 + s} for i in range(5) for s in (0, 1)]
    text = "".join(json.dumps(r) + "\n" for r in rows)
    note = json.dumps({"note": "no iteration"}) + "\n"
    half = "".join(json.dumps(r) + "\n" for r in rows[:5])
    f.write_text(half + note + "not json\n" + text[len(half) :])
    assert trim(str(f), 2) == 4
    got = f.read_text().splitlines()
    assert json.loads(got[-1]) == {"iteration": 2, "seed": 1, "x": 21}
    assert note.strip() in got and "not json" in got
    assert [json.loads(x)["iteration"] for x in got if x.startswith('{"it')] == [0, 0, 1, 1, 2, 2]
    f.write_text(text + '{"iteration": 5, "se')  # the last row's write cut off by the kill
    assert trim(str(f), 4) == 1 and f.read_text() == text
    f.write_text(text.rstrip("\n"))  # a whole last row, its newline not written
    assert trim(str(f), 4) == 0 and f.read_text() == text
    assert trim(str(tmp_path / "none.jsonl"), 3) == 0 and not (tmp_path / "none.jsonl").exists()
    assert not [p for p in os.listdir(tmp_path) if ".tmp-" in p]


# ------------------------------------------------------------------------------------------
# kill -9 and --resume (slow: a few tiny trainings, about a minute each on 2 cores)
# ------------------------------------------------------------------------------------------

ITERATIONS, EVERY = 6, 2
TINY_RUN = [  # test_training's tiny environment and networks, a shorter BC and PPO
    *(s for s in TINY if s.startswith(("env.", "network."))),
    "bc.trajectories=8",
    "bc.envs=[square:4]",
    "bc.steps=20",
    "bc.batch_size=32",
    f"ppo.iterations={ITERATIONS}",
    "ppo.envs=[square:4, pentagon:3]",
    "ppo.episodes_per_env=1",
    "ppo.epochs=1",
    "ppo.minibatches=1",
    f"checkpoint_every={EVERY}",
]
# what differs between two runs of one config: wall-clock times and rates
_CLOCK_KEYS = {"time", "env_steps_per_s"}


def _train_args(out):
    args = ["--config", SMOKE, "--out", str(out), "--no-eval"]
    for s in TINY_RUN:
        args += ["--set", s]
    return args


def _train(env, out, *extra):
    r = _run("train.py", [*_train_args(out), *extra], env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _kill_9(env, out, when, k):
    r = _run("tests/fault_worker.py", [when, str(k), *_train_args(out)], env=env, timeout=600)
    assert r.returncode == -signal.SIGKILL, (r.returncode, r.stderr[-3000:])
    return r


def _rows(run):
    """metrics.jsonl without the clocks; NaN as a string, so that equal rows compare equal."""
    out = []
    for line in (run / "metrics.jsonl").read_text().splitlines():
        row = {k: v for k, v in json.loads(line).items() if k not in _CLOCK_KEYS}
        out.append(
            {k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in row.items()}
        )
    return out


def _leaves(tree):
    return jax.tree_util.tree_leaves_with_path(tree)


def _assert_same_run(got, want):
    """Same checkpoints (every leaf bit for bit), same final actor, same metrics rows."""
    names = sorted(os.listdir(want / "checkpoints"))
    assert sorted(os.listdir(got / "checkpoints")) == names  # no stray .tmp- file either
    for name in names:
        a = ckpt.load_checkpoint_raw(str(got / "checkpoints" / name))
        b = ckpt.load_checkpoint_raw(str(want / "checkpoints" / name))
        la, lb = _leaves(a), _leaves(b)
        assert [k for k, _ in la] == [k for k, _ in lb], name
        for (k, x), (_, y) in zip(la, lb, strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f"{name} {k}")
    pa, _, _ = ckpt.load_policy(str(got))
    pb, _, _ = ckpt.load_policy(str(want))
    for (k, x), (_, y) in zip(_leaves(pa), _leaves(pb), strict=True):
        np.testing.assert_array_equal(x, y, err_msg=f"policy {k}")
    rows_got, rows_want = _rows(got), _rows(want)
    keys = [(r.get("iteration"), r.get("seed")) for r in rows_got]
    assert len(set(keys)) == len(keys), f"duplicate rows: {keys}"
    assert rows_got == rows_want
    assert not [p for p in os.listdir(got) if ".tmp-" in p]


@pytest.fixture(scope="module")
def slow_env(tmp_path_factory):
    """The trainings' environment: one persistent compilation cache for all of them (the same
    programs each time; a cached executable computes what a fresh compile does, bit for bit)."""
    return dict(
        ENV,
        JAX_COMPILATION_CACHE_DIR=str(tmp_path_factory.mktemp("jax_cache")),
        JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
        JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
    )


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, slow_env):
    out = tmp_path_factory.mktemp("faults") / "straight"
    _train(slow_env, out)
    assert {r["iteration"] for r in _rows(out)} >= set(range(1, ITERATIONS + 1))
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "when,k,resumes_from",
    [
        ("checkpoint", 4, 4),  # on a checkpoint
        ("row", 3, 2),  # between checkpoints: row 3 was logged after checkpoint 2
        ("checkpoint", 0, 0),  # on checkpoint 0, before iteration 0's row
        ("writing", 4, 2),  # in the middle of writing checkpoint 4: a stray .tmp- file
    ],
)
def test_kill_9_then_resume_equals_uninterrupted(
    uninterrupted, slow_env, tmp_path, when, k, resumes_from
):
    out = tmp_path / "killed"
    _kill_9(slow_env, out, when, k)
    if when == "row":
        logged = {r["iteration"] for r in _rows(out)}
        newest = ckpt.list_checkpoints(str(out))[-1][0]
        assert max(logged) == k > newest == resumes_from  # rows past the newest checkpoint
    if when == "writing":
        assert [p for p in os.listdir(out / "checkpoints") if ".tmp-" in p]
    r = _train(slow_env, out, "--resume")
    assert f"resumed from iteration {resumes_from}" in r.stdout
    _assert_same_run(out, uninterrupted)
    if when == "row":
        assert "dropped 1 rows of metrics.jsonl" in r.stdout
    if when == "writing":
        assert "--resume: removed" in r.stdout


@pytest.mark.slow
def test_truncated_newest_checkpoint_resumes_from_the_one_before(uninterrupted, slow_env, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(uninterrupted, out)
    newest = out / "checkpoints" / f"ckpt_{ITERATIONS:06d}.msgpack"
    newest.write_bytes(newest.read_bytes()[:100])  # a disk that filled up, say
    r = _train(slow_env, out, "--resume")
    assert "warning: skipping unreadable checkpoint" in r.stdout
    assert f"resumed from iteration {ITERATIONS - EVERY}" in r.stdout
    _assert_same_run(out, uninterrupted)


@pytest.mark.slow
def test_fresh_run_replaces_the_rows_of_an_earlier_run_without_checkpoints(tmp_path):
    """A run directory with a metrics.jsonl but no checkpoint (a run killed before its first
    one, or a file left by hand) is trained afresh: its rows are the new run's alone."""
    out = tmp_path / "run"
    out.mkdir()
    old = [{"seed": 0, "iteration": i, "episode_return": -1.0} for i in range(1, 4)]
    (out / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in old))
    train = _load_script("train.py")
    train.main(_train_args(out)[:] + ["--set", "ppo.iterations=2", "--set", "checkpoint_every=2"])
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [0, 1, 2]
    assert all(r.get("episode_return") != -1.0 for r in rows)
