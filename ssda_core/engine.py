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

import importlib.util
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ssda_core.errors import ConfigError, EngineError

ENGINES = ("local", "ray")


LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass(frozen=True)
class Engine:
    """``kind``: local or ray. ``workers``: tasks in flight at once (ray; by default the
    cluster's CPUs). ``address``: an existing Ray cluster (``auto``, ``ray://host:10001``); none
    starts a local one with ``workers`` CPUs.

    ``ray_host``: where a local Ray that ssda starts listens: loopback (the default: no other
    machine can reach it, and Ray runs whatever code its clients send) or this machine's address
    on a network (Ray then listens on every interface). ``insecure_ray``: join a cluster at
    ``address`` even where it accepts clients without a token."""

    kind: str = "local"
    workers: int | None = None
    address: str | None = None
    ray_host: str = "127.0.0.1"
    insecure_ray: bool = False

    def __post_init__(self):
        if self.kind not in ENGINES:
            raise ConfigError(f"engine must be {' or '.join(ENGINES)}, got {self.kind!r}", field="engine")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"workers must be at least 1, got {self.workers}", field="workers")
        if self.kind == "local" and self.address is not None:
            raise ConfigError("address names a Ray cluster: use it with engine ray", field="address", also=("engine",))
        if self.address is not None:
            parse_address(self.address)  # refused before any work, in one line
        if self.ray_host not in LOOPBACK:
            import ipaddress

            try:
                unspecified = ipaddress.ip_address(self.ray_host).is_unspecified
            except ValueError:
                raise ConfigError(f"ray_host must be an IP address of this machine (or 127.0.0.1), got {self.ray_host!r}",
                                  field="ray_host") from None
            if unspecified:
                raise ConfigError(f"ray_host {self.ray_host}: give this machine's address on the network (Ray then listens "
                                  "on every interface) or 127.0.0.1", field="ray_host")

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


# Ray's own switch for a node that is one machine only (its default on macOS and Windows): its
# node address is then loopback and every server it starts listens there alone. Read by Ray
# when it is imported, and by its processes from their environment.
_LOCAL_ONLY_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def ensure_ray(engine: Engine):
    """The ``ray`` module, connected: to ``engine.address`` (refused in one line where that
    cluster accepts clients without a token, unless ``engine.insecure_ray``), else to the Ray this
    process already runs, else to a new local one with ``engine.workers`` CPUs (all by
    default), listening on ``engine.ray_host`` only when that is loopback."""
    import os
    import sys

    local_only = engine.address is None and engine.ray_host in LOOPBACK
    connected = "ray" in sys.modules and sys.modules["ray"].is_initialized()
    if engine.address is not None and not connected:  # asked before Ray is imported: it reads its modes then
        check_reachable(engine.address)
        auth = cluster_auth(engine.address)
        if auth == "open" and not engine.insecure_ray:
            raise ConfigError(f"address {engine.address}: that Ray cluster accepts clients without a token (started with "
                              "RAY_AUTH_MODE=disabled), so anyone who reaches it can run code on it; restart it with token "
                              "authentication (Ray's default, docs/scale.md) or pass insecure_ray", field="address",
                              also=("insecure_ray",))
        if auth == "open":  # asked for: this process speaks to it without a token too
            os.environ["RAY_AUTH_MODE"] = "disabled"
        if auth == "refused":
            raise ConfigError(f"address {engine.address}: that Ray cluster wants a token this machine does not have: copy "
                              "what `ray get-auth-token` prints on its head node to ~/.ray/auth_token here (docs/scale.md)",
                              field="address")
    if local_only and "ray" not in sys.modules:
        os.environ[_LOCAL_ONLY_ENV] = "0"
    ray = _ray()
    if not ray.is_initialized():
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "ERROR", "log_to_driver": False}
        if engine.address is not None:
            kwargs["address"] = engine.address
        else:  # "local": a new instance even where RAY_ADDRESS or a `ray start` cluster exists
            kwargs["address"] = "local"
            if engine.workers is not None:
                kwargs["num_cpus"] = engine.workers
            if not local_only:
                kwargs["_node_ip_address"] = engine.ray_host
        from ray._private import ray_constants

        # Ray imported before (a caller's own, or this process's own loopback start): its
        # module-level switch set for this start only (a cluster joined needs it on).
        was = ray_constants.ENABLE_RAY_CLUSTER
        ray_constants.ENABLE_RAY_CLUSTER = not local_only
        handlers = _termination_handlers()
        try:
            ray.init(**kwargs)
        except ConnectionError as e:
            raise ConfigError(f"address {engine.address}: no Ray cluster there ({e})", field="address") from None
        except ValueError as e:
            if "ray[client]" not in str(e):
                raise
            raise ConfigError(f"address {engine.address}: a ray:// address needs Ray's client: pip install "
                              f"'ray[client]=={ray.__version__}' (or give the cluster's HOST:6379 from a node of it)", field="address") from None
        finally:
            ray_constants.ENABLE_RAY_CLUSTER = was
            _restore(handlers)
    return ray


def _termination_handlers() -> dict:
    """This process's SIGTERM and SIGHUP handlers, where it can set them (the main thread)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    return {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}


def _restore(handlers: dict) -> None:
    """Put back the handlers :func:`_termination_handlers` saw. ray.init replaces SIGTERM's with
    its own (exit 15), and its core worker's crash handler then exits 1 on SIGTERM, so a driver
    would neither clean up its partial outputs nor exit 143."""
    import signal

    for sig, handler in handlers.items():
        if handler is not None:
            signal.signal(sig, handler)


def cluster_auth(address: str, timeout: float | None = None) -> str:
    """How the cluster at ``address`` (its GCS, ``HOST:PORT`` or ``auto``) treats clients:
    "open" (it answers one that sends no token: it then runs code for anyone who reaches it),
    "token" (it answers this machine's token), "refused" (it wants a token this machine does
    not have), or "unknown" (no answer, or a ``ray://`` address, Ray's client server, which is
    not asked). Asked from fresh processes (Ray holds its authentication mode per process)."""
    import os
    import subprocess
    import sys

    if address.startswith("ray://"):
        return "unknown"
    probe = ("import sys\nfrom ray._private.services import canonicalize_bootstrap_address_or_die as gcs\n"
             "from ray._raylet import GcsClient\nGcsClient(address=gcs(sys.argv[1])).internal_kv_get(b'ssda-probe', None, timeout=10)")

    def answers(env) -> tuple[bool, str]:
        try:
            r = subprocess.run([sys.executable, "-c", probe, address], env=env, capture_output=True, text=True,
                               timeout=timeout or ADDRESS_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            return False, ""
        return r.returncode == 0, r.stderr

    if answers({**os.environ, "RAY_AUTH_MODE": "disabled"})[0]:
        return "open"
    ok, err = answers(dict(os.environ))
    if ok:
        return "token"
    # Ray's words for a token missing, unreadable or wrong (its AuthenticationError, an
    # Unauthenticated RPC, or RAY_AUTH_TOKEN_PATH naming no token).
    said = err.lower()
    return "refused" if "authenticat" in said or ("token" in said and "auth" in said) else "unknown"


ADDRESS_TIMEOUT_S = 30.0


def parse_address(address: str) -> tuple[str, str, int] | None:
    """A Ray address as (scheme, host, port): ``HOST:PORT`` (scheme "gcs"), ``ray://HOST:PORT``
    (Ray's client server), ``[IPv6]:PORT``; None for ``auto`` (the cluster this node belongs
    to, which Ray finds itself). Anything else is one :class:`ConfigError` (Ray's own is a
    ValueError traceback). The one parser of an address: the Engine checks it when it is made.

    Example:
        >>> parse_address("10.0.0.5:6379"), parse_address("ray://head:10001"), parse_address("auto")
        (('gcs', '10.0.0.5', 6379), ('ray', 'head', 10001), None)
        >>> parse_address("notanaddress")
        Traceback (most recent call last):
        ...
        ssda_core.errors.ConfigError: address notanaddress: expected HOST:PORT, ray://HOST:PORT or auto
    """
    if address == "auto":
        return None
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "gcs", address
    host, _, port = rest.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if (scheme not in ("gcs", "ray") or not host or any(c in host for c in "/ @?#[]") or not port.isdigit()
            or not 0 < int(port) < 65536 or (scheme == "gcs" and sep)):
        raise ConfigError(f"address {address}: expected HOST:PORT, ray://HOST:PORT or auto", field="address")
    return scheme, host, int(port)


# HTTP/2's client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS and client
# server both are) answers with a SETTINGS frame of its own at once.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_H2_SETTINGS = 0x04


def check_reachable(address: str, timeout: float = ADDRESS_TIMEOUT_S) -> None:
    """A one-line :class:`ConfigError` unless a gRPC server (a Ray cluster's GCS or client
    server) answers at ``address`` within ``timeout`` seconds, connection and first answer
    together: Ray itself retries a dead address for minutes, and waits on a port that accepts
    and never answers for as long. ``auto`` is left to Ray."""
    import socket

    parsed = parse_address(address)
    if parsed is None:
        return
    scheme, host, port = parsed
    if scheme == "ray" and importlib.util.find_spec("grpc") is None:  # Ray's own test for its client's extra
        raise ConfigError(f"address {address}: a ray:// address needs Ray's client: pip install 'ray[client]' "
                          "(or give the cluster's HOST:6379 from a node of it)", field="address")
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as conn:
            conn.settimeout(max(0.1, deadline - time.monotonic()))
            conn.sendall(_H2_PREFACE)
            head = conn.recv(9)
    except TimeoutError:
        raise ConfigError(f"address {address}: nothing answered within {timeout:.0f} s (a Ray cluster's GCS port, 6379 by "
                          "default, answers at once)", field="address") from None
    except OSError as e:
        raise ConfigError(f"address {address}: no Ray cluster there ({e.strerror or e})", field="address") from None
    if head[:1] in (b"\x15", b"\x16"):  # a TLS record (an alert to the clear-text preface): a cluster with RAY_USE_TLS
        return
    if len(head) < 9 or head[3] != _H2_SETTINGS:
        raise ConfigError(f"address {address}: something answered, but not as a Ray cluster (no gRPC)", field="address")


def _on_node(task: Callable[..., Any], *job):
    """``task(*job)`` in a Ray task, with the id of the node it ran on."""
    import ray

    return ray.get_runtime_context().get_node_id(), task(*job)


def map_sequences(task: Callable[..., Any], jobs: Sequence[tuple], engine: Engine = LOCAL,
                  on_done: Callable[[int], None] | None = None, nodes: list | None = None) -> Iterator[Any]:
    """``task(*job)`` for every job, yielded in the jobs' order (``on_done(index)`` after each
    finishes, in whatever order they finish). Local: one after another in this process. Ray: one task per
    job, at most ``engine.workers`` in flight; a task that fails (its process killed, say) is
    retried by Ray up to 3 times, then its error stops the run. ``nodes``: gets the id of the
    Ray node each job ran on, in the jobs' order ("local" for this process)."""
    if engine.kind == "local":
        for i, job in enumerate(jobs):
            result = task(*job)
            if on_done is not None:
                on_done(i)
            if nodes is not None:
                nodes.append("local")
            yield result
        return
    import sys

    ray = ensure_ray(engine)
    # Named after the task (a worker's process title, Ray's task lists), not the wrapper.
    remote = ray.remote(num_cpus=1, max_retries=3)(_on_node).options(name=getattr(task, "__name__", "task"))
    limit = engine.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    pending: dict[Any, int] = {}
    done: dict[int, Any] = {}
    following = 0
    submitted = 0
    # Ray prints the cluster's error messages (a task retried, a node lost) to this process's
    # stdout: sent to stderr while the tasks run, so that stdout stays the caller's (--json).
    stdout, sys.stdout = sys.stdout, sys.stderr
    try:
        while following < len(jobs):
            while submitted < len(jobs) and len(pending) < limit:
                pending[remote.remote(task, *jobs[submitted])] = submitted
                submitted += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index = pending.pop(ref)
                done[index] = ref
                if on_done is not None:
                    on_done(index)
            while following in done:
                node, result = _get(ray, done.pop(following))
                if nodes is not None:
                    nodes.append(node)
                yield result
                following += 1
    finally:
        sys.stdout = stdout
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
