"""Running on a Ray cluster (the optional extra ``pegvs[fleet]``): ``--ray``, the connection,
and the environment every worker starts with.

``--ray local`` starts Ray inside the process (a one-machine cluster bound to the loopback
address); ``--ray auto`` joins the cluster ``$RAY_ADDRESS`` names; anything else is a
cluster's address (``HOST:PORT``, or ``ray://HOST:PORT`` for Ray Client).  Without
``--ray`` no command imports Ray, and nothing changes.

Only Ray core is used: tasks and actors (no ``ray[data]``, which needs pandas).  Ray is
imported here lazily, so pegvs works without the extra.

Threads under contention: torch's OpenMP threads spin while they wait for work
(``OMP_WAIT_POLICY`` active), and on a shared machine they spin on cores that other
processes need; Mesa's llvmpipe renders on as many threads as there are cores.  Every
worker, trainer and the configure loop's trainer therefore starts with
:func:`thread_env`: ``OMP_NUM_THREADS``, ``MKL_NUM_THREADS``, ``OPENBLAS_NUM_THREADS`` and
``LP_NUM_THREADS`` at its CPU share, ``OMP_WAIT_POLICY=PASSIVE``, set in the process's
environment before torch loads (Ray's ``runtime_env`` ``env_vars``, or the child's
environment).  ``bench/fleet.py`` measures the effect.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from vsdata.errors import FleetError

NAMESPACE = "pegvs"
"""The Ray namespace of pegvs's named actors (an operator finds them with
``ray.util.list_named_actors()`` in it)."""
RAY_HELP = (
    "run on Ray: 'local' starts Ray in this process, 'auto' joins $RAY_ADDRESS, anything"
    " else is a cluster address HOST:PORT (needs the extra pegvs[fleet])"
)
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "LP_NUM_THREADS")
"""The thread counts :func:`thread_env` sets (LP_NUM_THREADS: Mesa llvmpipe's renderer)."""
PASSED_ON = ("MUJOCO_GL", "PEGVS_REGISTRY")
"""Variables of the driver's environment that a worker gets too (when the driver has them)."""
CONNECT_TIMEOUT_S = 5.0
"""How long a cluster address may take to accept a TCP connection before it is unreachable."""


def thread_env(threads: int = 1) -> dict[str, str]:
    """The environment of a worker that may use ``threads`` cores (see the module docstring)."""
    n = str(max(1, int(threads)))
    env = {name: n for name in THREAD_VARS}
    env["OMP_WAIT_POLICY"] = "PASSIVE"
    return env


def worker_env(threads: int = 1) -> dict[str, str]:
    """:func:`thread_env` plus :data:`PASSED_ON` from this process's environment."""
    env = {k: os.environ[k] for k in PASSED_ON if os.environ.get(k)}
    env.update(thread_env(threads))
    return env


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (``--workers 0`` is a usage error, exit 2)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_ray_arguments(parser: argparse.ArgumentParser, workers: str | None = None) -> None:
    """``--ray ADDRESS`` and, with ``workers`` (its help), ``--workers N``."""
    group = parser.add_argument_group("fleet (Ray)")
    group.add_argument("--ray", default=None, metavar="ADDRESS", help=RAY_HELP)
    if workers is not None:
        group.add_argument("--workers", type=positive_int, default=None, metavar="N", help=workers)


def check_workers(args: argparse.Namespace, default: int = 2) -> int:
    """The worker count of ``args`` (``default`` when not given); ``--workers`` needs ``--ray``."""
    workers = getattr(args, "workers", None)
    if workers is not None and getattr(args, "ray", None) is None:
        raise FleetError("--workers needs --ray (local, auto or a cluster address)")
    return default if workers is None else int(workers)


def require_ray() -> Any:
    """The ``ray`` module, or :class:`FleetError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise FleetError("--ray needs Ray: install the extra, pip install 'pegvs[fleet]'") from None
    return ray


def resolve_address(address: str) -> str | None:
    """The address to connect to (None: start Ray locally); ``auto`` reads ``$RAY_ADDRESS``."""
    text = address.strip()
    if text == "local":
        return None
    if text == "auto":
        env = os.environ.get("RAY_ADDRESS", "").strip()
        if not env:
            raise FleetError("--ray auto: RAY_ADDRESS is not set (or give the address itself)")
        return env
    if not text:
        raise FleetError("--ray: empty address (local, auto or HOST:PORT)")
    return text


def _check_reachable(address: str) -> None:
    """A TCP connection to ``address``'s host and port, or :class:`FleetError` at once (Ray's
    own connection retries for minutes before it gives up)."""
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port_text = rest.rstrip("/").rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise FleetError(f"--ray {address}: not a cluster address (HOST:PORT, local or auto)")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port_text)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise FleetError(f"cannot reach the Ray cluster at {address}: {why}") from None


@dataclass(frozen=True)
class Cluster:
    """A connection to a Ray cluster (what :func:`connect` yields)."""

    ray: Any  # the ray module
    address: str  # "local" or the address joined

    @property
    def cpus(self) -> float:
        """The cluster's CPUs (logical, as Ray schedules them)."""
        return float(self.ray.cluster_resources().get("CPU", 0.0))

    @property
    def gpus(self) -> float:
        """The cluster's GPUs."""
        return float(self.ray.cluster_resources().get("GPU", 0.0))


@contextlib.contextmanager
def connect(address: str, *, num_cpus: int | None = None) -> Iterator[Cluster]:
    """Start (``local``) or join a Ray cluster for the ``with`` block; disconnect after.

    Every worker of the job starts with :func:`worker_env` (one thread each; tasks that
    train ask for more in their own ``runtime_env``).  An unreachable address, a missing
    Ray or a refused connection (e.g. no authentication token) is :class:`FleetError`.
    """
    target = resolve_address(address)
    if target is None:
        # a one-machine cluster that no other node joins: bind it to the loopback address
        # (Ray's switch for that is named after the platforms where it is the default)
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    else:
        _check_reachable(target)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = require_ray()
    options: dict[str, Any] = {
        "namespace": NAMESPACE,
        "runtime_env": {"env_vars": worker_env(1)},
        "logging_level": "ERROR",
        "log_to_driver": False,
        "configure_logging": True,
    }
    if target is None:
        options.update(include_dashboard=False, num_cpus=num_cpus)
    else:
        options["address"] = target
    try:
        ray.init(**options)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, AuthenticationError
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise FleetError(f"cannot join the Ray cluster at {address}: {first}") from None
    try:
        yield Cluster(ray, "local" if target is None else target)
    finally:
        ray.shutdown()


def first_line(exc: BaseException) -> str:
    """The first line of what a (remote) exception says, without Ray's traceback framing."""
    cause = getattr(exc, "cause", None)
    if isinstance(cause, BaseException) and cause is not exc:
        return first_line(cause)
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def on_every_node(cluster: Cluster, fn: Any, *args: Any) -> list[tuple[str, Any]]:
    """``fn(*args)`` once on every alive node of the cluster (no CPU reserved): each node's
    address and what ``fn`` returned there.  For the checks that a worker anywhere must
    pass before work starts (its cards, a shared path it must write)."""
    ray = cluster.ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    remote = ray.remote(num_cpus=0)(fn)
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    refs = [
        remote.options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)
        ).remote(*args)
        for n in nodes
    ]
    try:
        results = ray.get(refs)
    except Exception as exc:
        raise FleetError(f"a check on the cluster's nodes failed: {first_line(exc)}") from None
    return [(str(n.get("NodeManagerAddress")), r) for n, r in zip(nodes, results, strict=True)]


def check_nodes(cluster: Cluster, fn: Any, *args: Any) -> None:
    """:func:`on_every_node` of a check that returns None (fine) or a problem; the first
    problem is :class:`FleetError` naming the node."""
    for node, problem in on_every_node(cluster, fn, *args):
        if problem:
            raise FleetError(f"on worker node {node}: {problem}")


def trainer_env(cpus: int | None) -> dict[str, str]:
    """The environment of a trainer child process: this one's, with :func:`thread_env` of
    ``cpus`` (None: ``OMP_NUM_THREADS`` where this environment sets it, else min(2, cores),
    torch's count in training) so that torch reads it when it loads."""
    env = dict(os.environ)
    if cpus is None:
        given = env.get("OMP_NUM_THREADS", "")
        cpus = int(given) if given.isdigit() and int(given) > 0 else min(2, os.cpu_count() or 1)
    env.update(thread_env(cpus))
    return env
