"""The engine: per-sequence work on a real local Ray gives byte-identical outputs to this
process, in the jobs' order whatever order the tasks finish in; a killed worker is retried and
nothing half-written is left; bad options are one line."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ssda_core.engine import Engine, map_sequences
from ssda_core.errors import ConfigError
from tests.conftest import ROOT, run_cli
from tests.ray_cluster import LocalCluster

pytest.importorskip("ray")


def _square_after(i: int, signal_dir: str, wait_for: int | None) -> int:
    """i * i, once the driver has seen job ``wait_for`` finish (its ``on_done`` writes a file), so
    that the order the driver sees them finish in is fixed whatever the workers' start-up and
    the driver's polling take."""
    if wait_for is not None:
        deadline = time.time() + 60
        while not (Path(signal_dir) / f"seen{wait_for}").exists() and time.time() < deadline:
            time.sleep(0.02)
    return i * i


def test_results_come_in_the_jobs_order_whatever_order_tasks_finish(ray_local, tmp_path):
    # This module is not importable on Ray's workers (pytest imports it by path): send the
    # task function by value.
    ray_local.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    finished = []

    def seen(index: int) -> None:
        finished.append(index)
        (tmp_path / f"seen{index}").touch()

    jobs = [(0, str(tmp_path), 1), (1, str(tmp_path), None)]  # job 0 waits until job 1 is seen done
    out = list(map_sequences(_square_after, jobs, Engine("ray", workers=2), seen))
    assert out == [0, 1] and finished == [1, 0]
    local = tmp_path / "local"
    local.mkdir()
    finished.clear()
    assert list(map_sequences(_square_after, [(i, str(local), None) for i in range(4)], on_done=finished.append)) == [0, 1, 4, 9]
    assert finished == [0, 1, 2, 3]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_track_on_ray_writes_the_same_bytes(ray_local, kitti_dataset, tmp_path):
    from ssda_core.pipelines.track import track_dataset

    track_dataset(kitti_dataset, "pointrcnn", tmp_path / "local", "1,6,8", records=True)
    track_dataset(kitti_dataset, "pointrcnn", tmp_path / "ray", "1,6,8", engine=Engine("ray", workers=2), records=True)
    assert _files(tmp_path / "ray") == _files(tmp_path / "local")
    assert len(_files(tmp_path / "local")) == 3 * 4 + 1  # 3 classes and the records, 3 sequences; the marker
    # Records only when asked (issue 32): the results are the same bytes without them.
    track_dataset(kitti_dataset, "pointrcnn", tmp_path / "plain", "1,6,8", engine=Engine("ray", workers=2))
    plain = _files(tmp_path / "plain")
    assert not (tmp_path / "plain" / "records").exists()
    assert {k: v for k, v in plain.items() if k != ".ssda-output.json"} == {
        k: v for k, v in _files(tmp_path / "local").items() if not k.startswith("records") and k != ".ssda-output.json"}


def test_fit_covariance_on_ray_fits_the_same_numbers(ray_local, kitti_dataset):
    from ssda_core.engine import sequence_jobs
    from ssda_core.tracking.covariance import fit_covariances

    local = fit_covariances(kitti_dataset.sequences("0,2,5"), "pointrcnn")
    ray = Engine("ray", workers=2)
    remote = fit_covariances(sequence_jobs(kitti_dataset, "0,2,5", ray), "pointrcnn", engine=ray)
    assert remote[0].to_json() == local[0].to_json() and remote[1] == local[1]


def test_report_judgement_on_ray_is_the_same(ray_local, kitti_dataset):
    from ssda_core.engine import sequence_jobs
    from ssda_core.evaluation.judgement import judge_sequences, report_numbers

    missed_local, missed_ray = [], []
    local = judge_sequences(kitti_dataset.sequences("1,6"), "pointrcnn", missed=missed_local)
    ray = Engine("ray", workers=2)
    remote = judge_sequences(sequence_jobs(kitti_dataset, "1,6", ray), "pointrcnn", missed=missed_ray, engine=ray)
    assert missed_ray == missed_local and set(remote) == set(local)
    for k in local:
        for field in local[k].__dataclass_fields__:
            assert np.array_equal(getattr(remote[k], field), getattr(local[k], field)), (k, field)
    assert report_numbers(remote, missed=missed_ray) == report_numbers(local, missed=missed_local)


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    from ssda_core.sim.world import SimConfig, write_dataset

    return write_dataset(tmp_path_factory.mktemp("sim") / "data", 4, SimConfig(frames=25), seed=3)  # tasks of about a second: the kill test sees one run


def test_eval_sot_on_ray_collects_the_same_choices(ray_local, sim_dataset):
    import torch

    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding
    from ssda_core.embedding.sot import collect_trials, evaluate_sot
    from ssda_core.engine import sequence_jobs

    ds = open_dataset(sim_dataset)
    ray = Engine("ray", workers=2)
    local = collect_trials(ds.sequences(), ("Car",), True, seed=2, streams="sequence")
    remote = collect_trials(sequence_jobs(ds, None, ray), ("Car",), True, seed=2, streams="sequence", engine=ray)
    assert len(local) == len(remote) > 20
    for a, b in zip(local, remote):
        assert a.track == b.track and a.target == b.target
        assert np.array_equal(a.anchor, b.anchor) and np.array_equal(a.candidates, b.candidates)
    torch.manual_seed(0)
    model = PointNetEmbedding(EmbeddingConfig(widths=(16, 32, 64)))
    assert evaluate_sot(sequence_jobs(ds, None, ray), model, ("Car",), engine=ray) == evaluate_sot(ds.sequences(), model, ("Car",))
    with pytest.raises(ConfigError, match="cannot be shared out"):
        collect_trials(sequence_jobs(ds, None, ray), ("Car",), engine=ray)


@pytest.fixture(scope="module")
def local_shards(sim_dataset, tmp_path_factory):
    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.pseudo_labels import write_pseudo_labels

    out = tmp_path_factory.mktemp("local") / "pseudo"
    write_pseudo_labels(open_dataset(sim_dataset), "simulated", "tracker", out, None, ("Car",))
    return _files(out)


def test_pseudo_labels_on_ray_are_the_same_bytes(ray_local, sim_dataset, local_shards, tmp_path):
    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.pseudo_labels import write_pseudo_labels

    for workers in (1, 2, 3):  # whatever the number of workers
        write_pseudo_labels(open_dataset(sim_dataset), "simulated", "tracker", tmp_path / f"ray{workers}", None, ("Car",),
                            engine=Engine("ray", workers=workers))
        assert _files(tmp_path / f"ray{workers}") == local_shards
    assert len(local_shards) == 2 * 4 + 2  # 4 sequences' two files, pseudo.json, the marker


def test_a_killed_worker_is_retried_and_the_output_is_the_same(two_node_cluster, sim_dataset, local_shards, tmp_path):
    """Kill -9 the process of a running pseudo-labelling task (the command joins a two-node
    cluster with --address, as docs/scale.md starts one): Ray retries the task, the command
    succeeds, and its shards equal this process's. (The suite's own Ray is on loopback alone,
    as ssda's is: a driver started elsewhere finds no node of it to join.)"""
    out = tmp_path / "ray"
    address, env = two_node_cluster
    cmd = [sys.executable, "-c", "from apps.cli import main; main()", "pseudo-label", str(sim_dataset), "--detections",
           "simulated", "--split", "all", "--classes", "Car", "--out", str(out), "--engine", "ray", "--workers", "2",
           "--address", address]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    killed = None
    deadline = time.time() + 120
    while killed is None and proc.poll() is None and time.time() < deadline:
        found = subprocess.run(["pgrep", "-f", "ray::_label_one"], capture_output=True, text=True).stdout.split()
        if found:
            killed = int(found[0])
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=300)
    assert killed is not None, "no task process was seen running"
    if proc.returncode == 0:
        assert _files(out) == local_shards, "the retried run differs"
    else:  # Ray gave up: one line, exit 1, nothing at --out
        assert proc.returncode == 1 and stderr.strip().count("\n") == 0 and not out.exists(), stderr
    assert not list(tmp_path.glob("ray.partial-*"))


def test_bad_engine_options_are_one_line(kitti_root, tmp_path):
    # The library names the setting; the CLI shows its flag (apps.entry.in_flags).
    from apps.entry import in_flags

    for kwargs, says, field in (({"kind": "spark"}, "^engine must be local or ray", "engine"),
                                ({"address": "auto"}, "use it with engine ray", "address"),
                                ({"kind": "ray", "workers": 0}, "^workers must be at least 1", "workers")):
        with pytest.raises(ConfigError, match=says) as e:
            Engine(**kwargs)
        assert e.value.field == field and in_flags(e.value).startswith(f"--{field} ")
        assert "--" not in str(e.value) and "use it with engine" not in in_flags(e.value)  # every setting named is a flag there
    r = run_cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--out", tmp_path / "o", "--engine", "spark")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Invalid value for '--engine': 'spark' is not one of 'local', 'ray'" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_the_experiment_on_ray_writes_what_its_stages_write_locally(ray_local, tmp_path):
    """experiment paper --engine ray: its pseudo-labels and tracking results are the files the
    local stages write from the same world (and so its numbers are the local engine's). On the
    paper's 2 Hz key-frame setting (issue 31): frames 0.5 s apart, the period in the results,
    motion's ID switches per 100 truth tracks counted."""
    from ssda_core.data.datasets import open_dataset
    from ssda_core.embedding.pseudo_labels import write_pseudo_labels
    from ssda_core.pipelines.paper import REGIMES, run_paper_experiment
    from ssda_core.pipelines.track import track_dataset

    out = tmp_path / "exp"
    results = run_paper_experiment(out, "smoke", log=lambda m: None, engine=Engine("ray", workers=2), setting="2hz",
                                   keep_world=True)
    assert results["table3"] is not None and results["setting"] == "2hz"
    assert results["world"]["frame_rate_hz"] == 2.0 and results["world"]["frames"] == 4  # 20 sweeps, every 5th a frame
    assert results["world"]["id_switches_per_100_truth_tracks"] == results["table3"]["motion_ids_per_100_tracks"] >= 0
    ds = open_dataset(out / "data")
    assert ds.frame_period == 0.5 and list(ds.sequences()[0].timestamps) == [0.0, 0.5, 1.0, 1.5]
    for regime, (source, assoc) in REGIMES.items():
        write_pseudo_labels(ds, source, assoc, tmp_path / regime, "train", ("Car",))
        assert _files(tmp_path / regime) == _files(out / "pseudo" / regime), regime
    track_dataset(ds, "simulated", tmp_path / "motion", ",".join(map(str, ds.split_ids("test"))), ("Car",))
    assert _files(tmp_path / "motion") == _files(out / "tracking" / "motion")


_LOOPBACK = {"127.0.0.1", "::1", "::ffff:127.0.0.1"}


def _listening(root_pid: int) -> set[tuple[str, str, int]]:
    """(process name, address, port) of every TCP socket listening in a process and its descendants."""
    import psutil

    try:
        procs = [psutil.Process(root_pid)]
        procs += procs[0].children(recursive=True)
    except psutil.NoSuchProcess:
        return set()
    found = set()
    for p in procs:
        try:
            found |= {(p.name(), c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN}
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return found


def test_the_suites_own_ray_listens_on_loopback_only(ray_local):
    """The Ray the tests share (tests/conftest.py) is started as ssda starts its own: nothing it
    listens on is reachable from another machine while the suite runs."""
    found = _listening(os.getpid())
    assert found, "the test's Ray listens on nothing: its processes were not found"
    assert {"gcs_server", "raylet"} <= {name for name, _, _ in found}, found
    assert {ip for _, ip, _ in found} <= _LOOPBACK, sorted(found)


def test_a_local_ray_that_ssda_starts_listens_on_loopback_only(kitti_root, tmp_path):
    """Issue 34: `--engine ray` starts its own Ray listening on 127.0.0.1 alone (Ray runs what
    any client sends it): every socket its processes listen on during a run, read as the run goes."""
    cmd = [sys.executable, "-m", "apps", "track", str(kitti_root), "--detections", "pointrcnn", "--split", "1,6",
           "--out", str(tmp_path / "ray"), "--engine", "ray", "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    seen: set = set()
    while proc.poll() is None:
        seen |= _listening(proc.pid)
        time.sleep(0.05)
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    names = {name for name, _, _ in seen}
    assert {"gcs_server", "raylet"} <= names, seen  # Ray's own servers were seen listening
    assert {ip for _, ip, _ in seen} <= _LOOPBACK, seen
    r = run_cli("track", kitti_root, "--detections", "pointrcnn", "--out", tmp_path / "x", "--engine", "ray", "--ray-host", "0.0.0.0")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("error: --ray-host 0.0.0.0:"), r.stderr


@pytest.fixture
def open_ray_head():
    """A head with token authentication off; yields (its address, a joining command's environment)."""
    with LocalCluster("disabled", nodes=0) as head:
        yield head.address, head.env


@pytest.fixture
def token_ray_head():
    """A head with token authentication on (Ray's default), with its own token."""
    with LocalCluster("token", nodes=0) as head:
        yield head.address, head.env


@pytest.fixture(scope="module")
def cluster():
    """One head and a second node, one CPU each, token authentication on, for every two-node
    test of the run (they share one pytest worker: tests/conftest.py); a test that kills the
    second node joins a fresh one before it ends."""
    with LocalCluster("token", nodes=1) as c:
        yield c


@pytest.fixture
def two_node_cluster(cluster):
    yield cluster.address, cluster.env


def test_joining_a_cluster_without_token_authentication_is_refused_unless_insecure(kitti_root, tmp_path, open_ray_head):
    """Issue 34: a cluster that accepts clients without a token runs code for anyone who reaches
    it; `--address` to one is refused in one line, and `--insecure-ray` joins it (the same bytes)."""
    address, _ = open_ray_head
    args = ("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--engine", "ray", "--address", address)
    r = run_cli(*args, "--out", tmp_path / "refused")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "accepts clients without a token" in r.stderr and "--insecure-ray" in r.stderr, r.stderr
    assert not (tmp_path / "refused").exists()
    r = run_cli(*args, "--out", tmp_path / "joined", "--insecure-ray")
    assert r.returncode == 0, r.stderr
    assert run_cli("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--out", tmp_path / "local").returncode == 0
    assert (tmp_path / "joined" / "Car" / "0001.txt").read_bytes() == (tmp_path / "local" / "Car" / "0001.txt").read_bytes()


def test_joining_a_token_cluster_works_with_its_token_and_says_where_one_goes_without(kitti_root, tmp_path, token_ray_head):
    """Issue 34: a cluster with token authentication is joined with its token; with none
    readable (RAY_AUTH_TOKEN_PATH at an empty file) the command stops in one line saying
    where the head's token goes, not that there is no cluster."""
    address, env = token_ray_head
    args = ("track", kitti_root, "--detections", "pointrcnn", "--split", "1", "--engine", "ray", "--address", address)
    r = run_cli(*args, "--out", tmp_path / "joined", env=env)
    assert r.returncode == 0, r.stderr
    (tmp_path / "empty").write_text("")
    r = run_cli(*args, "--out", tmp_path / "refused", env={**os.environ, "RAY_AUTH_TOKEN_PATH": str(tmp_path / "empty")})
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "wants a token this machine does not have" in r.stderr and "ray get-auth-token" in r.stderr, r.stderr


def test_a_two_node_cluster_runs_tasks_on_both_nodes_and_writes_the_local_bytes(kitti_root, tmp_path, two_node_cluster):
    """Issue 34: `track --address` on a head and a second node (one CPU each, on this machine):
    the node each sequence ran on is reported (`--json` sequences_by_node), both nodes ran some,
    and the files are the local engine's, byte for byte."""
    import json

    split = "1,2,6,8"
    address, env = two_node_cluster
    r = run_cli("track", kitti_root, "--detections", "pointrcnn", "--split", split, "--engine", "ray", "--address", address,
                "--out", tmp_path / "cluster", "--json", env=env)
    assert r.returncode == 0, r.stderr
    by_node = json.loads(r.stdout)["sequences_by_node"]
    assert len(by_node) == 2 and sum(by_node.values()) == 4 and "local" not in by_node, by_node
    assert run_cli("track", kitti_root, "--detections", "pointrcnn", "--split", split, "--out", tmp_path / "local").returncode == 0
    assert _files(tmp_path / "cluster") == _files(tmp_path / "local")


def _track_on_cluster(cluster, kitti_root, split: str, out: Path) -> subprocess.Popen:
    """`track --engine ray --address` to ``cluster`` as a user starts it, in its own process."""
    cmd = [sys.executable, "-m", "apps", "track", str(kitti_root), "--detections", "pointrcnn", "--split", split,
           "--engine", "ray", "--address", cluster.address, "--out", str(out), "--json"]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**cluster.env, "PYTHONPATH": str(ROOT)})


def _tracking_on(raylet) -> list:
    """The worker processes of node ``raylet`` running a `track` task now (their title names it)."""
    import psutil

    try:
        return [c for c in raylet.children(recursive=True) if "_track_one" in " ".join(c.cmdline() or [])]
    except psutil.Error:
        return []


def test_a_node_killed_mid_run_has_its_sequences_retried_on_the_other(kitti_root, tmp_path, cluster):
    """Issue 34: the second node's raylet killed (SIGKILL) while a sequence runs on it: Ray runs
    its tasks again on the head, the command ends well, and the files are the local engine's.
    A fresh second node joins afterwards, for the tests that share the cluster."""
    import json

    split = ",".join(str(i) for i in range(10))
    proc = _track_on_cluster(cluster, kitti_root, split, tmp_path / "cluster")
    second = cluster.processes("raylet")[-1]  # the node joined last
    killed = False
    try:
        deadline = time.time() + 300
        while proc.poll() is None and time.time() < deadline:
            if not killed and _tracking_on(second):
                for c in [second, *second.children(recursive=True)]:
                    c.kill()
                killed = True
            time.sleep(0.05)
        out, err = proc.communicate(timeout=300)
    finally:
        if killed:
            cluster.join_node()
    assert killed, "no sequence was seen running on the second node"
    assert proc.returncode == 0, err
    assert out.startswith("{"), out[:300]  # nothing but the JSON on stdout, a node lost or not
    assert sum(json.loads(out)["sequences_by_node"].values()) == 10
    assert run_cli("track", kitti_root, "--detections", "pointrcnn", "--split", split, "--out", tmp_path / "local").returncode == 0
    assert _files(tmp_path / "cluster") == _files(tmp_path / "local")
    assert not list(tmp_path.glob("cluster.partial-*"))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupting_the_driver_cancels_its_tasks_on_every_node_and_leaves_nothing(kitti_root, tmp_path, cluster, sig, code):
    """Issue 34: Ctrl-C (SIGINT) or SIGTERM at a `track --address` driver while both nodes run
    its sequences: it exits 130 / 143, no task of it runs on either node afterwards, and
    nothing is left at --out (not even a partial folder)."""
    proc = _track_on_cluster(cluster, kitti_root, ",".join(str(i) for i in range(21)), tmp_path / "out")
    raylets = cluster.processes("raylet")
    deadline = time.time() + 120
    while proc.poll() is None and time.time() < deadline and not all(_tracking_on(r) for r in raylets):
        time.sleep(0.02)
    assert proc.poll() is None and all(_tracking_on(r) for r in raylets), "the run was not seen busy on both nodes"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert "Traceback" not in err, err
    deadline = time.time() + 30  # a force-cancelled task's worker is killed by its raylet
    while any(_tracking_on(r) for r in raylets) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_tracking_on(r) for r in raylets), [_tracking_on(r) for r in raylets]
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_pseudo_labels_on_a_two_node_cluster_are_the_local_bytes(sim_dataset, local_shards, tmp_path, two_node_cluster):
    """Issue 34: `pseudo-label --address` on the two nodes: both label sequences (`--json`
    sequences_by_node) and the shards are this process's, byte for byte."""
    import json

    address, env = two_node_cluster
    r = run_cli("pseudo-label", sim_dataset, "--detections", "simulated", "--split", "all", "--classes", "Car", "--engine", "ray",
                "--address", address, "--out", tmp_path / "cluster", "--json", env=env)
    assert r.returncode == 0, r.stderr
    by_node = json.loads(r.stdout)["sequences_by_node"]
    assert len(by_node) == 2 and sum(by_node.values()) == 4, by_node
    assert _files(tmp_path / "cluster") == local_shards
