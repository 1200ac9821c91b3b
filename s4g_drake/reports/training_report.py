"""The training report that ships beside a trained checkpoint: `README.md`, `curves.png` and `card.json`.

`write_training_report` reads a checkpoint written by `s4g-drake train`, the
TensorBoard scalars of its run (`<out dir>/runs/<out stem>`) and, optionally,
the dataset folder it was trained on, and writes a Markdown report (file,
sha256, epochs, network, final metrics, dataset card, the commands that made
it) and a figure of the training curves, and copies the dataset's card (so the card hash stored in the
checkpoint can be checked without the dataset). Each file is written atomically.
A dataset whose card hash differs from the checkpoint's is reported with a
warning line, not refused: the report documents the checkpoint as it is.
matplotlib and tensorboard are imported where used, so importing this module
(as the CLI does) adds neither to every subcommand's start-up.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pickle
from pathlib import Path

import torch

from s4g_drake.dataset.generate import CARD_NAME
from s4g_drake.dataset.store import DatasetError
from s4g_drake.network.config import LossConfig, NetworkConfig, validate_network_config
from s4g_drake.network.model import S4GNet
from s4g_drake.network.training_data import card_hash
from s4g_drake.outputs import write_atomic
from s4g_drake.world.config import ConfigError

REQUIRED_KEYS = ("model", "epoch", "metrics", "network_config", "thresholds", "card_hash")
LOSS_TAGS = ("loss/total", "loss/rotation", "loss/translation", "loss/score")
SCORE_TAGS = ("val/score_accuracy", "val/top_class_precision")
ROTATION_TAG, TRANSLATION_TAG = "val/rotation_error_deg", "val/translation_error_mm"
NEAREST_TAGS = ("val/nearest_rotation_error_deg", "val/nearest_translation_error_mm")  # target-set runs only
CURVES_NAME, README_NAME = "curves.png", "README.md"
MISMATCH_WARNING = "**Warning: card hash mismatch.**"

Curves = dict[str, list[tuple[int, float]]]


class ReportError(ValueError):
    """A training report cannot be made from these inputs (missing or foreign files)."""


def read_curves(runs_dir: Path) -> Curves:
    """Every scalar tag of a TensorBoard run folder as (epoch, value) pairs in epoch order.

    A step logged twice (a run resumed after a crash, or rerun into the same folder)
    keeps its latest value.
    """
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ReportError(f"runs folder {runs_dir} does not exist")
    if not any(runs_dir.glob("events.out.tfevents.*")):
        runs = sorted(p.name for p in runs_dir.iterdir() if p.is_dir() and any(p.glob("events.out.tfevents.*")))
        hint = f" (its sub-folders {runs} hold runs: pass one)" if runs else ""
        raise ReportError(f"no TensorBoard event files in {runs_dir}{hint}")
    accumulator = EventAccumulator(str(runs_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    curves = {tag: _latest_per_step(accumulator.Scalars(tag)) for tag in accumulator.Tags()["scalars"]}
    if not curves:
        raise ReportError(f"the event files in {runs_dir} hold no scalars")
    return curves


def _latest_per_step(events) -> list[tuple[int, float]]:
    latest = {e.step: e.value for e in sorted(events, key=lambda e: (e.step, e.wall_time))}
    return sorted(latest.items())


def write_training_report(checkpoint: Path, runs_dir: Path, data_dir: Path | None, out_dir: Path,
                          commands: list[str]) -> Path:
    """Write `curves.png` and `README.md` into `out_dir`; returns the README's path."""
    checkpoint, out_dir = Path(checkpoint), Path(out_dir)
    payload = load_checkpoint(checkpoint)
    config, n_parameters = _network(payload, checkpoint)
    curves = read_curves(runs_dir)
    card = _read_card(data_dir) if data_dir is not None else None
    if out_dir.exists() and not out_dir.is_dir():
        raise ReportError(f"report folder {out_dir} exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    title = f"{checkpoint.name}: {payload['epoch']} epochs"
    write_atomic(out_dir / CURVES_NAME, lambda tmp: plot_curves(curves, title, tmp))
    text = render_readme(checkpoint, payload, config, n_parameters, curves, data_dir, card, commands)
    write_atomic(out_dir / README_NAME, lambda tmp: tmp.write_text(text))
    if card is not None:
        write_atomic(out_dir / CARD_NAME, lambda tmp: tmp.write_text((Path(data_dir) / CARD_NAME).read_text()))
    return out_dir / README_NAME


def load_checkpoint(path: Path) -> dict:
    """The checkpoint dict, checked for the keys `s4g-drake train` writes."""
    if not path.is_file():
        raise ReportError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except (OSError, RuntimeError, EOFError, pickle.UnpicklingError) as error:
        raise ReportError(f"{path} is not a torch checkpoint ({error})") from None
    missing = [k for k in REQUIRED_KEYS if not isinstance(payload, dict) or k not in payload]
    if missing:
        raise ReportError(f"{path} is not an `s4g-drake train` checkpoint: it lacks {', '.join(missing)}")
    return payload


def _network(payload: dict, path: Path) -> tuple[NetworkConfig, int]:
    """The stored network config, and the parameter count of the S4GNet it builds (weights checked to load)."""
    try:
        stored = payload["network_config"]
        config = NetworkConfig(**{**stored, "loss": LossConfig(**stored["loss"])})
        validate_network_config(config, source=str(path))
        model = S4GNet(config)
        model.load_state_dict(payload["model"])
    except (KeyError, TypeError, AttributeError, RuntimeError, ConfigError) as error:
        raise ReportError(f"{path}: the stored network config or weights do not build an S4GNet ({error})") from None
    return config, sum(p.numel() for p in model.parameters())


def _read_card(data_dir: Path) -> dict:
    path = Path(data_dir) / CARD_NAME
    if not path.is_file():
        raise ReportError(f"{data_dir} has no {CARD_NAME}: pass the folder made by `s4g-drake generate`")
    try:
        card = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ReportError(f"{path} is not valid JSON ({error})") from None
    if not isinstance(card, dict):
        raise ReportError(f"{path} is not a dataset card (expected a JSON object)")
    return card


def plot_curves(curves: Curves, title: str, path: Path) -> None:
    """Three panels over epochs: training losses, validation accuracy/precision, rotation/translation errors."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    figure = Figure(figsize=(15, 4.5), layout="constrained")
    FigureCanvasAgg(figure)
    losses, scores, errors = figure.subplots(1, 3)
    _lines(losses, curves, LOSS_TAGS, "training loss (per-epoch mean)")
    if all(v > 0 for tag in LOSS_TAGS for _, v in curves.get(tag, [])):
        losses.set_yscale("log")
    _lines(scores, curves, SCORE_TAGS, "fraction")
    scores.set_ylim(-0.02, 1.02)
    translation = errors.twinx()
    _lines(errors, curves, NEAREST_TAGS[:1], "rotation error (deg)", colour="tab:orange")
    _lines(translation, curves, NEAREST_TAGS[1:], "translation error (mm)", colour="tab:cyan", style="--")
    _lines(errors, curves, (ROTATION_TAG,), "rotation error (deg)", colour="tab:red")
    _lines(translation, curves, (TRANSLATION_TAG,), "translation error (mm)", colour="tab:blue", style="--")
    handles = errors.get_legend_handles_labels()[0] + translation.get_legend_handles_labels()[0]
    if handles:
        errors.legend(handles=handles, loc="upper right")
    panels = {losses: "training losses", scores: "validation score classes", errors: "validation errors (positives)"}
    for axis, name in panels.items():
        axis.set_title(name)
        axis.set_xlabel("epoch")
        axis.xaxis.set_major_locator(MaxNLocator(integer=True))
        axis.grid(alpha=0.3)
    losses.legend()
    scores.legend(loc="lower right")
    figure.suptitle(title)
    figure.savefig(path, format="png", dpi=100)


def _lines(axis, curves: Curves, tags: tuple[str, ...], ylabel: str, colour: str | None = None,
           style: str = "-") -> None:
    for tag in tags:
        if curves.get(tag):
            steps, values = zip(*curves[tag])
            axis.plot(steps, values, style, marker="o", markersize=3, label=tag, color=colour)
    axis.set_ylabel(ylabel, **({"color": colour} if colour else {}))


def render_readme(checkpoint: Path, payload: dict, config: NetworkConfig, n_parameters: int, curves: Curves,
                  data_dir: Path | None, card: dict | None, commands: list[str]) -> str:
    """The report's Markdown text."""
    sections = [
        _header(checkpoint, payload, curves),
        f"## Curves\n\n![training curves]({CURVES_NAME})\n",
        _metrics_section(payload),
        _network_section(config, n_parameters),
        _dataset_section(payload, data_dir, card),
        _commands_section(commands),
    ]
    return "\n".join(sections)


def _header(checkpoint: Path, payload: dict, curves: Curves) -> str:
    size_mb = checkpoint.stat().st_size / 1e6
    last_step = max((s for points in curves.values() for s, _ in points), default=0)
    lines = [
        f"# Training report: {checkpoint.name}\n",
        f"- checkpoint: `{checkpoint.name}`, {size_mb:.2f} MB",
        f"- sha256: `{file_sha256(checkpoint)}`",
        f"- epochs trained: {payload['epoch']}" + (f", starting from the weights of `{payload['init']}`" if payload.get("init") else ""),
        f"- code version: `{payload.get('code_version', 'not recorded')}`",
    ]
    if payload.get("targets", 1) > 1:
        lines.append(f"- pose loss: multiple-choice over target sets of up to {payload['targets']} grasps (`--targets`)")
    if last_step != payload["epoch"]:
        lines.append(f"- note: the TensorBoard curves end at epoch {last_step}, the checkpoint at epoch {payload['epoch']}")
    return "\n".join(lines) + "\n"


def file_sha256(path: Path) -> str:
    """The hex sha256 of a file, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as file:
        for chunk in iter(lambda: file.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _metrics_section(payload: dict) -> str:
    metrics = payload["metrics"]
    known = [t for t in LOSS_TAGS + SCORE_TAGS + (ROTATION_TAG, TRANSLATION_TAG) if t in metrics]
    rows = [f"| `{name}` | {format_value(metrics[name])} |" for name in known + sorted(set(metrics) - set(known))]
    table = "\n".join(["| metric | value |", "|---|---|", *rows]) if rows else "(the checkpoint holds no metrics)"
    return f"## Final metrics (epoch {payload['epoch']})\n\n{table}\n"


def format_value(value) -> str:
    """A metric as the report prints it: 4 significant digits, `nan` for no data."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        return str(value)
    return "nan" if math.isnan(value) else f"{value:.4g}"


def _network_section(config: NetworkConfig, n_parameters: int) -> str:
    rows = [f"| SA{i + 1} | {c} | {r:g} | {k} | {_widths(m)} |" for i, (c, r, k, m) in
            enumerate(zip(config.sa_centroids, config.sa_radii, config.sa_neighbours, config.sa_mlps))]
    loss = dataclasses.asdict(config.loss)
    return "\n".join([
        "## Network\n",
        f"- input points: {config.num_points}",
        f"- parameters: {n_parameters:,}",
        f"- score classes: {config.n_classes}, score dropout {config.score_dropout:g}",
        (f"- loss weights: rotation {loss['rotation_weight']:g}, translation {loss['translation_weight']:g}, "
         f"score {loss['score_weight']:g}; class weights {loss['class_weights']}\n"),
        "| layer | centroids | radius (m) | neighbours | MLP |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"- feature propagation MLPs (coarsest first): {', '.join(_widths(m) for m in config.fp_mlps)}",
        f"- head MLP: {_widths(config.head_mlp)}",
    ]) + "\n"


def _widths(widths: list[int]) -> str:
    return "–".join(str(w) for w in widths)


def _dataset_section(payload: dict, data_dir: Path | None, card: dict | None) -> str:
    lines = ["## Dataset\n", f"- card hash (checkpoint): `{payload['card_hash']}`",
             f"- data seed (checkpoint): {payload.get('data_seed', 'not recorded')}",
             f"- score-class thresholds (checkpoint): {_numbers(payload['thresholds'])}"]
    if card is None:
        lines.append("- dataset folder: not given; the card hash above identifies the training data")
        return "\n".join(lines) + "\n"
    lines += _card_lines(data_dir, card) + ["", _hash_check(payload["card_hash"], data_dir)]
    return "\n".join(lines) + "\n"


def _card_lines(data_dir: Path, card: dict) -> list[str]:
    params = card.get("parameters", {})
    histogram = card.get("class_histogram", [])
    total = sum(histogram) or 1
    classes = ", ".join(f"{i}: {n:,} ({n / total:.1%})" for i, n in enumerate(histogram)) or "none"
    views = card.get("views_per_scene", params.get("views", "?"))
    grasps = format_value(card.get("grasps_per_scene", "nan"))
    return [
        f"- dataset folder: `{data_dir}` ({CARD_NAME})",
        f"- scenes: {card.get('scenes', '?')}, views per scene: {views}, labelled points: {card.get('viewed_points', 0):,}",
        f"- seed: {params.get('seed', '?')}, depth noise σ: {params.get('noise_sigma', '?')}, objects: {params.get('objects', '?')}",
        f"- scene densities: {_counts(card.get('densities', {}))}, grasps per scene: {grasps}",
        f"- class histogram: {classes}",
        f"- thresholds (card): {_numbers(card.get('thresholds', []))}",
        f"- label coverage: {_coverage(card.get('label_coverage'))}",
    ]


def _coverage(coverage: dict | None) -> str:
    """The card's label coverage as a sentence part ("not recorded" on a card without one)."""
    if not coverage:
        return "not recorded"
    return f"{coverage['with_labels']:,} of {coverage['objects']:,} objects own a viable grasp ({100 * coverage['fraction']:.1f} %)"


def _hash_check(expected: str, data_dir: Path) -> str:
    try:
        actual = card_hash(data_dir)
    except DatasetError as error:
        raise ReportError(str(error)) from None
    if actual == expected:
        return f"The card of `{data_dir}` hashes to `{actual}`: it matches the checkpoint."
    return (f"> {MISMATCH_WARNING} The card of `{data_dir}` hashes to `{actual}`, the checkpoint was trained on "
            f"`{expected}`: the summary above is not the data this checkpoint saw.")


def _counts(counts: dict) -> str:
    return ", ".join(f"{name} {n}" for name, n in counts.items()) or "none"


def _numbers(values) -> str:
    return "[" + ", ".join(format_value(v) for v in values) + "]"


def _commands_section(commands: list[str]) -> str:
    if not commands:
        return "## Commands\n\n(none recorded)\n"
    fence = "`" * max(3, 1 + max(_longest_backtick_run(c) for c in commands))
    return "\n".join(["## Commands\n", f"{fence}bash", *commands, fence]) + "\n"


def _longest_backtick_run(text: str) -> int:
    run = best = 0
    for char in text:
        run = run + 1 if char == "`" else 0
        best = max(best, run)
    return best
