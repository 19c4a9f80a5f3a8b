"""The README's library example (examples/sweep.py) runs as documented and sweeps what it says."""

import importlib.util
import json
import os

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _load_sweep():
    spec = importlib.util.spec_from_file_location(
        "sweep_example", os.path.join(ROOT, "examples", "sweep.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_sweep_example_vmaps_seeds_and_learning_rates(tmp_path):
    sweep = _load_sweep()
    out = tmp_path / "sw"
    # Learning rates 0, 1e-2, 1e-2: the repeated one must give the same run, and lr 0 another.
    sweep.main(
        ["--seeds", "2", "--lrs", "0,1e-2,1e-2", "--iterations", "2", "--out", str(out)]
        + ["--set", "env.max_steps=40", "--set", "ppo.envs=[square:4, square:5]"]
    )
    res = json.loads((out / "sweep.json").read_text())
    assert os.path.getsize(out / "sweep.png") > 0
    assert [r["actor_lr"] for r in res["rows"]] == [0.0, 1e-2, 1e-2]
    phi = np.asarray(res["curves"]["final_phi"])  # (seeds, lrs, iterations)
    assert phi.shape == (2, 3, 2)
    assert np.isfinite(phi).all()
    # Iteration 1's rollout comes before any update: the same for every learning rate of a seed.
    np.testing.assert_array_equal(phi[:, 0, 0], phi[:, 1, 0])
    # The seeds are different runs; equal learning rates are the same run, bit for bit.
    assert phi[0, 0, 0] != phi[1, 0, 0]
    np.testing.assert_array_equal(phi[:, 1], phi[:, 2])
    # After one update the learning rate has changed the actor, so the second rollout differs.
    assert np.all(phi[:, 0, 1] != phi[:, 1, 1])
    # an unknown --metric is refused before anything is trained (it traces the whole sweep)
    bad = tmp_path / "bad"
    with pytest.raises(SystemExit, match="unknown --metric 'finl_phi'; one of .*final_phi"):
        sweep.main(["--seeds", "1", "--iterations", "1", "--out", str(bad), "--metric", "finl_phi"])
    assert not bad.exists()


def test_sweep_example_refuses_bad_arguments_before_training(tmp_path, capsys):
    sweep = _load_sweep()
    out = tmp_path / "sw"
    small = ["--seeds", "1", "--iterations", "1", "--out", str(out), "--set", "env.max_steps=20"]
    for args, match in (  # an unknown --metric: test_sweep_example_vmaps_seeds_and_learning_rates
        (["--lrs", "nan,1e-3"], "finite learning rates >= 0"),
        (["--lrs=-1e-3"], "finite learning rates >= 0"),
    ):
        with pytest.raises(SystemExit, match=match):
            sweep.main(small + args)
    assert not out.exists()  # nothing trained, nothing written


def _readme_block(after: str) -> str:
    """The first ```python block of the README after the line ``after``."""
    with open(os.path.join(ROOT, "README.md")) as f:
        text = f.read()
    rest = text[text.index(after) :]
    start = rest.index("```python\n") + len("```python\n")
    return rest[start : rest.index("```", start)]


def test_readme_library_example_runs():
    """The README's "Library use" snippet runs as printed: a controller episode on the square,
    then the same policy from that episode's final positions (held there: Phi stays low)."""
    ns = {}
    exec(compile(_readme_block("Library use:"), "README.md", "exec"), ns)  # noqa: S102
    steps = ns["cfg"].max_steps
    assert ns["traj"].phi.shape == (steps + 1,)
    assert float(ns["traj"].phi[-1]) < 0.15 < float(ns["traj"].phi[0])
    # the second episode starts from the first one's end, at rest, and stays there
    assert float(ns["again"].phi[0]) == float(ns["traj"].phi[-1])
    assert float(np.max(np.asarray(ns["again"].phi))) < 0.15


@pytest.mark.slow
def test_readme_training_example_runs(monkeypatch):
    """The README's "Several devices" snippet runs as printed (from the repository root, as
    its config path assumes): BC pre-training and 10 PPO iterations of configs/smoke.yaml."""
    monkeypatch.chdir(ROOT)
    ns = {}
    exec(compile(_readme_block("### Several devices"), "README.md", "exec"), ns)  # noqa: S102
    m = ns["metrics"]
    assert m["final_phi"].shape == (10,) and np.isfinite(np.asarray(m["final_phi"])).all()
    np.testing.assert_array_equal(np.asarray(m["iteration"]), np.arange(1, 11))
