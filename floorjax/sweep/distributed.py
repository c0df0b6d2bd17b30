"""Multi-host sweeps on ``jax.distributed``: start-up, and moving arrays between hosts and global arrays.

Start every process with the same command plus its rank (see :func:`initialize`); the sweep engine then builds
one mesh over every process's devices (``jax.devices()``, process-major) with axes ``("hosts", "configs")``:

* a stateless stage splits the **frames** over hosts (each process loads only its contiguous share of the
  dataset) and the configs over each host's devices;
* a sequential stage (frames in order, state carried) splits the **configs** over every device of every host;
  each process loads every frame (the state of a config needs them all) and only its configs' values.

Results reach process 0 by ``process_allgather`` after each chunk; only process 0 writes the table and its
journal (the others never touch ``out``), so the ``out`` folder need not be shared. A resumed multi-host sweep:
process 0 reads the journal and broadcasts what is done; every process checks its own frames' content hashes.

On one machine (tests): ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, CPU collectives over gloo, the
coordinator on ``127.0.0.1:PORT``.
"""

from __future__ import annotations

import os

import jax
import numpy as np

#: environment variables that say this process is one task of a multi-process job JAX can auto-detect
_CLUSTER_SIZE_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "JAX_NUM_PROCESSES")


def cluster_detected() -> bool:
    """True inside a multi-task job that ``jax.distributed.initialize()`` detects by itself (a SLURM step
    (``srun``), Open MPI / MPICH ``mpirun``, or ``JAX_COORDINATOR_ADDRESS`` + ``JAX_NUM_PROCESSES``)."""
    for v in _CLUSTER_SIZE_VARS:
        try:
            n = int(os.environ.get(v, "1"))
        except ValueError:
            continue
        if n > 1 and (v != "SLURM_NTASKS" or "SLURM_STEP_ID" in os.environ):
            return True
    return False


#: run by :func:`initialize` through ``os.execv`` when JAX's backend was already up (``import floorjax`` creates
#: arrays): initialize first, then run the original command again (a script, or ``python -m module``)
_BOOT = """
import json, os, runpy, sys
import jax
spec = json.loads(os.environ["FLOORJAX_DIST_INIT"])
jax.config.update("jax_cpu_collectives_implementation", "gloo")
if spec is None:
    jax.distributed.initialize()
else:
    jax.distributed.initialize(coordinator_address=spec[0], num_processes=spec[1], process_id=spec[2])
cmd = sys.argv[1:]
if cmd[0] == "-m":
    sys.argv = [cmd[1]] + cmd[2:]
    runpy.run_module(cmd[1], run_name="__main__", alter_sys=True)
else:
    sys.argv = cmd
    runpy.run_path(cmd[0], run_name="__main__")
"""


def _reexec(spec) -> None:
    """Start this command again in this process (``os.execv``), joining the job before anything else."""
    import json
    import sys

    cmd = list(getattr(sys, "orig_argv", [])[1:])
    while cmd and cmd[0].startswith("-") and cmd[0] not in ("-m", "-c"):  # interpreter flags (-u, -X ...)
        cmd = cmd[2:] if cmd[0] in ("-X", "-W") else cmd[1:]
    if not cmd or cmd[0] == "-c" or os.environ.get("FLOORJAX_DIST_INIT") is not None:
        raise ValueError("--coordinator: JAX was already running in this process, so it cannot join a multi-process "
                         "job now; call floorjax.sweep.distributed.initialize(...) (or jax.distributed.initialize) "
                         "before importing floorjax, or run the floorjax command line")
    os.environ["FLOORJAX_DIST_INIT"] = json.dumps(spec)
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, [sys.executable, "-c", _BOOT, *cmd])


def initialize(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
               *, auto: bool = True) -> tuple[int, int]:
    """Join (or start) a multi-process JAX job; returns ``(process index, process count)``.

    Args:
        coordinator: ``HOST:PORT`` of process 0's coordinator service; with ``num_processes`` and ``process_id``.
            None: initialize only when :func:`cluster_detected` (``auto``), letting JAX read the cluster's
            environment; otherwise stay a single process.
        num_processes, process_id: the job's size and this process's rank (``0 .. num_processes - 1``).

    JAX can join a job only before its backend starts, and ``import floorjax`` starts it (module constants are
    arrays). So when the backend is already up, this *re-executes the running command* (``os.execv``: same
    process id, same arguments) with a small bootstrap that joins the job first; that is how ``floorjax sweep
    --coordinator ...`` works. From Python, call this (or ``jax.distributed.initialize``) before importing
    floorjax (import this module by path, or use ``jax.distributed`` directly). CPU collectives use gloo. Calling it
    again in a joined process is harmless.

    Raises:
        ValueError: only some of the three arguments given, or out of range.
    """
    given = [coordinator is not None, num_processes is not None, process_id is not None]
    if any(given) and not all(given):
        raise ValueError("--coordinator, --num-processes and --process-id: expected all three or none, got "
                         f"coordinator={coordinator!r}, num_processes={num_processes!r}, process_id={process_id!r}")
    if all(given):
        if ":" not in str(coordinator):
            raise ValueError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
        if int(num_processes) < 1 or not 0 <= int(process_id) < int(num_processes):
            raise ValueError(f"--process-id: expected 0..{int(num_processes) - 1} with --num-processes "
                             f"{num_processes}, got {process_id}")
    if jax.distributed.is_initialized():
        return jax.process_index(), jax.process_count()
    if not all(given) and not (auto and cluster_detected()):
        return 0, 1
    from jax._src import xla_bridge

    if xla_bridge.backends_are_initialized():
        _reexec([str(coordinator), int(num_processes), int(process_id)] if all(given) else None)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(coordinator_address=str(coordinator), num_processes=int(num_processes),
                                   process_id=int(process_id))
    else:
        jax.distributed.initialize()
    return jax.process_index(), jax.process_count()


def process_count() -> int:
    return jax.process_count()


def host_device_grid(devices) -> np.ndarray:
    """``(hosts, devices per host)`` array of ``devices`` grouped by process (rows in process order)."""
    by_proc: dict[int, list] = {}
    for d in devices:
        by_proc.setdefault(d.process_index, []).append(d)
    rows = [sorted(by_proc[p], key=lambda d: d.id) for p in sorted(by_proc)]
    if len({len(r) for r in rows}) != 1:
        raise ValueError(f"devices: every process needs the same number of devices, got "
                         f"{[len(r) for r in rows]}")
    return np.array(rows, dtype=object)


def put(tree, sharding):
    """Host pytree (the same full value on every process) -> global arrays with ``sharding``."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)

    def one(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])

    return jax.tree_util.tree_map(one, tree)


def put_local(tree, sharding, global_lead: int):
    """Host pytree of this process's rows (leading axis) -> global arrays of leading size ``global_lead``."""
    if jax.process_count() == 1:
        return jax.device_put(tree, sharding)
    return jax.tree_util.tree_map(
        lambda x: jax.make_array_from_process_local_data(sharding, np.asarray(x),
                                                         (global_lead,) + np.shape(x)[1:]), tree)


def gather(tree):
    """Global arrays -> full numpy arrays on every process (a collective: every process must call it)."""
    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


def allgather_host(tree):
    """Host numpy pytree per process -> stacked ``(processes, ...)`` numpy on every process (a collective)."""
    if jax.process_count() == 1:
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[None], tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=False))


def broadcast(tree):
    """Process 0's host pytree to every process (a collective)."""
    if jax.process_count() == 1:
        return tree
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.broadcast_one_to_all(tree))


def broadcast_text(text: str | None, size: int = 1 << 16) -> str | None:
    """Process 0's string (or None) to every process (a collective)."""
    buf = np.zeros(size + 1, np.uint8)
    if jax.process_index() == 0 and text is not None:
        b = text.encode()[:size]
        buf[0] = 1
        buf[1: 1 + len(b)] = np.frombuffer(b, np.uint8)
    buf = broadcast(buf)
    if not buf[0]:
        return None
    return bytes(buf[1:]).rstrip(b"\0").decode(errors="replace")


__all__ = ["initialize", "cluster_detected", "host_device_grid", "put", "put_local", "gather", "allgather_host",
           "broadcast", "broadcast_text"]
