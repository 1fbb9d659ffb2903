import json

import numpy as np
import pytest
import torch
from conftest import cli
from conftest import synthetic_shard as _shard

from ssda_core.embedding.model import EmbeddingConfig, PointNetEmbedding, triplet_loss
from ssda_core.embedding.train import (
    TrainConfig,
    TripletIndex,
    load_checkpoint,
    load_model,
    save_checkpoint,
    train,
)
from ssda_core.errors import ConfigError, DataFormatError

SMALL = EmbeddingConfig(widths=(16, 32, 64))


def test_pointnet_shape_and_point_order_invariance():
    torch.manual_seed(0)
    model = PointNetEmbedding().eval()
    x = torch.randn(5, 150, 3)
    with torch.no_grad():
        e = model(x)
        e_perm = model(x[:, torch.randperm(150)])
    assert e.shape == (5, 1024)
    assert torch.allclose(e, e_perm, atol=1e-5)


def test_triplet_loss_exact():
    a = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    p = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # cos 1, cos 0
    n = torch.tensor([[0.0, 1.0], [1.0, 1.0]])  # cos 0, cos 0.707
    w = torch.tensor([1.0, 0.5])
    expected = (1.0 * max(0 - 1 + 0.2, 0) + 0.5 * max(0.70710678 - 0 + 0.2, 0)) / 2
    assert float(triplet_loss(a, p, n, w)) == pytest.approx(expected, rel=1e-6)


def test_index_weights_are_products_of_acs():
    idx = TripletIndex([_shard(np.random.default_rng(0))], min_points=20, max_gap=10)
    # Track 1: ACs 0.6 after its first detection; frames 0 -> 3 multiply three of them.
    rows = np.nonzero(idx.track == 1)[0]
    a = rows[idx.frame[rows] == 0][0]
    p = rows[idx.frame[rows] == 3][0]
    assert idx.cac(np.array([a]), np.array([p]))[0] == pytest.approx(0.6**3)
    assert all(len(idx.negatives[i]) == 3 for i in idx.anchors)


def test_oracle_weights_are_one_only_across_correct_associations(tmp_path):
    """Issue 31's oracle-weight ablation: a triplet's weight is 1 where every join between anchor
    and positive links one truth object, else 0 (an ID switch, an object to a false positive, a
    false positive carried on)."""
    sh = _shard(np.random.default_rng(0))  # 4 tracks x 6 frames
    truth = sh["track"].astype(np.int64).copy() + 10
    truth[(sh["track"] == 1) & (sh["frame"] >= 3)] = 99  # track 1 switches object at frame 3
    truth[(sh["track"] == 2) & (sh["frame"] == 2)] = -1  # track 2 joins a false positive at frame 2
    sh["truth"] = truth
    idx = TripletIndex([sh], 20, 10)

    def row(track, frame):
        return np.nonzero((idx.track == track) & (idx.frame == frame))[0][0]

    pairs = [((0, 0), (0, 5), 1.0), ((1, 0), (1, 2), 1.0), ((1, 0), (1, 3), 0.0), ((1, 3), (1, 5), 1.0),
             ((2, 0), (2, 1), 1.0), ((2, 1), (2, 2), 0.0), ((2, 1), (2, 4), 0.0), ((2, 2), (2, 3), 0.0), ((2, 3), (2, 5), 1.0)]
    a = np.array([row(*x) for x, _, _ in pairs])
    p = np.array([row(*y) for _, y, _ in pairs])
    assert idx.oracle(a, p).tolist() == [w for _, _, w in pairs]
    cfg = TrainConfig(epochs=1, batch_size=4, uncertainty=False, oracle_weights=True)
    assert cfg.weights(idx, a, p).tolist() == idx.oracle(a, p).tolist()
    assert TrainConfig().weights(idx, a, p).tolist() == idx.cac(a, p).tolist()
    with pytest.raises(ConfigError, match="^oracle_weights replaces the CAC weights"):
        TrainConfig(oracle_weights=True)
    del sh["truth"]  # real data has no truth: the ablation says so in one line
    with pytest.raises(ConfigError, match="^oracle weights need pseudo-labels with a truth column"):
        train(TripletIndex([sh], 20, 10), tmp_path / "m.pt", cfg, emb=SMALL)


def test_index_min_track_length_limits_anchors_not_negatives(tmp_path):
    sh = _shard(np.random.default_rng(0))  # 4 tracks x 6 frames
    keep = (sh["track"] != 3) | (sh["frame"] < 2)  # track 3: two detections
    sh = {k: v[keep] for k, v in sh.items()}
    sh["n_raw"][(sh["track"] == 2) & (sh["frame"] == 5)] = 5  # unusable, still counts in its track's length
    every = TripletIndex([sh], 20, 10, min_track_length=1)
    assert set(every.track[every.anchors]) == {0, 1, 2, 3}
    default = TripletIndex([sh], 20, 10)
    assert default.min_track_length == TrainConfig().min_track_length == 3 and set(default.track[default.anchors]) == {0, 1, 2}
    with pytest.raises(ConfigError, match="triplet index was made with"):  # the checkpoint would misreport how
        train(every, tmp_path / "m.pt", TrainConfig(epochs=1, batch_size=4), emb=SMALL)
    assert not (tmp_path / "m.pt").exists()
    for length, tracks in ((3, {0, 1, 2}), (6, {0, 1, 2}), (7, set())):
        idx = TripletIndex([sh], 20, 10, min_track_length=length)
        assert set(idx.track[idx.anchors]) == tracks
        # The short track's detections are still negatives of the others' anchors.
        assert all((idx.track[idx.negatives[i]] == 3).sum() == (idx.frame[i] < 2) for i in idx.anchors)
    with pytest.raises(ConfigError, match="^min_track_length"):
        TrainConfig(min_track_length=0)


@pytest.mark.parametrize("freeze", [True, False])
def test_batchnorm_statistics_frozen_or_updated_in_training(tmp_path, freeze):
    """Frozen (the default): the trained network keeps BatchNorm's initial statistics, so the
    one trained is the one evaluated; updated: they move to the training batches'."""
    idx = TripletIndex([_shard(np.random.default_rng(2))], 20, 10)
    cfg = TrainConfig(epochs=1, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=0, freeze_batchnorm=freeze)
    train(idx, tmp_path / "m.pt", cfg, emb=SMALL)
    state = load_checkpoint(tmp_path / "m.pt")["model"]
    means = [v for k, v in state.items() if k.endswith("running_mean")]
    variances = [v for k, v in state.items() if k.endswith("running_var")]
    assert means and len(means) == len(variances)
    unchanged = all(torch.equal(m, torch.zeros_like(m)) for m in means) and all(torch.equal(v, torch.ones_like(v)) for v in variances)
    assert unchanged == freeze


def test_resume_gives_the_same_result_as_an_uninterrupted_run(tmp_path):
    torch.set_num_threads(1)
    idx = TripletIndex([_shard(np.random.default_rng(1))], 20, 10)
    cfg = TrainConfig(epochs=2, batch_size=8, lr=1e-3, batches_per_epoch=3, seed=3)
    full = train(idx, tmp_path / "full.pt", cfg, emb=SMALL)
    one = train(idx, tmp_path / "part.pt", TrainConfig(**{**cfg.__dict__, "epochs": 1}), emb=SMALL)
    resumed = train(idx, tmp_path / "part.pt", cfg, resume=True, emb=SMALL)
    assert resumed[:1] == one and resumed == pytest.approx(full, abs=1e-7)
    a, b = load_checkpoint(tmp_path / "full.pt")["model"], load_checkpoint(tmp_path / "part.pt")["model"]
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6), k


def test_training_separates_tracks(tmp_path):
    torch.manual_seed(0)
    idx = TripletIndex([_shard(np.random.default_rng(2))], 20, 10)
    losses = train(idx, tmp_path / "sep.pt", TrainConfig(epochs=3, batch_size=16, lr=3e-3, batches_per_epoch=8), emb=SMALL)
    assert losses[-1] < losses[0]


def test_no_usable_triplet_is_an_error(tmp_path):
    sh = _shard(np.random.default_rng(0), n_tracks=1)
    with pytest.raises(ConfigError, match="no usable triplet"):
        train(TripletIndex([sh], 20, 10), tmp_path / "x.pt", TrainConfig(epochs=1), emb=SMALL)


def test_bad_checkpoints_and_pseudo_folders(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DataFormatError, match="not a loadable checkpoint"):
        load_model(bad)
    other = tmp_path / "other.pt"
    save_checkpoint(other, {"architecture": "resnet", "model": {}})
    with pytest.raises(DataFormatError, match="another architecture"):
        load_model(other)
    for args, needle in [
        (["eval", "sot", str(tmp_path), "--checkpoint", str(bad)], "not a loadable checkpoint"),
        (["train", str(tmp_path / "empty"), "--out", str(tmp_path / "o.pt")], "no pseudo-labels here"),
        (["pseudo-label", str(tmp_path), "--detections", "gt", "--crop-box", "truth", "--out", str(tmp_path / "pl")],
         "Invalid value for '--crop-box': 'truth' is not one of 'auto', 'rts', 'track', 'detection', 'smoothed'"),
        (["pseudo-label", str(tmp_path), "--detections", "gt", "--associations", "truth", "--out", str(tmp_path / "pl")],
         "Invalid value for '--associations': 'truth' is not one of 'tracker', 'gt'"),
    ]:
        (tmp_path / "empty").mkdir(exist_ok=True)
        r = cli(*args)
        assert r.returncode == 2 and needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "pl").exists()


@pytest.mark.slow
def test_pseudo_label_train_and_sot_end_to_end(tmp_path):
    from ssda_core.embedding.pseudo_labels import load_pseudo_labels
    from ssda_core.embedding.sot import evaluate_sot
    from ssda_core.sim.world import SimConfig, SimulatedSequence, write_dataset

    root = write_dataset(tmp_path / "sim", 2, SimConfig(frames=12, actors=14), seed=4)
    r = cli("pseudo-label", root, "--detections", "simulated", "--split", "0", "--out", tmp_path / "pl")
    assert r.returncode == 0, r.stderr
    assert "not used for training" in r.stdout
    summary, shards = load_pseudo_labels(tmp_path / "pl")
    assert summary["detections"] > 50 and shards[0]["crops"].shape[1:] == (150, 3)
    assert ((shards[0]["ac"] > 0) & (shards[0]["ac"] <= 1)).all()
    r = cli("train", tmp_path / "pl", "--out", tmp_path / "m.pt", "--epochs", "1", "--batches-per-epoch", "1", "--batch-size", "4",
                "--min-track-length", "3")
    assert r.returncode == 0, r.stderr
    assert load_checkpoint(tmp_path / "m.pt")["train"]["min_track_length"] == 3
    r = cli("train", tmp_path / "pl", "--out", tmp_path / "m0.pt", "--min-track-length", "0")
    assert r.returncode == 2 and "--min-track-length must be >= 1" in r.stderr and not (tmp_path / "m0.pt").exists()
    r = cli("eval", "sot", root, "--checkpoint", tmp_path / "m.pt", "--split", "1", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["choices"] > 10 and 0 <= res["accuracy"] <= 100 and res["mean_candidates"] >= 2
    chance = evaluate_sot([SimulatedSequence(SimConfig(frames=12, actors=14), seed=4, sequence_id=1)], "random-choice")
    assert chance.choices == res["choices"]
    # --min-score keeps only the detections scored at least that high, before tracking.
    r = cli("pseudo-label", root, "--detections", "simulated", "--split", "0", "--min-score", "5", "--out", tmp_path / "pl5")
    assert r.returncode == 0, r.stderr
    summary5, shards5 = load_pseudo_labels(tmp_path / "pl5")
    assert summary5["min_score"] == 5.0 and 0 < summary5["detections"] < summary["detections"]
    assert (shards5[0]["score"] >= 5).all() and (shards[0]["score"] < 5).any()


def _warm_model(config=EmbeddingConfig()):
    torch.manual_seed(1)
    model = PointNetEmbedding(config)
    model.train()
    with torch.no_grad():
        model(torch.randn(32, 150, 3))  # move the BatchNorm statistics off their defaults
    return model.eval()


@pytest.mark.parametrize("precision", ["fp32", "bf16", "auto"])
def test_every_fast_path_matches_the_module(precision):
    """Each path a machine may pick, forced here whatever this CPU has (CUDA's code path is the
    same code on another device)."""
    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.model import FastEmbedding, embed

    model = _warm_model()
    x = torch.randn(40, 150, 3)
    ref = embed(model, x)
    fast = FastEmbedding(model, plan("cpu", precision))
    got = fast(x)
    assert got.shape == ref.shape and got.dtype == torch.float32
    if fast.plan.dtype == torch.float32:
        assert torch.allclose(got, ref, rtol=1e-4, atol=1e-4)
    assert torch.nn.functional.cosine_similarity(got, ref).min() > 0.999
    assert fast(x[:0]).shape == (0, model.dim)


def test_folded_training_forward_has_the_modules_gradients():
    """The fused loop's forward (BatchNorm folded, points as matmul rows, the custom max-pool
    backward) gives the module's embeddings and the same gradients for every parameter."""
    from ssda_core.embedding.model import FoldedWeights, folded_forward

    model = _warm_model(EmbeddingConfig(widths=(16, 32, 64)))
    x = torch.randn(6, 150, 3)
    g = torch.randn(6, 64)
    (model(x) * g).sum().backward()
    ref = {n: p.grad.clone() for n, p in model.named_parameters()}
    model.zero_grad()
    (folded_forward(FoldedWeights.of(model), x) * g).sum().backward()
    for n, p in model.named_parameters():
        assert torch.allclose(p.grad, ref[n], rtol=1e-4, atol=1e-5), n


@pytest.mark.parametrize("hard", [True, False])
def test_fused_batch_gives_the_reference_loss_and_gradients(hard):
    """For the same triplets (the reference's own draws), the fused loop's batch -- each
    distinct crop once, the negatives mined in one masked matmul -- gives ssda 0.1's loss and
    gradients (float32 both), hard negatives or random ones."""
    from ssda_core.embedding.compute import plan
    from ssda_core.embedding.model import FastEmbedding
    from ssda_core.embedding.train import fused_batch, reference_batch

    idx = TripletIndex([_shard(np.random.default_rng(3), n_tracks=6)], 20, 10)
    model = _warm_model(SMALL)
    crops = torch.from_numpy(idx.crops)
    cfg = TrainConfig(batch_size=12, hard_negatives=hard)
    fp32 = plan("cpu", "fp32")
    loss = reference_batch(model, crops, idx, cfg, np.random.default_rng(5), hardest=FastEmbedding(model, fp32))
    loss.backward()
    ref = [p.grad.clone() for p in model.parameters()]
    model.zero_grad()
    rng = np.random.default_rng(5)  # the reference's draws, in its order
    a = rng.choice(idx.anchors, size=12, replace=len(idx.anchors) < 12)
    p = np.array([rng.choice(idx.positives[i]) for i in a])
    n = None if hard else np.array([rng.choice(idx.negatives[i]) for i in a])
    stats: dict = {}
    got = fused_batch(model, crops, idx, a, p, n, idx.cac(a, p), fp32, stats)
    got.backward()
    assert got.item() == pytest.approx(loss.item(), rel=1e-5) and loss.item() > 0
    for r, q in zip(ref, model.parameters()):
        assert torch.allclose(q.grad, r, rtol=1e-4, atol=1e-6)
    assert stats["trained"] <= 3 * 12 and (stats.get("mined", 0) > 0) == hard


def test_training_loops_both_learn_and_bfloat16_training_runs(tmp_path):
    from ssda_core.embedding.compute import plan

    idx = TripletIndex([_shard(np.random.default_rng(4))], 20, 10)
    cfg = TrainConfig(epochs=2, batch_size=8, lr=1e-3, batches_per_epoch=4, seed=0)
    for loop, precision in (("fused", "bf16"), ("reference", "fp32")):
        losses = train(idx, tmp_path / f"{loop}.pt", cfg, emb=SMALL, loop=loop, compute=plan("cpu", precision))
        assert len(losses) == 2 and all(np.isfinite(losses))
    with pytest.raises(ConfigError, match="loop must be one of"):
        train(idx, tmp_path / "x.pt", cfg, emb=SMALL, loop="fast")


def test_sot_scoring_embeds_shared_candidates_once_with_the_same_choices():
    from ssda_core.embedding.sot import SotTrial, score_trials

    torch.manual_seed(0)
    model = PointNetEmbedding(SMALL).eval()
    rng = np.random.default_rng(0)
    frames = [rng.normal(size=(n, 150, 3)).astype(np.float32) for n in (2, 3, 4, 3)]
    # Several anchors per frame, as collect_trials makes them: the frame's candidates are one array.
    shared = [SotTrial(rng.normal(size=(150, 3)).astype(np.float32), cands, int(rng.integers(len(cands))))
              for cands in frames for _ in range(3)]
    copies = [SotTrial(t.anchor, t.candidates.copy(), t.target) for t in shared]

    def choice(t):  # one trial at a time, nothing shared
        with torch.no_grad():
            e = torch.nn.functional.normalize(model(torch.from_numpy(np.concatenate([t.anchor[None], t.candidates]))), dim=1)
        return int(torch.argmax(e[1:] @ e[0]))

    from ssda_core.embedding.compute import plan

    expected = 100.0 * sum(choice(t) == t.target for t in shared) / len(shared)
    assert 0 < expected < 100  # the check can tell a wrong offset from a right one
    fp32 = plan("cpu", "fp32")  # the module's own precision: near-ties may go either way in bfloat16
    assert score_trials(shared, model, compute=fp32).accuracy == pytest.approx(expected)
    assert score_trials(copies, model, compute=fp32).accuracy == pytest.approx(expected)
