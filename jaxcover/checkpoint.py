"""Checkpoints and policy files (flax msgpack serialization, atomic writes).

A checkpoint is the whole :class:`~jaxcover.ppo.RunnerState` (parameters, optimiser states, RNG
key, iteration). A policy file holds the actor parameters plus the configuration needed to
rebuild the network and its environment (sizes, max_agents, a_max, observation convention).
Writes go to a temporary file that is then renamed, so a killed run never leaves a broken file
under the final name.
"""

from __future__ import annotations

import glob
import json
import os
import re
import tempfile
import threading
import uuid

import jax
import numpy as np
from flax import serialization

from jaxcover.config import TrainConfig, from_dict, load_config, to_dict
from jaxcover.env import own_width
from jaxcover.networks import init_networks

POLICY_FORMAT = "jaxcover-policy-v1"


def atomic_write(path: str, data: bytes) -> None:
    d = os.path.dirname(path) or "."
    os.makedirs(d, exist_ok=True)
    tmp = f"{path}.tmp-{os.getpid()}-{threading.get_ident()}-{uuid.uuid4().hex[:8]}"
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:  # e.g. path is a directory, or the disk is full: leave no tmp file
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


# atomic_write's temporary name: PATH.tmp-PID-THREAD-HEX8
_TMP_NAME = re.compile(r"^(?P<final>.+)\.tmp-(?P<pid>\d+)-\d+-[0-9a-f]{8}$")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. another user's process
        return True
    return True


def remove_stray_tmp(run_dir: str) -> list[str]:
    """Delete the temporary files of atomic writes into ``run_dir`` and its ``checkpoints/``
    that a killed process left behind (their writer is no longer running); return their
    paths. A write in progress (a live writer, this process included) is left alone."""
    removed = []
    for d in (run_dir, os.path.join(run_dir, "checkpoints")):
        try:
            names = os.listdir(d)
        except OSError:
            continue
        for name in sorted(names):
            m = _TMP_NAME.match(name)
            path = os.path.join(d, name)
            if m is None or not os.path.isfile(path) or _pid_alive(int(m["pid"])):
                continue
            try:
                os.remove(path)
                removed.append(path)
            except FileNotFoundError:
                pass
    return removed


def check_can_write(option: str, directory: str) -> None:
    """ValueError naming ``option`` unless a file can be created in the existing ``directory``
    (a probe file, removed at once): permission bits alone miss a read-only file system, and
    they do not bind root."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".write-check-", dir=directory)
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ValueError(f"{option}: cannot write into {directory!r} ({reason})") from None
    os.close(fd)
    os.remove(probe)


def save_checkpoint(run_dir: str, state, iteration: int) -> str:
    path = os.path.join(run_dir, "checkpoints", f"ckpt_{iteration:06d}.msgpack")
    atomic_write(path, serialization.to_bytes(jax.device_get(state)))
    return path


def list_checkpoints(run_dir: str) -> list[tuple[int, str]]:
    out = []
    for p in glob.glob(os.path.join(run_dir, "checkpoints", "ckpt_*.msgpack")):
        m = re.match(r"ckpt_(\d+)\.msgpack$", os.path.basename(p))
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out)


def load_checkpoint_raw(path: str):
    """The checkpoint's state dict without a template (to inspect shapes)."""
    try:
        with open(path, "rb") as f:
            raw = serialization.msgpack_restore(f.read())
    except Exception as e:  # msgpack raises its own exception types
        raise ValueError(f"unreadable checkpoint {path!r}: {type(e).__name__}: {e}") from None
    if not isinstance(raw, dict):  # valid msgpack, but not a saved state
        raise ValueError(
            f"unreadable checkpoint {path!r}: holds a {type(raw).__name__}, not a state"
        )
    return raw


def load_checkpoint(path: str, template):
    """Restore a state with the structure and leaf shapes of ``template`` (arrays or
    ``jax.ShapeDtypeStruct``s); a clear error if unreadable or if a shape differs (e.g. a
    checkpoint of another ``--seeds`` count or network size)."""
    raw = load_checkpoint_raw(path)
    try:
        state = serialization.from_state_dict(template, raw)
    except (ValueError, KeyError, TypeError) as e:  # structure does not match
        raise ValueError(f"unreadable checkpoint {path!r}: {e}") from None
    bad = _shape_mismatch(*_same_names(template, state, f"unreadable checkpoint {path!r}"))
    if bad:
        raise ValueError(
            f"checkpoint {path!r} does not fit this run: {bad[0]} has shape {bad[1]}, this run "
            f"needs {bad[2]} (another --seeds count or network size?)"
        )
    return state


def latest_checkpoint(run_dir: str, template):
    """(iteration, state) of the newest readable checkpoint, or None. Broken ones (and ones
    that do not fit ``template``) are skipped with a warning; ``train.py --resume`` refuses to
    start over when checkpoints exist but none is readable.

    The iteration is the one stored in the state (``state.iteration``, the same for every
    seed), not the file name's: a renamed file resumes where its state is, with a warning.
    """
    for it, path in reversed(list_checkpoints(run_dir)):
        try:
            state = load_checkpoint(path, template)
            stored = getattr(state, "iteration", None)
            if stored is not None:
                its = np.unique(np.asarray(stored))
                if its.size != 1:
                    raise ValueError(f"checkpoint {path!r} has seeds at iterations {its.tolist()}")
                if int(its[0]) != it:
                    print(
                        f"warning: {path!r} is named iteration {it} but its state is at "
                        f"iteration {int(its[0])}; resuming from {int(its[0])}"
                    )
                    it = int(its[0])
            return it, state
        except ValueError as e:
            print(f"warning: skipping {e}")
    return None


def resolve_checkpoint(path: str) -> str:
    """A checkpoint file, or a run directory (its newest checkpoint, else its policy file)."""
    if os.path.isdir(path):
        found = list_checkpoints(path)
        if found:
            return found[-1][1]
        if os.path.exists(os.path.join(path, "policy.msgpack")):  # e.g. a BC-only run
            return os.path.join(path, "policy.msgpack")
        raise ValueError(f"no checkpoints in run directory {path!r}")
    if not os.path.exists(path):
        raise ValueError(f"no such checkpoint or run directory: {path!r}")
    return path


def _same_names(want, got, problem: str):
    """Both trees flattened to {path: leaf}; ValueError(problem, with examples) if their
    parameter names differ."""
    flat_w = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(want)}
    flat_g = {jax.tree_util.keystr(k): v for k, v in jax.tree_util.tree_leaves_with_path(got)}
    if set(flat_w) != set(flat_g):
        diff = sorted(set(flat_w) ^ set(flat_g))[:3]
        raise ValueError(f"{problem} (e.g. {', '.join(diff)})")
    return flat_w, flat_g


def _shape_mismatch(flat_w, flat_g):
    """(path, got shape, wanted shape) of the first leaf whose shape differs, else None."""
    for k, w in flat_w.items():
        if np.shape(flat_g[k]) != tuple(w.shape):
            return k, np.shape(flat_g[k]), tuple(w.shape)
    return None


# what a warm-started network computes, beyond its parameter shapes (init_from_strict)
_INIT_ENV_KEYS = ("obs_rays", "obs_ray_range")
_INIT_CONTROLLER_KEYS = ("c", "a_h", "a_i")  # a residual actor's base


def source_config(path: str, raw=None):
    """The TrainConfig that a resolved checkpoint or policy file was trained with: a policy
    file's own, or the ``config.yaml`` of the run directory holding ``checkpoints/``; None for
    a checkpoint outside a run directory."""
    if isinstance(raw, dict) and raw.get("format") == POLICY_FORMAT:
        return _policy_config(raw)
    folder = os.path.dirname(os.path.abspath(path))
    cfg_path = os.path.join(os.path.dirname(folder), "config.yaml")
    if os.path.basename(folder) != "checkpoints" or not os.path.exists(cfg_path):
        return None
    return load_config(cfg_path)


# The network settings that only the critic reads: a source without a critic (a policy file)
# leaves them to the new run, whose critic starts fresh.
_CRITIC_ONLY_KEYS = ("critic_model", "critic_key", "critic_ff", "critic_head", "critic_time")


def init_mismatch(src, cfg, critic: bool = True) -> tuple[str, object, object] | None:
    """(key, the source's value, this run's value) of the first setting that makes the same
    weights compute another function under ``cfg`` than under ``src``, else None. With
    ``critic=False`` (the source brings the actor alone) the critic's settings are not compared."""
    net = to_dict(cfg.network)
    skip = () if critic else _CRITIC_ONLY_KEYS
    pairs = [(f"network.{k}", v, net[k]) for k, v in to_dict(src.network).items() if k not in skip]
    pairs += [(f"env.{k}", getattr(src.env, k), getattr(cfg.env, k)) for k in _INIT_ENV_KEYS]
    if cfg.network.residual:
        pairs += [
            (f"controller.{k}", getattr(src.controller, k), getattr(cfg.controller, k))
            for k in _INIT_CONTROLLER_KEYS
        ]
    return next((p for p in pairs if p[1] != p[2]), None)


def load_init_params(path: str, template, config=None):
    """Actor and critic parameters of a checkpoint, to warm-start a new run (``init_from``).

    ``template`` is the new run's (vmapped, K seeds) state. The source checkpoint may hold K
    seeds (taken one to one) or one seed (copied to all K). The network shapes must match the
    new run's ``network`` config; a mismatch is a clear error naming the first differing
    parameter. Returns (actor_params, critic_params) with the template's leading seed axis.
    ``path`` may also be a policy file (:func:`save_policy`): it holds no critic, so
    critic_params is then None (fine-tune a shipped actor with a fresh critic, e.g. with
    ``ppo.actor_warmup`` iterations that train the critic alone first).
    With the new run's ``config`` (a TrainConfig) and ``config.init_from_strict``, the settings
    that change what the same weights compute (:func:`init_mismatch`) must also be the source's.
    """
    path = resolve_checkpoint(path)
    raw = load_checkpoint_raw(path)
    src_raw = raw
    policy_file = isinstance(raw, dict) and raw.get("format") == POLICY_FORMAT
    if policy_file:  # a policy file: the actor alone, one seed, no leading seed axis
        raw = {"actor_params": jax.tree.map(lambda x: np.asarray(x)[None], raw["actor_params"])}
    elif not isinstance(raw, dict) or "actor_params" not in raw or "critic_params" not in raw:
        raise ValueError(f"unreadable checkpoint {path!r}: no actor/critic parameters")
    k = jax.tree.leaves(template.actor_params)[0].shape[0]
    out = []
    for name in ("actor_params", "critic_params"):
        if name not in raw:  # policy file: the caller keeps its freshly initialised critic
            out.append(None)
            continue
        want = serialization.to_state_dict(getattr(template, name))
        got = raw[name]
        flat_w, flat_g = _same_names(
            want,
            got,
            f"init_from {path!r}: {name} structure differs from this run's network config",
        )
        seeds = set()
        for key, w in flat_w.items():
            g = np.asarray(flat_g[key])
            if g.shape[1:] != w.shape[1:]:
                raise ValueError(
                    f"init_from {path!r}: {name}{key} has shape {g.shape[1:]}, this run's "
                    f"network config needs {w.shape[1:]}"
                )
            seeds.add(g.shape[0] if g.ndim else None)
        if len(seeds) != 1 or next(iter(seeds)) not in (1, k):
            raise ValueError(
                f"init_from {path!r}: checkpoint holds seed counts {sorted(seeds, key=str)}, "
                f"this run trains {k}"
            )
        got = jax.tree.map(lambda g: np.broadcast_to(np.asarray(g), (k,) + np.shape(g)[1:]), got)
        out.append(serialization.from_state_dict(getattr(template, name), got))
    if config is not None and config.init_from_strict:
        try:
            src = source_config(path, src_raw)
        except ValueError as e:  # ConfigError included
            raise ValueError(
                f"init_from {path!r}: cannot read the config it was trained with: {e}"
            ) from None
        bad = init_mismatch(src, config, critic=not policy_file) if src is not None else None
        if bad:
            raise ValueError(
                f"init_from {path!r} was trained with {bad[0]}={bad[1]!r}, this run sets "
                f"{bad[2]!r}: the same weights would compute another function. Set the same "
                "value, or init_from_strict=false to load them anyway"
            )
    return out[0], out[1]


def save_policy(path: str, actor_params, config_dict: dict, extra: dict | None = None) -> None:
    payload = {
        "format": POLICY_FORMAT,
        "config": json.dumps(config_dict),
        "extra": json.dumps(extra or {}),
        "actor_params": serialization.to_state_dict(jax.device_get(actor_params)),
    }
    atomic_write(path, serialization.msgpack_serialize(payload))


def _policy_config(payload):
    """The TrainConfig stored in a policy file's payload (a config saved before an option was
    removed loads as :func:`jaxcover.config.from_dict` says; one without a ``layout`` section
    gets the default layout, the one it was trained with)."""
    return from_dict(TrainConfig, json.loads(payload["config"]))


def load_policy(path: str):
    """Read a policy file (or a run directory holding ``policy.msgpack``).

    Returns (actor_params, TrainConfig, extra).
    """
    if os.path.isdir(path):
        path = os.path.join(path, "policy.msgpack")
    try:
        with open(path, "rb") as f:
            payload = serialization.msgpack_restore(f.read())
    except OSError as e:
        raise ValueError(f"cannot read policy file {path!r}: {e}") from None
    except Exception as e:
        raise ValueError(f"unreadable policy file {path!r}: {type(e).__name__}: {e}") from None
    if not isinstance(payload, dict) or payload.get("format") != POLICY_FORMAT:
        raise ValueError(f"{path!r} is not a jaxcover policy file (format {POLICY_FORMAT})")
    try:
        cfg = _policy_config(payload)
        extra = json.loads(payload.get("extra", "{}"))
        params = jax.tree.map(np.asarray, payload["actor_params"])
    except (KeyError, TypeError, ValueError) as e:  # ConfigError and JSON errors included
        what = f"no {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise ValueError(f"broken policy file {path!r}: {what}") from None
    _check_actor_params(path, params, cfg)
    return params, cfg, extra


def _check_actor_params(path: str, params, cfg) -> None:
    """The stored actor must be the one its config builds (same parameter names and shapes)."""
    want = jax.eval_shape(
        lambda k: init_networks(cfg.network, k, cfg.env.max_agents, own_width(cfg.env))[0],
        jax.random.PRNGKey(0),
    )
    bad = _shape_mismatch(
        *_same_names(
            want,
            params,
            f"broken policy file {path!r}: its actor parameters do not match its network config",
        )
    )
    if bad:
        raise ValueError(
            f"broken policy file {path!r}: actor parameter {bad[0]} has shape {bad[1]}, its "
            f"network config builds {bad[2]}"
        )


def check_creatable(option: str, path: str, directory: bool, kind: str = "directory") -> None:
    """``path`` (a directory or a file) can be written: it is of the right kind if it exists,
    and its nearest existing ancestor is a writable directory (``kind`` names what a directory
    ``path`` is for, in the message). ValueError otherwise."""
    if os.path.exists(path):
        if directory != os.path.isdir(path):
            what = f"a file, not a {kind}" if directory else "a directory, not a file"
            raise ValueError(f"{option} {path!r} is {what}")
        # a file is replaced in place: the file itself must be writable, not only its folder
        if not os.access(path, os.W_OK) or not (
            directory or os.access(os.path.dirname(os.path.abspath(path)), os.W_OK)
        ):
            raise ValueError(f"{option} {path!r} is not writable")
        check_can_write(option, path if directory else os.path.dirname(os.path.abspath(path)))
        return
    up = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(up):
        up = os.path.dirname(up)
    if not os.path.isdir(up):
        raise ValueError(f"{option} {path!r} cannot be created: {up!r} is a file")
    if not os.access(up, os.W_OK):
        raise ValueError(f"{option} {path!r} cannot be created: {up!r} is not writable")
    check_can_write(f"{option} {path!r} cannot be created", up)
