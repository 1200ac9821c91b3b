"""The training report on a fake 3-epoch run: curves from TensorBoard, README contents, card checks, errors."""

import dataclasses
import hashlib
import json

import pytest
import torch
from torch.utils.tensorboard import SummaryWriter

from s4g_drake.network.config import load_network_config
from s4g_drake.network.model import S4GNet
from s4g_drake.network.training_data import card_hash
from s4g_drake.reports.training_report import MISMATCH_WARNING, ReportError, read_curves, write_training_report

EPOCHS = 3
# The last epoch's metrics: values that print exactly with 4 significant digits.
FINAL = {"loss/total": 1.25, "loss/rotation": 0.375, "loss/translation": 0.0625, "loss/score": 0.8125,
         "val/score_accuracy": 0.6875, "val/top_class_precision": 0.5, "val/rotation_error_deg": 23.5,
         "val/translation_error_mm": 7.25}
CARD = {"scenes": 30, "views_per_scene": 4, "viewed_points": 1200, "class_histogram": [1000, 150, 50],
        "thresholds": [4.5], "densities": {"dense": 20, "simple": 10}, "grasps_per_scene": 300.0,
        "parameters": {"seed": 5, "views": 4, "noise_sigma": 0.003, "objects": "default", "thresholds": [4.5]},
        "label_coverage": {"objects": 200, "with_labels": 150, "fraction": 0.75}}
COMMANDS = ["s4g-drake generate --out data --scenes 30 --seed 5", "s4g-drake train --data data --out ckpt/model.pt --epochs 3"]


def _metrics(epoch: int) -> dict[str, float]:
    """Losses falling and accuracies rising to FINAL at the last epoch."""
    return {k: v * (1 + EPOCHS - epoch) if k.startswith("loss/") else v * epoch / EPOCHS for k, v in FINAL.items()}


@pytest.fixture
def run(tmp_path, tiny_config):
    """A fake `s4g-drake train` output: checkpoint, TensorBoard run folder and dataset card."""
    config = load_network_config(tiny_config)
    data = tmp_path / "data"
    data.mkdir()
    (data / "card.json").write_text(json.dumps(CARD))
    runs = tmp_path / "ckpt" / "runs" / "model"
    writer = SummaryWriter(str(runs))
    for epoch in range(1, EPOCHS + 1):
        for name, value in _metrics(epoch).items():
            writer.add_scalar(name, value, epoch)
    writer.close()
    model = S4GNet(config)
    checkpoint = tmp_path / "ckpt" / "model.pt"
    torch.save({"model": model.state_dict(), "epoch": EPOCHS, "metrics": _metrics(EPOCHS),
                "network_config": dataclasses.asdict(config), "thresholds": CARD["thresholds"], "data_seed": 5,
                "card_hash": card_hash(data), "code_version": "0.1.0+test"}, checkpoint)
    return {"checkpoint": checkpoint, "runs": runs, "data": data, "out": tmp_path / "report",
            "parameters": sum(p.numel() for p in model.parameters())}


def test_read_curves_gives_one_point_per_epoch_in_order(run):
    curves = read_curves(run["runs"])
    assert set(curves) == set(FINAL)
    for tag, points in curves.items():
        assert [step for step, _ in points] == [1, 2, 3]
        assert [value for _, value in points] == pytest.approx([_metrics(e)[tag] for e in (1, 2, 3)])


def test_read_curves_keeps_the_latest_value_of_a_relogged_epoch(run):
    writer = SummaryWriter(str(run["runs"]))  # a resumed run re-logs epoch 3 into a second event file
    writer.add_scalar("loss/total", 0.5, 3)
    writer.close()
    points = read_curves(run["runs"])["loss/total"]
    assert [s for s, _ in points] == [1, 2, 3] and points[-1][1] == pytest.approx(0.5)


def test_report_lists_file_metrics_network_card_and_commands(run):
    readme = write_training_report(run["checkpoint"], run["runs"], run["data"], run["out"], COMMANDS)
    text = readme.read_text()
    assert readme == run["out"] / "README.md"
    assert hashlib.sha256(run["checkpoint"].read_bytes()).hexdigest() in text
    assert "epochs trained: 3" in text and "model.pt" in text
    assert "label coverage: 150 of 200 objects own a viable grasp (75.0 %)" in text
    for name, value in FINAL.items():
        assert f"| `{name}` | {value:g} |" in text
    assert f"parameters: {run['parameters']:,}" in text
    assert "```bash\n" + "\n".join(COMMANDS) + "\n```" in text
    assert "![training curves](curves.png)" in text
    assert "scenes: 30" in text and "seed: 5" in text and "1: 150 (12.5%)" in text
    assert "it matches the checkpoint" in text and MISMATCH_WARNING not in text
    assert card_hash(run["out"]) == torch.load(run["checkpoint"], weights_only=False)["card_hash"]  # the card travels with the report
    png = (run["out"] / "curves.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000
    assert not [p for p in run["out"].iterdir() if p.name.startswith(".")]


def test_a_changed_card_is_a_warning_line_not_an_error(run):
    (run["data"] / "card.json").write_text(json.dumps({**CARD, "scenes": 31}))
    text = write_training_report(run["checkpoint"], run["runs"], run["data"], run["out"], COMMANDS).read_text()
    warnings = [line for line in text.splitlines() if MISMATCH_WARNING in line]
    assert len(warnings) == 1 and card_hash(run["data"]) in warnings[0]


def test_without_a_data_folder_the_report_names_the_checkpoint_card_hash(run):
    payload = torch.load(run["checkpoint"], weights_only=False)
    text = write_training_report(run["checkpoint"], run["runs"], None, run["out"], []).read_text()
    assert f"card hash (checkpoint): `{payload['card_hash']}`" in text and "(none recorded)" in text


def test_bad_inputs_raise_report_error(run, tmp_path):
    with pytest.raises(ReportError, match="does not exist"):
        write_training_report(tmp_path / "missing.pt", run["runs"], None, run["out"], [])
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": {}}, foreign)
    with pytest.raises(ReportError, match="lacks epoch, metrics"):
        write_training_report(foreign, run["runs"], None, run["out"], [])
    with pytest.raises(ReportError, match="no TensorBoard event files.*pass one"):
        write_training_report(run["checkpoint"], run["runs"].parent, None, run["out"], [])
    assert issubclass(ReportError, ValueError) and not run["out"].exists()


def test_a_fine_tuned_checkpoint_names_its_start_and_its_target_sets(run):
    payload = torch.load(run["checkpoint"], weights_only=False)
    torch.save({**payload, "init": "models/base.pt", "targets": 8}, run["checkpoint"])
    text = write_training_report(run["checkpoint"], run["runs"], run["data"], run["out"], COMMANDS).read_text()
    assert "epochs trained: 3, starting from the weights of `models/base.pt`" in text
    assert "target sets of up to 8 grasps" in text
