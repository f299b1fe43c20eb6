"""Input normalisation per channel from the training split: fitted at the start of every fit (Lightning and
lockstep alike), applied offline, streaming and in checkpoints; ``normalize: false`` feeds raw features."""
import lightning as L
import numpy as np
import pytest
import torch

from manipred.features.datamodule import SequenceDataModule
from manipred.core.errors import ConfigError
from manipred.training import lockstep
from manipred.models.module import ManipulationModule
from manipred.models.network import ManipulationNet


def _dm(root, fold=0):
    dm = SequenceDataModule(dataset={"name": "manifest", "root": str(root)}, fold=fold, batch_size=4, seed=fold,
                            cache_dir=str(root / "cache"))
    dm.setup("fit")
    return dm


def _module(**kw):
    torch.manual_seed(0)
    return ManipulationModule(encoder={"name": "gru", "hidden": 8, "proj": 6}, **kw)


def _fit(module, dm, epochs=1):
    L.Trainer(max_epochs=epochs, logger=False, enable_checkpointing=False, enable_progress_bar=False,
              enable_model_summary=False, num_sanity_val_steps=0, limit_val_batches=0).fit(module, datamodule=dm)
    return module


def _train_frames(items):
    return np.concatenate([np.asarray(it["features"], np.float64) for it in items])


def test_lightning_and_lockstep_fit_see_the_same_normalised_inputs(feature_dataset):
    """Broken once by leaving out lockstep's fit_data call: lockstep fed the raw features (the inputs differed)."""
    dm = _dm(feature_dataset)
    lit = _fit(_module(), dm)
    other = _module()
    other.build(dm.dims)
    job = lockstep.Job(other, dm.train_items, dm.seed, 1, dm.batch_size)
    lockstep.train([job])
    frames = _train_frames(dm.train_items)
    torch.testing.assert_close(lit.net.norm.mean, torch.from_numpy(frames.mean(0)).float(), atol=1e-5, rtol=0)
    torch.testing.assert_close(lit.net.norm.std, torch.from_numpy(frames.std(0)).float(), atol=1e-5, rtol=1e-5)
    net = job.module.net

    scale, shift = lockstep._affine(net, dm.dims.input_dim)

    def inputs(_, it):  # what lockstep's first layer sees: the shared raw rows through the model's own affine
        return lockstep._inputs(net, it["features"]) * scale.numpy() + shift.numpy()
    for it in dm.train_items[:3] + dm.test_items[:2]:
        x = torch.from_numpy(np.asarray(it["features"], np.float32))
        with torch.no_grad():
            want = lit.net.inputs(x[None])[0].numpy()
        np.testing.assert_allclose(inputs(0, it), want, rtol=0, atol=1e-6)
    z = np.concatenate([inputs(0, it) for it in dm.train_items])
    assert np.abs(z.mean(0)).max() < 1e-4 and np.abs(z.std(0) - 1).max() < 1e-3


def test_each_fit_normalises_with_its_own_training_split(feature_dataset):
    a, b = _fit(_module(), _dm(feature_dataset, 0)), _fit(_module(), _dm(feature_dataset, 1))
    assert not torch.allclose(a.net.norm.mean, b.net.norm.mean)


def test_normalisation_is_in_forward_step_and_the_checkpoint(feature_dataset, tmp_path):
    dm = _dm(feature_dataset)
    m = _fit(_module(), dm)
    trainer = L.Trainer(max_epochs=1, logger=False, enable_progress_bar=False)
    trainer.strategy.connect(m)
    trainer.save_checkpoint(tmp_path / "m.ckpt")
    back = ManipulationModule.load_from_checkpoint(tmp_path / "m.ckpt")
    torch.testing.assert_close(back.net.norm.std, m.net.norm.std, rtol=0, atol=0)
    x = torch.from_numpy(np.asarray(dm.test_items[0]["features"], np.float32))[None]
    net = back.net.eval()
    with torch.no_grad():
        off = net(x)["action"][0]
        state, steps = net.initial_state(1), []
        for t in range(x.shape[1]):
            out, state = net.step(x[:, t], state)
            steps.append(out["action"][0])
    torch.testing.assert_close(torch.stack(steps), off, atol=1e-5, rtol=0)
    raw = ManipulationNet(x.shape[2], dm.dims.n_classes, dm.dims.n_forces, back.encoder_spec, back.heads_spec,
                          normalize=False)
    raw.load_state_dict({k: v for k, v in net.state_dict().items() if not k.startswith("norm.")})
    with torch.no_grad():
        assert not torch.allclose(raw(x)["action"], net(x)["action"], atol=1e-3)


def test_normalize_false_feeds_raw_features(feature_dataset):
    m = _fit(_module(normalize=False), _dm(feature_dataset))
    assert m.net.norm is None
    x = torch.randn(1, 5, m.dims.input_dim)
    assert torch.equal(m.net.inputs(x), x)
    with pytest.raises(ConfigError, match="model.init_args.normalize"):
        ManipulationModule(normalize="yes")


def test_a_checkpoint_without_normalisation_loads_as_identity():
    net = ManipulationNet(6, 3, 4, "gru", {"action": "action"}, normalize=False)
    new = ManipulationNet(6, 3, 4, "gru", {"action": "action"})
    new.load_state_dict(net.state_dict())  # strict: the missing statistics are the identity
    x = torch.randn(2, 7, 6)
    assert torch.equal(new.inputs(x), x)


def test_a_feature_files_statistics_are_summed_once_and_never_served_stale(tmp_path):
    """The statistics from memory-mapped feature files (kept per file, as the models of a plan share them) equal
    those of in-memory copies bit for bit, and a file rewritten since is summed anew. Broken once by keying the
    kept sums on the file name alone: the rewritten file's stale sums were used (failed)."""
    from manipred.models.network import FeatureNorm

    rng = np.random.default_rng(0)
    paths = [tmp_path / f"s{i}.npy" for i in range(3)]
    for p in paths:
        np.save(p, rng.normal(size=(int(rng.integers(5, 30)), 7)).astype(np.float32))

    def fitted(seqs):
        norm = FeatureNorm(7)
        norm.fit(seqs)
        return norm.mean.clone(), norm.std.clone()

    maps = [np.load(p, mmap_mode="r") for p in paths]
    copies = [torch.from_numpy(np.array(m)) for m in maps]
    assert all(torch.equal(a, b) for a, b in zip(fitted(maps), fitted(copies)))
    assert all(torch.equal(a, b) for a, b in zip(fitted(maps), fitted(copies)))  # the kept sums: the same
    for part in (slice(0, 4), slice(1, 5)):  # slices of one file are not that file (numpy keeps their offset)
        assert all(torch.equal(a, b) for a, b in zip(fitted([maps[0][part]]), fitted([copies[0][part]])))
    np.save(paths[0], rng.normal(loc=3.0, size=(40, 7)).astype(np.float32))
    maps = [np.load(p, mmap_mode="r") for p in paths]
    copies = [torch.from_numpy(np.array(m)) for m in maps]
    assert all(torch.equal(a, b) for a, b in zip(fitted(maps), fitted(copies)))
