"""A Ray cluster on this machine, as docs/scale.md's multi-node recipe starts one: a head
(`ray start --head`) and more nodes (`ray start --address HEAD:PORT`), on a port chosen free
at run time and their own temp dir. The suite's cluster fixtures and bench/bench_scale.py use it.

Stopped by killing the processes that name its temp dir: `ray stop` would stop every Ray on
the machine, the suite's own local Ray included.
"""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path


class LocalCluster:
    """A head of ``head_cpus`` CPUs and ``nodes`` more nodes of one CPU each, with Ray's
    ``RAY_AUTH_MODE`` ``auth_mode``. With token authentication the cluster has its own token
    file (made here as Ray makes one, so that nothing depends on ~/.ray); ``env`` is the
    environment a command joining it runs with.

    Example:
        >>> with LocalCluster(nodes=1) as cluster:  # doctest: +SKIP
        ...     cluster.address
        '127.0.0.1:41234'
    """

    def __init__(self, auth_mode: str = "token", nodes: int = 1, head_cpus: int | None = None):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        self.address = f"127.0.0.1:{port}"
        self.temp = tempfile.mkdtemp(prefix="ssr", dir="/tmp")  # short: Ray's socket paths have a length limit
        self._ray = str(Path(sys.executable).with_name("ray"))
        self._server_env = {**os.environ, "RAY_AUTH_MODE": auth_mode}
        self.env = dict(os.environ)
        if auth_mode == "token":
            token = Path(self.temp) / "token"
            token.write_text(secrets.token_hex(32))
            self._server_env["RAY_AUTH_TOKEN_PATH"] = self.env["RAY_AUTH_TOKEN_PATH"] = str(token)
        self._start(["--head", "--port", str(port), "--num-cpus", str(head_cpus or (1 if nodes else 2)),
                     "--include-dashboard", "false", "--temp-dir", self.temp])
        for _ in range(nodes):
            self.join_node()

    def _start(self, args: list[str]) -> None:
        try:
            subprocess.run([self._ray, "start", *args, "--disable-usage-stats"], env=self._server_env, check=True,
                           capture_output=True, timeout=120)
        except BaseException:
            self.stop()
            raise

    def join_node(self) -> None:
        """Another raylet of one CPU on this machine; its files go under the head's temp dir."""
        self._start(["--address", self.address, "--num-cpus", "1"])

    def processes(self, name: str | None = None) -> list:
        """The live processes of this cluster (those that name its temp dir; ``name``: only
        those of that process name, such as "raylet"), oldest first."""
        import psutil

        found = []
        for p in psutil.process_iter(["cmdline", "name", "create_time"]):
            try:
                if any(self.temp in arg for arg in p.info["cmdline"] or ()) and name in (None, p.info["name"]):
                    found.append(p)
            except psutil.Error:
                continue
        return sorted(found, key=lambda p: p.info["create_time"])

    def stop(self) -> None:
        """Kill this cluster's processes, wait for them to end, and remove its temp dir."""
        import psutil

        procs = self.processes()
        for p in procs:
            try:
                p.kill()
            except psutil.Error:
                continue
        psutil.wait_procs(procs, timeout=30)
        shutil.rmtree(self.temp, ignore_errors=True)

    def __enter__(self) -> "LocalCluster":
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()
