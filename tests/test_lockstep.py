"""Lockstep training (manipred.training.lockstep): N models at once give what N separate Lightning fits give.

The guarantees: each model trains to exactly the same weights whatever it is trained with (bit for bit); the
same trained weights and predictions as separate Lightning fits (float tolerance), each model keeping its
own shuffle order and its own optimiser when the models have different numbers of steps; crossval on
the lockstep path gives the per-fold results of the round-by-round path and resumes after a kill inside
the lockstep training and after one between folds; a baseline falls back to round by round.
"""
import csv
import json
from pathlib import Path

import lightning as L
from lightning.pytorch.loggers import Logger
import numpy as np
import pytest
import torch
import yaml

from manipred.core.contract import load_predictions
from manipred.features.datamodule import SequenceDataModule
from manipred.training import lockstep
from manipred.models.module import ManipulationModule
from tests.conftest import make_feature_dataset

HEADS = {"action": "action", "force": {"name": "force", "weight": 0.5}}


def _module(enc: str, lr: float = 0.01, opt=torch.optim.Adam) -> ManipulationModule:
    torch.manual_seed(0)
    return ManipulationModule(encoder={"name": enc, "hidden": 8, "proj": 6}, heads=HEADS,
                              optimizer=lambda p: opt(p, lr=lr, weight_decay=0.01))


def _folds(root, n=3):
    out = []
    for fold in range(n):
        dm = SequenceDataModule(dataset={"name": "manifest", "root": str(root)}, fold=fold, batch_size=4,
                                seed=fold, cache_dir=str(root / "cache"))
        dm.setup("fit")
        out.append(dm)
    return out


class _Recorder(Logger):
    """Every log_metrics call of a fit."""

    name, version = "recorder", 0

    def __init__(self):
        super().__init__()
        self.rows = []

    def log_hyperparams(self, *args, **kwargs):
        pass

    def log_metrics(self, metrics, step=None):
        self.rows.append((dict(metrics), step))


@pytest.mark.parametrize("enc,opt", [("lstm", torch.optim.Adam), ("gru", torch.optim.AdamW)])
def test_lockstep_equals_separate_fits(feature_dataset, enc, opt):
    """Three models with different items, shuffle seeds and epoch counts (so different step counts):
    lockstep weights and test probabilities equal three Lightning fits'. Broken once each: (1) ``schedule``
    ignoring the epoch (the same order every epoch): the test failed (weights differ); (2) a finished model
    kept in the stack until every model ends (empty batches) with the (then hand-written) Adam stepping every
    model at every lockstep step: both cases failed (Adam's momentum and step count moved the idle models); with the step
    mask alone (still kept in the stack) they passed, as they should. The per-epoch training means and the
    final Adam state equal the fits' too; broken once by not dividing the loss sum by the sequence count: it failed."""
    dms = _folds(feature_dataset)
    fits, jobs, logs, optims = [], [], [], []
    for i, dm in enumerate(dms):
        m = _module(enc, opt=opt)
        rec = _Recorder()
        tr = L.Trainer(max_epochs=2 + i, logger=rec, enable_checkpointing=False, enable_progress_bar=False,
                       enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0)
        tr.fit(m, datamodule=dm)
        fits.append(m)
        logs.append([metrics for metrics, _ in rec.rows if "train/loss" in metrics])
        names = {id(p): n for n, p in m.net.named_parameters()}
        optims.append({names[id(p)]: st for p, st in tr.optimizers[0].state.items()})
        j = _module(enc, opt=opt)
        j.build(dm.dims)
        jobs.append(lockstep.Job(j, dm.train_items, dm.seed, 2 + i, dm.batch_size))
    lockstep.train(jobs)
    for a, job, dm, log, optim in zip(fits, jobs, dms, logs, optims):
        sa, sb = a.net.state_dict(), job.module.net.state_dict()
        for k in sa:
            torch.testing.assert_close(sb[k], sa[k], rtol=1e-4, atol=1e-5, msg=k)
        # what the fit logged per epoch and its Adam state at the end (model.ckpt of a lockstep fold keeps them)
        assert [m["epoch"] for m in log] == list(range(job.epochs)) and len(job.history) == job.epochs
        for m, h in zip(log, job.history):
            assert h.keys() == {k for k in m if k.startswith("train/")}
            for k, v in h.items():
                assert v == pytest.approx(float(m[k]), abs=1e-5), k
        names = {id(p): n for n, p in job.module.net.named_parameters()}
        state = {names[id(p)]: st for p, st in job.optimizer.state.items()}
        assert state.keys() == optim.keys()
        for n, st in optim.items():
            for k, v in st.items():
                torch.testing.assert_close(state[n][k], v, rtol=1e-3, atol=1e-6, msg=f"{n} {k}")
        batch = next(iter(dm.test_dataloader()))
        with torch.no_grad():
            pa, pb = a.predict_batch(batch), job.module.predict_batch(batch)
        for x, y in zip(pa, pb):
            np.testing.assert_allclose(y.probs, x.probs, atol=1e-5)
            np.testing.assert_allclose(y.forces, x.forces, atol=1e-5)


@pytest.mark.parametrize("enc,size,dim", [("lstm", (8, 6), 12), ("gru", (8, 6), 12), ("lstm", (16, 16), 12),
                                          ("lstm", (64, 64), 300)])
def test_a_model_trains_the_same_whatever_it_is_trained_with(tmp_path, enc, size, dim, threads):
    """A model's weights after lockstep training are bit for bit the same alone, twice over, and beside models
    with other items, seeds, lengths and epoch counts, first or last in the stack. Broken once each: (1) the
    heads on a strided view of the stack's output (another matmul path whose sums depend on the stack's T):
    failed; (2) T not rounded for 64-byte-aligned sequences (hidden 8, proj 6): failed; (3) the recurrent
    weight gradient as one product over every padded frame (the earlier kernel): failed; (4) a model alone
    outside a parallel region of every thread (its BLAS calls then run multi-threaded) and the normalisation
    folded by one batched product over the models (hidden 64, 300-d, 2 threads): failed; (5) the models' shared
    optimiser keyed by class alone, not by its settings (a neighbour with another learning rate): failed."""
    dms = _folds(make_feature_dataset(tmp_path / "feats", dim=dim))
    hidden, proj = size

    def job(i, epochs, lr=0.01):
        torch.manual_seed(0)
        m = ManipulationModule(encoder={"name": enc, "hidden": hidden, "proj": proj}, heads=HEADS,
                               optimizer=lambda p: torch.optim.Adam(p, lr=lr))
        m.build(dms[i].dims)
        return lockstep.Job(m, dms[i].train_items, dms[i].seed, epochs, dms[i].batch_size)

    alone = job(0, 3)
    lockstep.train([alone])
    for group, k in (([job(0, 3), job(0, 3)], 0), ([job(1, 2), job(0, 3), job(2, 4)], 1), ([job(2, 1), job(0, 3)], 1),
                     ([job(1, 2, lr=0.05), job(0, 3)], 1)):
        lockstep.train(group)
        a, b = alone.module.net.state_dict(), group[k].module.net.state_dict()
        assert all(torch.equal(a[n], b[n]) for n in a), [n for n in a if not torch.equal(a[n], b[n])]


def test_unsupported_models_are_named():
    """What lockstep does not do is refused with a reason (the caller then trains round by round)."""
    m = ManipulationModule(encoder={"name": "tcn", "hidden": 8, "proj": 6})
    from manipred.features.datamodule import Dims

    m.build(Dims(5, ["a/x", "a/y"], 4, ["r", "m", "p", "t"]))
    assert "TCNEncoder" in lockstep.why_not(m)
    m = ManipulationModule(encoder={"name": "lstm", "hidden": 8, "proj": 6, "layers": 2})
    m.build(Dims(5, ["a/x", "a/y"], 4, ["r", "m", "p", "t"]))
    assert "several layers" in lockstep.why_not(m)
    # callbacks whose effect needs the training itself: a lockstep fold's fit could not leave what they would
    from lightning.pytorch.callbacks import LearningRateMonitor, ModelCheckpoint

    m = ManipulationModule(encoder={"name": "lstm", "hidden": 8, "proj": 6})
    m.build(Dims(5, ["a/x", "a/y"], 4, ["r", "m", "p", "t"]))
    trainer = lambda *cbs: L.Trainer(max_epochs=4, callbacks=list(cbs), logger=False, accelerator="cpu")  # noqa: E731
    assert lockstep.why_not(m, trainer(ModelCheckpoint(save_last=True))) is None
    assert "ModelCheckpoint" in lockstep.why_not(m, trainer(ModelCheckpoint(monitor="train/loss")))
    from lightning.pytorch.callbacks import EarlyStopping

    assert "EarlyStopping" in lockstep.why_not(m, trainer(EarlyStopping(monitor="train/loss")))
    assert lockstep.why_not(m, trainer(LearningRateMonitor())) is None


def _cfg(tmp_path, root, run, model=None, epochs=3):
    c = {"seed_everything": 3, "plots": False, "trainer": {"max_epochs": epochs, "default_root_dir": str(tmp_path / run),
                                           "accelerator": "cpu"},
         "data": {"dataset": {"name": "manifest", "root": str(root)}, "batch_size": 4,
                  "cache_dir": str(tmp_path / "cache")},
         "model": model or {"class_path": "manipred.models.module.ManipulationModule",
                            "init_args": {"encoder": {"name": "lstm", "hidden": 8, "proj": 6}, "heads": HEADS}}}
    p = tmp_path / f"{run}.yaml"
    p.write_text(yaml.safe_dump(c))
    return p


def _same(a, b):
    for fold in sorted(p.name for p in (a / "folds").iterdir()):
        ma, mb = (json.loads((d / "folds" / fold / "metrics.json").read_text()) for d in (a, b))
        for k in ("acc_video", "acc_frame", "hm", "earliness"):  # hm/earliness: the tuned decision rule's
            assert ma[k] == pytest.approx(mb[k], abs=1e-6), (fold, k)
        pa, pb = (load_predictions(d / "folds" / fold / "predictions.npz") for d in (a, b))
        for x, y in zip(pa, pb):
            assert x.seq_id == y.seq_id
            np.testing.assert_allclose(x.probs, y.probs, atol=1e-5)
        _same_fit(a / "folds" / fold, b / "folds" / fold)


def _same_fit(a, b):
    """What a fold's fit leaves besides its results: model.ckpt's counters and optimiser state, and the per-epoch
    training logs at the same epochs and steps."""
    ca, cb = (torch.load(d / "model.ckpt", map_location="cpu", weights_only=False) for d in (a, b))
    assert (ca["epoch"], ca["global_step"]) == (cb["epoch"], cb["global_step"])
    sa, sb = ca["optimizer_states"][0], cb["optimizer_states"][0]
    assert sa["param_groups"] == sb["param_groups"] and sa["state"].keys() == sb["state"].keys()
    for i, st in sa["state"].items():
        assert st.keys() == sb["state"][i].keys()
        for k, v in st.items():
            torch.testing.assert_close(v, sb["state"][i][k], atol=1e-6, rtol=1e-4)
    la, lb = (list(csv.DictReader(open(d / "lightning_logs" / "version_0" / "metrics.csv"))) for d in (a, b))
    train = [(r["epoch"], r["step"]) for r in la if r.get("train/loss")]
    assert train and train == [(r["epoch"], r["step"]) for r in lb if r.get("train/loss")]
    for ra, rb in zip((r for r in la if r.get("train/loss")), (r for r in lb if r.get("train/loss"))):
        for k in (k for k in ra if k.startswith("train/") and ra[k]):
            assert float(ra[k]) == pytest.approx(float(rb[k]), abs=1e-5), k


@pytest.mark.slow
def test_crossval_lockstep_equals_round_by_round_and_resumes(tmp_path, monkeypatch, capsys):
    """crossval (lockstep by default on the CPU): every fold's final and inner models trained at once;
    per-fold predictions and tuned rules equal --lockstep false's. Killed inside the lockstep training:
    nothing is kept and the rerun trains again; killed between folds: the rerun skips the done fold and
    trains the others only. Each fold leaves what its own Lightning fit leaves (``_same_fit``); its
    model.ckpt tests, and fitted one epoch further from it, it predicts what the Lightning fold does (broken
    once by writing no optimiser state into model.ckpt: failed)."""
    from manipred.training import pipeline
    from manipred.apps.cli import main

    cfg = _cfg(tmp_path, make_feature_dataset(tmp_path / "d", subjects=2), "cv")  # 2 folds: one done, one left
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "old"), "--lockstep", "false"]) == 0
    assert "one Lightning fit each" in capsys.readouterr().out

    real_train, real_finish = lockstep.train, pipeline.finish

    def killed(jobs, progress=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(lockstep, "train", killed)
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "new")]) == 130
    assert not list((tmp_path / "new").glob("folds/*/fold.done"))

    calls = []

    def dies_on_second_fold(f, kind):
        calls.append(f.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real_finish(f, kind)

    monkeypatch.setattr(lockstep, "train", real_train)
    monkeypatch.setattr(pipeline, "finish", dies_on_second_fold)
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "new")]) == 130
    assert len(list((tmp_path / "new").glob("folds/*/fold.done"))) == 1
    monkeypatch.setattr(pipeline, "finish", real_finish)
    trained = []
    monkeypatch.setattr(lockstep, "train", lambda jobs, progress=None: trained.append(len(jobs)) or real_train(jobs, progress))
    capsys.readouterr()
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "new")]) == 0
    out = capsys.readouterr().out
    assert "done before, skipped" in out and "in lockstep" in out
    assert trained == [4]  # the one fold left: its final model and 3 inner models
    _same(tmp_path / "old", tmp_path / "new")
    agg_old, agg_new = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in ("old", "new"))
    assert agg_old["acc_video"] == agg_new["acc_video"] and set(agg_old["folds"]) == set(agg_new["folds"])
    ckpt = next((tmp_path / "new" / "folds").glob("*/model.ckpt"))
    fold = f"--data.fold={ckpt.parent.name.replace('_', '=', 1)}"
    assert main(["test", "--config", str(cfg), "--ckpt_path", str(ckpt),
                 f"--trainer.default_root_dir={tmp_path / 'tested'}", fold]) == 0
    # fine-tuned one epoch further from its model.ckpt, a lockstep fold continues as a round-by-round one does
    for d in ("old", "new"):
        assert main(["fit", "--config", str(cfg), fold, "--ckpt_path", str(tmp_path / d / "folds" / ckpt.parent.name / "model.ckpt"),
                     "--trainer.max_epochs", "4", f"--trainer.default_root_dir={tmp_path / ('more_' + d)}"]) == 0
    pa, pb = (load_predictions(tmp_path / f"more_{d}" / "predictions.npz") for d in ("old", "new"))
    for x, y in zip(pa, pb):
        np.testing.assert_allclose(x.probs, y.probs, atol=1e-5)


@pytest.mark.slow
def test_baseline_falls_back_to_round_by_round(feature_dataset, tmp_path, capsys):
    """A baseline cannot train in lockstep: the run says so in one line and trains one Lightning fit each."""
    from manipred.apps.cli import main

    model = {"class_path": "manipred.models.baselines.module.BaselineModule",
             "init_args": {"baseline": {"name": "svm", "window": 4}}}
    cfg = _cfg(tmp_path, feature_dataset, "svm", model=model, epochs=1)
    assert main(["crossval", "--config", str(cfg), "--out", str(tmp_path / "svm"), "--lockstep", "true",
                 "--folds", "[s0]"]) == 0
    out = capsys.readouterr().out
    assert out.count("not in lockstep: BaselineModule declares no lockstep training") == 1
    assert (tmp_path / "svm" / "metrics.json").is_file()


@pytest.mark.slow
def test_fit_inner_models_in_lockstep(feature_dataset, tmp_path, capsys):
    """fit --lockstep true trains the k_inner inner tuning models at once: the out-of-fold predictions the rule
    is tuned on, the tuned rule and the test metrics equal --lockstep false's. Broken once by giving every
    inner job the outer training items (``items`` instead of the inner fold's): the out-of-fold predictions
    differed (the inner models had seen the sequences they predict)."""
    from manipred.apps.cli import main

    runs = {}
    for flag in ("false", "true"):
        cfg = _cfg(tmp_path, feature_dataset, f"fit_{flag}")
        assert main(["fit", "--config", str(cfg), "--lockstep", flag]) == 0
        runs[flag] = tmp_path / f"fit_{flag}"
    a, b = (load_predictions(runs[f] / "tuning_predictions.npz") for f in ("false", "true"))
    assert [p.seq_id for p in a] == [p.seq_id for p in b]
    for x, y in zip(a, b):
        np.testing.assert_allclose(y.probs, x.probs, atol=1e-5)
    ma, mb = (json.loads((runs[f] / "metrics.json").read_text()) for f in ("false", "true"))
    for k in ("acc_video", "acc_frame", "hm", "earliness"):
        assert ma[k] == pytest.approx(mb[k], abs=1e-6), k


def test_lockstep_vf_force_stage(feature_dataset):
    """V+F: a frozen force stage inside the network; lockstep trains on ``net.inputs`` (features + the stage's
    forces, computed once per sequence) and gives the Lightning fit's weights (the stage's untouched)."""
    import copy

    from manipred.models.network import ManipulationNet

    dm = _folds(feature_dataset, 1)[0]
    d = dm.dims
    torch.manual_seed(5)
    stage = ManipulationNet(d.input_dim, d.n_classes, d.n_forces, {"name": "lstm", "hidden": 8, "proj": 6},
                            {"force": "force"})

    def make():
        m = _module("lstm")
        m.dims = d
        torch.manual_seed(1)
        m.net = ManipulationNet(d.input_dim, d.n_classes, d.n_forces, {"name": "lstm", "hidden": 8, "proj": 6},
                                {"action": "action"}, force_stage=copy.deepcopy(stage))
        return m

    a, b = make(), make()
    L.Trainer(max_epochs=2, logger=False, enable_checkpointing=False, enable_progress_bar=False,
              enable_model_summary=False, limit_val_batches=0).fit(a, datamodule=dm)
    assert lockstep.why_not(b) is None
    lockstep.train([lockstep.Job(b, dm.train_items, dm.seed, 2, dm.batch_size)])
    sa, sb = a.net.state_dict(), b.net.state_dict()
    for k in sa:
        torch.testing.assert_close(sb[k], sa[k], rtol=1e-4, atol=1e-5, msg=k)


@pytest.fixture(params=[1, 2], ids=["1thread", "2threads"])
def threads(request):
    """torch's thread count for the test: with 2, 3 models do not split evenly, so the first layer's weight
    gradient runs each model in two parts (``units`` in lstm_kernel.cpp, weight columns)."""
    old = torch.get_num_threads()
    torch.set_num_threads(request.param)
    yield request.param
    torch.set_num_threads(old)


def _kernel_or_skip():
    import shutil

    from manipred.models.lstm_kernel import kernel, why

    if kernel() is None:
        no_blas = "no BLAS" in (why() or "")
        assert no_blas or (shutil.which("c++") is None and shutil.which("g++") is None), \
            f"a compiler is here: the kernel must build ({why()})"
        pytest.skip(f"no compiled kernel here: {why()}")


@pytest.mark.parametrize("cell", ["lstm", "gru"])
@pytest.mark.parametrize("scale", [1.0, 60.0])
def test_compiled_recurrence_equals_torch(cell, scale, threads):
    """The compiled recurrences (manipred/models/lstm_kernel.cpp) of 3 stacked models give, model by model,
    ``nn.LSTM``'s/``nn.GRU``'s outputs and the gradients of the gate inputs and recurrent weights (and the GRU's
    b_hh), also far beyond exp's range (scale 60), where both saturate and stay finite. Sequences shorter than
    the stack sum their weight gradients over their own frames. Broken once each: (1) the forget gate's
    gradient without the previous cell: failed; (2) no clamp in ``sig`` (-ffast-math): NaN at scale 60."""
    from manipred.models import recurrence

    _kernel_or_skip()
    torch.manual_seed(0)
    N, B, T, H = 3, 4, 7, 5
    G = (4 if cell == "lstm" else 3) * H
    gi = (scale * torch.randn(N, B, T, G)).requires_grad_(True)
    w = (0.3 * torch.randn(N, G, H)).requires_grad_(True)
    bh = torch.randn(N, G).requires_grad_(True)
    dout = torch.randn(N, B, T, H)
    h = recurrence.lstm(gi, w) if cell == "lstm" else recurrence.gru(gi, w, bh)
    h.backward(dout)
    assert torch.isfinite(h).all() and torch.isfinite(gi.grad).all()
    for n in range(N):
        rnn = (torch.nn.LSTM if cell == "lstm" else torch.nn.GRU)(1, H, batch_first=True)
        with torch.no_grad():
            rnn.weight_ih_l0.zero_()
            rnn.weight_hh_l0.copy_(w[n])
            rnn.bias_ih_l0.zero_()
            rnn.bias_hh_l0.copy_(bh[n] if cell == "gru" else torch.zeros(G))
        x = gi[n].detach().clone().requires_grad_(True)
        # nn.LSTM/GRU's gate inputs are x W_ih^T + b_ih: feed gi through b_ih per frame by a hook-free trick,
        # an identity input layer of width G
        rnn2 = (torch.nn.LSTM if cell == "lstm" else torch.nn.GRU)(G, H, batch_first=True)
        with torch.no_grad():
            rnn2.weight_ih_l0.copy_(torch.eye(G))
            rnn2.bias_ih_l0.zero_()
            rnn2.weight_hh_l0.copy_(rnn.weight_hh_l0)
            rnn2.bias_hh_l0.copy_(rnn.bias_hh_l0)
        ref = rnn2(x)[0]
        ref.backward(dout[n])
        torch.testing.assert_close(h[n].detach(), ref.detach(), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(gi.grad[n], x.grad, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(w.grad[n], rnn2.weight_hh_l0.grad, rtol=1e-4, atol=1e-4)
        if cell == "gru":
            torch.testing.assert_close(bh.grad[n], rnn2.bias_hh_l0.grad, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("cell", ["lstm", "gru"])
def test_a_model_alone_computes_as_in_a_stack(cell):
    """The compiled recurrences and first layer at the paper's sizes (hidden 64, batch 10, 2 threads): model 0
    alone and stacked with another give bit-identical outputs and gradients. Broken once: the kernel's
    per-model loop as a plain ``at::parallel_for`` (one model alone ran outside a parallel region, so its BLAS
    calls were multi-threaded and summed in another order): failed."""
    from manipred.models import recurrence

    _kernel_or_skip()
    old = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        torch.manual_seed(0)
        N, B, T, H, D = 2, 10, 48, 64, 300
        G = (4 if cell == "lstm" else 3) * H
        gi, w, bh = torch.randn(N, B, T, G), 0.1 * torch.randn(N, G, H), torch.randn(N, G)
        x, wx, bx = torch.randn(N * B * T + 1, D), 0.05 * torch.randn(N, G, D), torch.randn(N, G)
        lengths = torch.randint(T // 2, T + 1, (N, B))
        off = 1 + torch.arange(N * B).reshape(N, B) * T
        dout = torch.randn(N, B, T, H)
        runs = []
        for n in (1, 2):
            leaves = [t[:n].clone().requires_grad_(True) for t in (gi, w, bh, wx, bx)]
            g, ww, b, a, c = leaves
            h = recurrence.lstm(g, ww, lengths[:n]) if cell == "lstm" else recurrence.gru(g, ww, b, lengths[:n])
            z = recurrence.rows_linear(a, c, x, off[:n], lengths[:n], T)
            ((h * dout[:n]).sum() + z.square().sum()).backward()
            runs.append([h[0], z[0], *(t.grad[0] for t in leaves if t.grad is not None)])
        for alone, stacked in zip(*runs):
            assert torch.equal(alone, stacked)
    finally:
        torch.set_num_threads(old)


def test_gru_encoder_trains_through_the_kernel_as_nn_gru(monkeypatch):
    """``GRUEncoder`` in training (CPU, fp32) runs the compiled recurrence with one model; its output and the
    gradients of every weight equal ``nn.GRU``'s (the module it holds, which eval mode and streaming use).
    Broken once: the kernel path fed without ``b_ih`` (``F.linear(z, weight_ih_l0)``): failed on the output."""
    from manipred.models import recurrence
    from manipred.models.encoders import GRUEncoder
    _kernel_or_skip()
    torch.manual_seed(0)
    enc = GRUEncoder(6, hidden=5, proj=4)
    with torch.no_grad():
        for p in enc.parameters():
            p.normal_(0, 0.5)  # biases far from nn.GRU's small init, so a missing one shows
    x = torch.randn(3, 9, 6)
    dout = torch.randn(3, 9, 5)
    calls = []
    real = recurrence.gru
    monkeypatch.setattr(recurrence, "gru", lambda *a: calls.append(1) or real(*a))
    out = []
    for kernel_path in (True, False):
        enc.zero_grad()
        h = enc(x) if kernel_path else enc.rnn(enc.proj(x))[0]
        h.backward(dout)
        out.append((h.detach(), *(p.grad.clone() for p in enc.parameters())))
    assert calls == [1], "training on the CPU in fp32 must run the kernel"
    for a, b in zip(*out):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    enc.eval()
    with torch.no_grad():
        torch.testing.assert_close(enc(x), out[0][0], rtol=1e-5, atol=1e-6)
    assert calls == [1], "eval mode runs nn.GRU"


def test_kernel_builds_from_a_source_path_every_checkout_shares(monkeypatch, tmp_path):
    """The kernel compiles a copy of its source inside its content-named build folder, so two checkouts (two
    worktrees, an install beside a clone) hand ninja the same path and reuse one build. Broken once: compiled
    from the checkout's own path, the two checkouts below gave two paths (ninja rebuilt, ~45 s, whenever the
    other checkout had built last; a 1-epoch benchmark had read that as a 60 s stall in training)."""
    from torch.utils import cpp_extension

    from manipred.models import lstm_kernel

    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "ext"))
    seen = []

    class Built:
        @staticmethod
        def has_blas():
            return True

    def load(name, sources, **kw):
        seen.append(sources)
        return Built()

    monkeypatch.setattr(cpp_extension, "load", load)
    text = lstm_kernel.SOURCE.read_text()
    for checkout in ("a", "b"):
        src = tmp_path / checkout / "lstm_kernel.cpp"
        src.parent.mkdir()
        src.write_text(text)
        monkeypatch.setattr(lstm_kernel, "SOURCE", src)
        monkeypatch.setattr(lstm_kernel, "_state", {})
        assert lstm_kernel.kernel() is not None
    assert len(seen) == 2 and seen[0] == seen[1], seen
    (built,) = seen[0]
    assert Path(built).parent == Path(cpp_extension._get_build_directory(lstm_kernel._name(), verbose=False))
    assert Path(built).read_text() == text


def test_lockstep_progress_lines(capsys):
    """crossval's lockstep training reports a line per tenth of its model-steps (none in its first 5 s), with
    the final models' mean training loss at the last epoch they have all finished."""
    import time

    from manipred.training.pipeline import Progress

    a, b = (lockstep.Job(None, [], 0, 4, 1) for _ in range(2))
    a.history = [{"train/loss": 1.0}, {"train/loss": 0.5}]
    b.history = [{"train/loss": 3.0}]
    Progress([a, b], time.perf_counter())(50, 100)
    assert capsys.readouterr().out == ""  # under 5 s
    p = Progress([a, b], time.perf_counter() - 60)
    for done in range(0, 101):
        p(done, 100)
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split("%")[0] for ln in lines] == ["lockstep: " + str(k) for k in range(10, 100, 10)]
    assert lines[0].endswith("final models' mean train/loss 2.0000 at epoch 1/4")  # (1.0 + 3.0) / 2
    b.history = []
    Progress([a, b], time.perf_counter() - 60)(20, 100)
    assert "train/loss" not in capsys.readouterr().out
