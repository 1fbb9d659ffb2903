"""Where per-sequence work runs: in this process (``local``) or as one Ray task per sequence
(``ray``: a local Ray started on demand, or an existing cluster at ``address``).

The work of one sequence is a plain function of picklable arguments that returns its results;
the caller writes them, in the sequences' order, so that an output is byte-identical whatever
the engine, the number of workers or the order in which tasks finish. A task re-opens its
dataset from its folder (which must be on storage every node sees); nothing but the results
travels back.

Ray is an optional extra (``pip install -e ".[scale]"``); without it ``ray`` stops with a
one-line error saying so.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ssda_core.errors import ConfigError, EngineError

ENGINES = ("local", "ray")


@dataclass(frozen=True)
class Engine:
    """``kind``: local or ray. ``workers``: tasks in flight at once (ray; by default the
    cluster's CPUs). ``address``: an existing Ray cluster (``auto``, ``ray://host:10001``); none
    starts a local one with ``workers`` CPUs."""

    kind: str = "local"
    workers: int | None = None
    address: str | None = None

    def __post_init__(self):
        if self.kind not in ENGINES:
            raise ConfigError(f"engine must be {' or '.join(ENGINES)}, got {self.kind!r}", field="engine")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"workers must be at least 1, got {self.workers}", field="workers")
        if self.kind == "local" and self.address is not None:
            raise ConfigError("address names a Ray cluster: use it with engine ray", field="address", also=("engine",))

    def describe(self) -> str:
        if self.kind == "local":
            return "local (this process)"
        where = self.address or "a local Ray"
        return f"ray ({where}, {self.workers or 'all'} workers)"


LOCAL = Engine()


class SequenceSource:
    """A sequence named by what it takes to make it again (small and picklable): a task opens
    it on its own process. Subclasses: :class:`SequenceRef` (a dataset folder and an id) and
    :class:`ssda_core.sim.world.SimulatedSequenceSource` (a configuration and a seed)."""

    def open(self):
        raise NotImplementedError


@dataclass(frozen=True)
class SequenceRef(SequenceSource):
    """A sequence by its dataset folder and id (and the sweeps a frame aggregates: nuScenes; the
    frame rate given for a KITTI-layout folder, None: the folder's own)."""

    root: str
    sequence_id: int
    sweeps: int = 1
    frame_rate: float | None = None

    def open(self):
        from ssda_core.data.datasets import open_dataset

        return open_dataset(self.root, sweeps=self.sweeps, frame_rate=self.frame_rate).sequence(self.sequence_id)


def sequence_jobs(dataset, split, engine: Engine) -> list:
    """The split's sequences as the engine passes them: the objects themselves (local), or a
    :class:`SequenceRef` each (ray; the dataset must be a folder). A list of
    :class:`SequenceSource` is passed as it is to either engine (each opened where it runs)."""
    if not hasattr(dataset, "sequences"):
        items = list(dataset)
        if engine.kind == "ray" and not all(isinstance(i, SequenceSource) for i in items):
            raise ConfigError("engine ray works on a dataset folder or sequence sources (each task opens its own), "
                              "not on sequences in memory", field="engine")
        return items
    sequences = dataset.sequences(split)
    if engine.kind == "local":
        return sequences
    sweeps = getattr(dataset, "sweeps", 1)
    # Absolute: a task runs in its worker's folder, not this process's.
    root = str(Path(dataset.root).resolve())
    rate = getattr(dataset, "frame_rate_given", None)
    return [SequenceRef(root, int(s.sequence_id), sweeps, rate) for s in sequences]


def resolve_sequence(item):
    """A sequence object as it is; a :class:`SequenceSource` opened."""
    return item.open() if isinstance(item, SequenceSource) else item


def _ray():
    try:
        import ray
    except ImportError:
        raise ConfigError('engine ray needs Ray: pip install -e ".[scale]" (make setup installs it)', field="engine") from None
    return ray


def ensure_ray(engine: Engine):
    """The ``ray`` module, connected: to ``engine.address``, else to the Ray this process
    already runs, else to a new local one with ``engine.workers`` CPUs (all by default)."""
    ray = _ray()
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "ERROR", "log_to_driver": False}
        if engine.address is not None:
            check_reachable(engine.address)
            kwargs["address"] = engine.address
        else:  # "local": a new instance even where RAY_ADDRESS or a `ray start` cluster exists
            kwargs["address"] = "local"
            if engine.workers is not None:
                kwargs["num_cpus"] = engine.workers
        try:
            ray.init(**kwargs)
        except ConnectionError as e:
            raise ConfigError(f"address {engine.address}: no Ray cluster there ({e})", field="address") from None
        except ValueError as e:
            if "ray[client]" not in str(e):
                raise
            raise ConfigError(f"address {engine.address}: a ray:// address needs Ray's client: pip install "
                              f"'ray[client]=={ray.__version__}' (or give the cluster's HOST:6379 from a node of it)", field="address") from None
    return ray


ADDRESS_TIMEOUT_S = 30.0


def check_reachable(address: str, timeout: float = ADDRESS_TIMEOUT_S) -> None:
    """A one-line :class:`ConfigError` unless something answers at ``address``'s host and port
    within ``timeout`` seconds (Ray itself retries a dead address for minutes). ``auto`` (the
    cluster this node belongs to) is left to Ray."""
    import socket

    host_port = address.split("://", 1)[-1]
    if address == "auto" or ":" not in host_port:
        return
    host, _, port = host_port.rpartition(":")
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"address {address}: expected HOST:PORT, ray://HOST:PORT or auto", field="address")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except TimeoutError:
        raise ConfigError(f"address {address}: nothing answered within {timeout:.0f} s", field="address") from None
    except OSError as e:
        raise ConfigError(f"address {address}: no Ray cluster there ({e.strerror or e})", field="address") from None


def map_sequences(task: Callable[..., Any], jobs: Sequence[tuple], engine: Engine = LOCAL,
                  on_done: Callable[[int], None] | None = None) -> Iterator[Any]:
    """``task(*job)`` for every job, yielded in the jobs' order (``on_done(index)`` after each
    finishes, in whatever order they finish). Local: one after another in this process. Ray: one task per
    job, at most ``engine.workers`` in flight; a task that fails (its process killed, say) is
    retried by Ray up to 3 times, then its error stops the run."""
    if engine.kind == "local":
        for i, job in enumerate(jobs):
            result = task(*job)
            if on_done is not None:
                on_done(i)
            yield result
        return
    ray = ensure_ray(engine)
    remote = ray.remote(num_cpus=1, max_retries=3)(task)
    limit = engine.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    pending: dict[Any, int] = {}
    done: dict[int, Any] = {}
    following = 0
    submitted = 0
    try:
        while following < len(jobs):
            while submitted < len(jobs) and len(pending) < limit:
                pending[remote.remote(*jobs[submitted])] = submitted
                submitted += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index = pending.pop(ref)
                done[index] = ref
                if on_done is not None:
                    on_done(index)
            while following in done:
                yield _get(ray, done.pop(following))
                following += 1
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)


def _get(ray, ref):
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as e:
        if isinstance(e.cause, Exception):
            raise e.cause from None  # the task's own error: a typed SsdaError stays one line
        raise
    except ray.exceptions.RayError as e:
        raise EngineError(f"a Ray task failed past its retries: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
