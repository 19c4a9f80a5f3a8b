"""Data parallelism over devices (and hosts): a 1-D ``jax.sharding.Mesh`` named ``"data"``.

The trainer and the evaluation are ordinary ``jit`` programs; with a mesh they add sharding
constraints so that XLA's SPMD partitioner splits the environment batch along its leading axis
over the devices, keeps parameters and optimiser states replicated and inserts the all-reduce of
the gradients itself. The program's meaning does not depend on the mesh, so 1, 2 or 4 devices
give the same numbers up to the order of floating-point sums.

Multi-host: :func:`maybe_initialize_distributed` calls ``jax.distributed.initialize()`` when the
launch environment asks for several processes; each process then drives its local devices and
the mesh spans the devices of all processes.
"""

from __future__ import annotations

import os
import sys

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

DATA_AXIS = "data"

# Cluster launchers whose variables jax.distributed.initialize() can read by itself.
_SLURM_VARS = ("SLURM_JOB_ID", "SLURM_STEP_NODELIST", "SLURM_NTASKS", "SLURM_PROCID")
_OMPI_VARS = ("OMPI_MCA_orte_hnp_uri", "OMPI_COMM_WORLD_SIZE")


def distributed_launch_requested(environ=None) -> str | None:
    """How the environment asks for a multi-process run ("env", "slurm", "ompi"), or None.

    * ``JAX_COORDINATOR_ADDRESS`` (host:port of process 0), ``JAX_NUM_PROCESSES`` (> 1) and
      ``JAX_PROCESS_ID`` set: explicit launch;
    * a Slurm step with ``SLURM_NTASKS`` > 1, or an Open MPI job with ``OMPI_COMM_WORLD_SIZE`` > 1:
      JAX's own cluster auto-detection.

    ``JAXCOVER_NO_DISTRIBUTED=1`` turns all of this off (e.g. one process inside a Slurm job).
    """
    env = os.environ if environ is None else environ
    if env.get("JAXCOVER_NO_DISTRIBUTED", "") not in ("", "0"):
        return None
    if env.get("JAX_COORDINATOR_ADDRESS") and "JAX_NUM_PROCESSES" in env:
        if int(env["JAX_NUM_PROCESSES"]) <= 1:
            return None
        if "JAX_PROCESS_ID" not in env:  # else every process would claim to be process 0
            raise ValueError(
                "JAX_COORDINATOR_ADDRESS and JAX_NUM_PROCESSES > 1 are set but JAX_PROCESS_ID "
                "is not: set it to this process's index (0 .. JAX_NUM_PROCESSES - 1)"
            )
        return "env"
    if all(v in env for v in _SLURM_VARS) and int(env["SLURM_NTASKS"]) > 1:
        return "slurm"
    if all(v in env for v in _OMPI_VARS) and int(env["OMPI_COMM_WORLD_SIZE"]) > 1:
        return "ompi"
    return None


def maybe_initialize_distributed(environ=None) -> bool:
    """Call ``jax.distributed.initialize()`` when a multi-process launch is detected.

    Must run before anything touches a JAX device. Returns True when running multi-process.
    """
    how = distributed_launch_requested(environ)
    if how is None:
        return False
    if not jax.distributed.is_initialized():
        env = os.environ if environ is None else environ
        if how == "env":
            jax.distributed.initialize(
                coordinator_address=env["JAX_COORDINATOR_ADDRESS"],
                num_processes=int(env["JAX_NUM_PROCESSES"]),
                process_id=int(env["JAX_PROCESS_ID"]),
            )
        else:
            jax.distributed.initialize()
    return jax.process_count() > 1


def compilation_cache_dir(environ=None) -> str | None:
    """Where the CLIs keep XLA's compiled programs between runs: ``$JAXCOVER_XLA_CACHE``, else
    ``$XDG_CACHE_HOME/jaxcover/xla`` (default ``~/.cache/...``); None when the variable is
    ``off`` or empty (no cache)."""
    env = os.environ if environ is None else environ
    if "JAXCOVER_XLA_CACHE" in env:
        path = env["JAXCOVER_XLA_CACHE"].strip()
        return None if path.lower() in ("", "off", "0") else path
    base = env.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache"))
    return os.path.join(base, "jaxcover", "xla")


def enable_compilation_cache(environ=None) -> str | None:
    """JAX's persistent compilation cache at :func:`compilation_cache_dir`: a rerun of the same
    command loads its programs instead of compiling them (on this CPU most of an evaluation's
    time is compilation). The results do not depend on it. Returns the directory or None."""
    path = compilation_cache_dir(environ)
    if path is not None:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def is_main_process() -> bool:
    return jax.process_index() == 0


def make_mesh(n_devices: int | None = None) -> Mesh | None:
    """A 1-D data mesh over ``n_devices`` devices (default: all visible, on all hosts).

    Returns None for a single device in a single process (the plain, unsharded program). With
    several processes, every process contributes ``n_devices / process_count`` local devices.
    """
    n_proc = jax.process_count()
    total = jax.device_count()
    n = total if n_devices is None else int(n_devices)
    if n < 1:
        raise ValueError(f"--devices must be >= 1, got {n}")
    if n > total:
        hint = ""
        if jax.default_backend() == "cpu":
            hint = (
                "; on CPU, emulate devices with "
                f"XLA_FLAGS=--xla_force_host_platform_device_count={n}"
            )
        raise ValueError(f"asked for {n} devices but only {total} are visible{hint}")
    if n == 1 and n_proc == 1:
        return None
    if n % n_proc:
        raise ValueError(f"--devices {n} must be a multiple of the process count {n_proc}")
    per = n // n_proc
    devices = []
    for p in range(n_proc):
        local = sorted((d for d in jax.devices() if d.process_index == p), key=lambda d: d.id)
        if len(local) < per:
            raise ValueError(f"process {p} has {len(local)} devices, {per} needed")
        devices += local[:per]
    return Mesh(np.asarray(devices), (DATA_AXIS,), axis_types=(jax.sharding.AxisType.Auto,))


def mesh_size(mesh: Mesh | None) -> int:
    return 1 if mesh is None else int(mesh.size)


def describe(mesh: Mesh | None) -> str:
    if mesh is None:
        d = jax.devices()[0]
        return f"1 device ({d.platform})"
    d = mesh.devices.flat[0]
    hosts = len({x.process_index for x in mesh.devices.flat})
    return f"{mesh.size} {d.platform} devices on {hosts} host(s), data-parallel"


def batch_spec(ndim: int, axis: int = 0) -> P:
    spec = [None] * ndim
    spec[axis] = DATA_AXIS
    return P(*spec)


def shard_batch(tree, mesh: Mesh | None, axis: int = 0):
    """Inside jit: constrain every leaf to be split over devices along ``axis``."""
    if mesh is None:
        return tree
    return jax.tree.map(
        lambda x: jax.lax.with_sharding_constraint(
            x, NamedSharding(mesh, batch_spec(x.ndim, axis))
        ),
        tree,
    )


def replicate_constraint(tree, mesh: Mesh | None):
    """Inside jit: constrain every leaf to be replicated on all devices."""
    if mesh is None:
        return tree
    sh = NamedSharding(mesh, P())
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, sh), tree)


def split_gathered(fn, mesh: Mesh | None):
    """``fn`` over batched arguments, for use inside jit: the arguments split over ``mesh``'s
    devices along their leading axis, the outputs gathered (replicated on every device)."""
    return lambda *batch: replicate_constraint(fn(*shard_batch(batch, mesh)), mesh)


def replicate(tree, mesh: Mesh | None):
    """Host values (the same on every process) -> arrays replicated over the mesh.

    Works across hosts (``make_array_from_callback`` only asks each process for its own
    devices' data). A no-op without a mesh.
    """
    if mesh is None:
        return tree
    sh = NamedSharding(mesh, P())

    def put(x):
        if isinstance(x, jax.Array) and x.sharding == sh:
            return x
        host = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(host.shape, sh, lambda idx: host[idx])

    return jax.tree.map(put, tree)


def to_host(tree):
    """Global arrays -> NumPy on every process (all-gathers non-addressable shards)."""
    if jax.process_count() == 1:
        return jax.device_get(tree)

    def get(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            if x.is_fully_replicated:
                return np.asarray(x.addressable_data(0))
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(jax.device_get(x))

    return jax.tree.map(get, tree)


def host_io(mesh: Mesh | None):
    """``(put, get)`` for host-side loops around jitted calls on ``mesh``: ``get`` turns the
    outputs into NumPy (:func:`to_host`) and ``put`` the host inputs into arrays the mesh's
    program takes: replicated over all processes' devices (:func:`replicate`) where there are
    several processes, unchanged in one (jit places them itself)."""
    if jax.process_count() > 1:
        return (lambda tree: replicate(tree, mesh)), to_host
    return (lambda tree: tree), to_host


def check_divisible(n: int, mesh: Mesh | None, what: str) -> None:
    d = mesh_size(mesh)
    if n % d:
        raise ValueError(
            f"{what} ({n}) must be divisible by the number of devices ({d}) for data-parallel runs"
        )


def log(msg: str) -> None:
    """Print on the main process only."""
    if is_main_process():
        print(msg, file=sys.stderr)
