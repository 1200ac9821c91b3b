"""`s4g-drake train` on a tiny dataset: checkpoints, resume, reproducibility, metadata."""

import copy
import json
import shutil

import pytest
import torch
from torch.utils.data import DataLoader

from s4g_drake.dataset.store import DatasetError
from s4g_drake.network.config import load_network_config
from s4g_drake.network.model import S4GNet
from s4g_drake.network.train import TrainOptions, epoch_batches, resolve_device, state_path, train, train_step
from s4g_drake.network.training_data import ViewSamples, WithNeighbourhoods, split_scenes

def _weights(path):
    return torch.load(path, weights_only=False)["model"]


def test_training_checkpoints_each_epoch_and_resumes(small_dataset, tiny_config, tmp_path):
    """The resumed run (loader workers searching the neighbourhoods) equals a straight one (searching them in the step)."""
    out = tmp_path / "a" / "model.pt"
    train(TrainOptions(small_dataset, out, tiny_config, epochs=1, batch_size=2))
    first = torch.load(out, weights_only=False)
    assert first["epoch"] == 1 and state_path(out).is_file()
    assert first["thresholds"] == json.loads((small_dataset / "card.json").read_text())["thresholds"]
    assert first["network_config"]["num_points"] == 512 and len(first["card_hash"]) == 16
    metrics = train(TrainOptions(small_dataset, out, tiny_config, epochs=2, batch_size=2, resume=True))
    assert torch.load(out, weights_only=False)["epoch"] == 2
    assert 0.0 <= metrics["val/score_accuracy"] <= 1.0
    straight = tmp_path / "b" / "model.pt"
    train(TrainOptions(small_dataset, straight, tiny_config, epochs=2, batch_size=2, workers=0))
    for name, value in _weights(straight).items():
        torch.testing.assert_close(value, _weights(out)[name], rtol=0, atol=0, msg=name)


def test_a_run_stopped_mid_epoch_resumes_from_its_last_saved_batch(small_dataset, tiny_config, tmp_path, monkeypatch):
    """Stopped after 3 of an epoch's 4 batches, the state saved every 2: the resumed run redoes only the third and ends
    with the weights and losses of a run never stopped."""
    straight = tmp_path / "straight" / "model.pt"
    expected = train(TrainOptions(small_dataset, straight, tiny_config, epochs=2, batch_size=1, workers=0, save_every=2))
    stopped, steps = tmp_path / "stopped" / "model.pt", []

    def stop_after_three(*args, **kwargs):
        if len(steps) == 3:
            raise KeyboardInterrupt
        steps.append(1)
        return train_step(*args, **kwargs)

    monkeypatch.setattr("s4g_drake.network.train.train_step", stop_after_three)
    with pytest.raises(KeyboardInterrupt):
        train(TrainOptions(small_dataset, stopped, tiny_config, epochs=2, batch_size=1, workers=0, save_every=2))
    state = torch.load(state_path(stopped), weights_only=False)
    assert (state["epoch"], state["batches"]) == (0, 2) and not stopped.exists()
    monkeypatch.setattr("s4g_drake.network.train.train_step", train_step)
    resumed = train(TrainOptions(small_dataset, stopped, tiny_config, epochs=2, batch_size=1, workers=0, save_every=2,
                                 resume=True))
    for name, value in _weights(straight).items():
        torch.testing.assert_close(value, _weights(stopped)[name], rtol=0, atol=0, msg=name)
    assert resumed == pytest.approx(expected)


def test_epoch_batches_are_a_seeded_permutation_without_a_short_tail():
    batches = epoch_batches(11, 4, seed=7)
    assert [len(b) for b in batches] == [4, 4] and len(set(sum(batches, []))) == 8
    assert batches == epoch_batches(11, 4, seed=7) and batches != epoch_batches(11, 4, seed=8)
    only = epoch_batches(3, 4, seed=0)
    assert len(only) == 1 and sorted(only[0]) == [0, 1, 2]


def test_resume_refuses_a_state_of_another_dataset_card_or_network_config(small_dataset, tiny_config, tmp_path):
    out = tmp_path / "run" / "model.pt"
    train(TrainOptions(small_dataset, out, tiny_config, epochs=1, batch_size=2, workers=0))
    other = tmp_path / "other.yaml"
    other.write_text(open(tiny_config).read() + "score_dropout: 0.25\n")
    with pytest.raises(DatasetError, match=r"was not trained on this network config; resume with the --data and --config"):
        train(TrainOptions(small_dataset, out, str(other), epochs=2, batch_size=2, resume=True, workers=0))
    moved = shutil.copytree(small_dataset, tmp_path / "data")
    card = json.loads((moved / "card.json").read_text())
    (moved / "card.json").write_text(json.dumps({**card, "scenes": card["scenes"] + 1}))
    with pytest.raises(DatasetError, match=r"was not trained on this dataset card; resume"):
        train(TrainOptions(moved, out, tiny_config, epochs=2, batch_size=2, resume=True, workers=0))
    assert torch.load(state_path(out), weights_only=False)["epoch"] == 1


def test_neighbourhoods_from_loader_workers_give_the_plain_steps_loss_and_gradients(small_dataset, tiny_config):
    """Bit for bit: the workers search the same neighbourhoods on the same centred clouds as the step would."""
    config = load_network_config(tiny_config)
    samples = ViewSamples(small_dataset, split_scenes(small_dataset)[0], config.num_points, augment=True)
    plain = next(iter(DataLoader(samples, 3)))
    fast = next(iter(DataLoader(WithNeighbourhoods(samples, config), 3, num_workers=1)))
    torch.manual_seed(0)
    models = [S4GNet(config).train()]
    models.append(copy.deepcopy(models[0]))
    results = []
    for model, batch in zip(models, (plain, fast)):
        torch.manual_seed(1)  # the same dropout masks
        terms = train_step(model, torch.optim.Adam(model.parameters()), batch)
        results.append((terms.as_floats(), [p.grad for p in model.parameters()], list(model.state_dict().values())))
    (plain_loss, plain_grads, plain_after), (fast_loss, fast_grads, fast_after) = results
    assert fast_loss == plain_loss
    for a, b in zip(plain_grads + plain_after, fast_grads + fast_after):
        torch.testing.assert_close(b, a, rtol=0, atol=0)


def test_samples_hold_one_eighth_positives_and_jitter_moves_labels_rigidly(small_dataset):
    train_scenes, val_scenes = split_scenes(small_dataset)
    assert set(train_scenes).isdisjoint(val_scenes) and val_scenes == [0]
    plain = ViewSamples(small_dataset, train_scenes, 800, augment=False)[0]
    jittered = ViewSamples(small_dataset, train_scenes, 800, augment=True)[0]
    assert (plain["score_class"] > 0).sum() == 100
    viable = jittered["score_class"] > 0
    # Epoch 0 draws the same points with or without jitter; a rigid jitter keeps each distance to its grasp.
    d_plain = (plain["points"] - plain["translation"])[plain["score_class"] > 0].norm(dim=-1).sort().values
    d_jitter = (jittered["points"] - jittered["translation"])[viable].norm(dim=-1).sort().values
    torch.testing.assert_close(d_jitter, d_plain, atol=1e-5, rtol=0)
    assert not torch.allclose(jittered["points"], plain["points"])
    det = torch.linalg.det(jittered["rotation"][viable])
    torch.testing.assert_close(det, torch.ones_like(det), atol=1e-4, rtol=0)


def test_init_starts_from_a_checkpoint_and_refuses_another_shape(small_dataset, tiny_config, tmp_path):
    first = tmp_path / "a" / "model.pt"
    train(TrainOptions(small_dataset, first, tiny_config, epochs=1, batch_size=2))
    tuned = tmp_path / "b" / "model.pt"
    train(TrainOptions(small_dataset, tuned, tiny_config, epochs=1, batch_size=2, lr=1e-12, init=first, halve_every=1))
    start, after = _weights(first), torch.load(tuned, weights_only=False)
    assert after["init"] == str(first)
    parameters = [n for n in start if not n.endswith(("running_mean", "running_var", "num_batches_tracked"))]
    for name in parameters:
        torch.testing.assert_close(after["model"][name], start[name], atol=1e-6, rtol=0, msg=name)
    anchored = tmp_path / "anchored.yaml"
    anchored.write_text(open(tiny_config).read() + "translation_anchor: 0.5\nscore_dropout: 0.25\n")
    train(TrainOptions(small_dataset, tmp_path / "e.pt", str(anchored), epochs=1, batch_size=2, init=first))
    other = tmp_path / "other.yaml"
    other.write_text(open(tiny_config).read().replace("head_mlp: [32, 16]", "head_mlp: [32, 8]"))
    with pytest.raises(DatasetError, match="another shape"):
        train(TrainOptions(small_dataset, tmp_path / "c.pt", str(other), epochs=1, init=first))
    with pytest.raises(DatasetError, match="does not exist"):
        train(TrainOptions(small_dataset, tmp_path / "d.pt", tiny_config, epochs=1, init=tmp_path / "none.pt"))


def test_the_device_is_the_gpu_when_torch_sees_one_and_a_missing_gpu_is_refused(small_dataset, tiny_config, tmp_path, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") and resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(DatasetError, match="torch sees no CUDA GPU"):
        train(TrainOptions(small_dataset, tmp_path / "g.pt", tiny_config, epochs=1, device="cuda"))
    assert not (tmp_path / "g.pt").exists()
    with pytest.raises(DatasetError, match="--device must be one of auto, cpu, cuda"):
        resolve_device("tpu")
    with pytest.raises(DatasetError, match="--workers must be >= 0"):
        train(TrainOptions(small_dataset, tmp_path / "w.pt", tiny_config, epochs=1, workers=-1))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda") and resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")

