"""`s4g-drake train`: the S4G network on a generated dataset (Adam, halving schedule, resumable).

- Adam at 1e-3, halved `HALVINGS` times over the run (the reference halves every 20 of ~100 epochs;
  shorter or longer runs scale the step to the epoch count), or every `halve_every` epochs when given.
- `targets` K > 1 trains the pose heads with the multiple-choice loss over each point's target set
  (s4g_drake.dataset.targets: the other viable grasps near the point, not only the best-scored one);
  validation then also reports the error to the nearest target. K = 1 is the paper's loss.
- `init` starts from another checkpoint's weights (fine-tuning, e.g. the shipped model on your own
  objects); its network must have the shape of the one being trained (`NetworkConfig.weights_config`:
  the translation anchor, dropout and loss weights may differ).
- Training is float32 only: under bf16 autocast one batch's gradient had a cosine similarity of 0.24
  with the float32 one (3× its norm), and a fine-tuning run diverged in its second epoch.
- `workers` DataLoader worker processes make the batches and search their neighbourhoods (FPS, ball
  query, 3-NN: s4g_drake.network.neighbourhoods) while the step runs on `threads` torch threads; 0
  searches them in the step. The result is the same either way. One thread is the default: on a 2-vCPU
  machine a second is no faster and the worker takes the other vCPU (docs/benchmarks.md, "Training
  throughput (issue 31)").
- After every epoch: validation on held-out scenes, TensorBoard scalars, and an atomic save of the
  checkpoint (`--out`) and of the full training state (`<out>.state.pt`) that `--resume` continues from.
  Within an epoch the state is saved every `save_every` batches too, with the batches done and their loss
  sums, so a run stopped mid-epoch loses at most that many. Each epoch's batch order is drawn from the
  seed and the epoch alone, so a resumed run equals an uninterrupted one; a state made on another
  dataset card or network config is refused.
- The checkpoint holds the weights, the network config, the dataset's score thresholds and card hash,
  so a detector never runs a model with the wrong settings.
- `device` "auto" trains on the GPU when torch sees one (CUDA), else on the CPU; "cuda" without one is
  refused before any work. Checkpoints are written with CPU tensors, so they load anywhere, and a
  resumed run may continue on another device.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import pickle
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from s4g_drake.dataset.generate import code_version
from s4g_drake.dataset.store import DatasetError, DatasetStore
from s4g_drake.network.config import config_from_dict, load_network_config
from s4g_drake.network.losses import (
    LossTerms,
    anchor_point,
    nearest_target,
    pose_terms,
    s4g_loss,
    symmetric_rotation_error_deg,
)
from s4g_drake.network.model import S4GNet, centre_batch
from s4g_drake.network.neighbourhoods import Neighbourhoods, find_neighbourhoods
from s4g_drake.network.training_data import ViewSamples, WithNeighbourhoods, card_hash, split_scenes
from s4g_drake.outputs import write_atomic

HALVINGS = 5
DEVICES = ("auto", "cpu", "cuda")
RESUME_CHECKS = {"card_hash": "dataset card", "network_config": "network config"}
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
_KEEP_BYTES = 1 << 30


@dataclass(frozen=True)
class TrainOptions:
    data: Path
    out: Path
    config: str = "cpu"
    epochs: int = 40
    batch_size: int = 4
    lr: float = 1e-3
    seed: int = 0
    resume: bool = False
    threads: int = 1
    init: Path | None = None
    halve_every: int | None = None
    targets: int = 1
    device: str = "auto"
    workers: int = 1
    save_every: int = 100


def resolve_device(name: str) -> torch.device:
    """The torch device `name` (one of DEVICES) trains on: "auto" is CUDA when available, else the CPU."""
    if name not in DEVICES:
        raise DatasetError(f"--device must be one of {', '.join(DEVICES)}, got {name!r}")
    if name == "cuda" and not torch.cuda.is_available():
        raise DatasetError("--device cuda: torch sees no CUDA GPU here (torch.cuda.is_available() is False); use auto or cpu")
    return torch.device("cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu")


def keep_freed_memory() -> None:
    """Have glibc's malloc keep freed blocks of up to 1 GiB for reuse instead of unmapping them.

    A step allocates and frees activations of tens of MB, which glibc would otherwise map fresh every
    time: 89,000 page faults and 0.21 s of system time a step of the cpu config, 0.03 s with this. A
    no-op where the C library is not glibc.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:
        return
    libc.mallopt(_M_MMAP_THRESHOLD, _KEEP_BYTES)
    libc.mallopt(_M_TRIM_THRESHOLD, _KEEP_BYTES)


def state_path(out: Path) -> Path:
    return Path(out).with_suffix(".state.pt")


def train(opts: TrainOptions) -> dict:
    """Train (or resume) to `opts.epochs`; returns the last validation metrics."""
    if opts.epochs < 1 or opts.batch_size < 1 or opts.targets < 1 or (opts.halve_every is not None and opts.halve_every < 1):
        raise DatasetError("--epochs, --batch-size, --targets and --halve-every must be >= 1")
    if opts.workers < 0 or opts.save_every < 1:
        raise DatasetError(f"--workers must be >= 0 and --save-every >= 1, got {opts.workers} and {opts.save_every}")
    device = resolve_device(opts.device)
    keep_freed_memory()
    torch.set_num_threads(opts.threads)
    torch.manual_seed(opts.seed)
    config = load_network_config(opts.config)
    train_scenes, val_scenes = split_scenes(opts.data)
    samples = ViewSamples(opts.data, train_scenes, config.num_points, augment=True, seed=opts.seed, targets=opts.targets)
    held_out = ViewSamples(opts.data, val_scenes, config.num_points, augment=False, seed=opts.seed, targets=opts.targets)
    if config.width_head and not samples.has_widths():
        raise DatasetError(f"{opts.data} has no width labels (made before labels carried widths): regenerate it, or train "
                           "a config with width_head: false")
    if opts.workers:
        samples, held_out = WithNeighbourhoods(samples, config), WithNeighbourhoods(held_out, config)
    model = S4GNet(config)
    if opts.init is not None:
        model.load_state_dict(_initial_weights(Path(opts.init), config))
    model.to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=opts.lr)
    step = opts.halve_every or max(1, opts.epochs // HALVINGS)
    schedule = torch.optim.lr_scheduler.StepLR(optimiser, step_size=step, gamma=0.5)
    data_params = DatasetStore(opts.data).params()
    meta = {"network_config": dataclasses.asdict(config), "thresholds": data_params["thresholds"],
            "data_seed": data_params["seed"], "card_hash": card_hash(opts.data), "code_version": code_version(),
            "init": str(opts.init) if opts.init is not None else None, "targets": opts.targets}
    progress = Progress()
    if opts.resume and state_path(opts.out).is_file():
        progress = _resume(state_path(opts.out), model, optimiser, schedule, device, meta)
    writer = SummaryWriter(str(Path(opts.out).parent / "runs" / Path(opts.out).stem))

    def save_state(now: Progress) -> None:
        _save(state_path(opts.out), {"model": _on_cpu(model.state_dict()), "optimiser": _on_cpu(optimiser.state_dict()),
                                     "schedule": schedule.state_dict(), "torch_rng": torch.get_rng_state(),
                                     **dataclasses.asdict(now), **{key: meta[key] for key in RESUME_CHECKS}})

    for epoch in range(progress.epoch, opts.epochs):
        samples.set_epoch(epoch)
        batches = epoch_batches(len(samples), opts.batch_size, opts.seed * 1000 + epoch)
        loader = DataLoader(samples, batch_sampler=batches[progress.batches:], num_workers=opts.workers,
                            generator=torch.Generator().manual_seed(opts.seed * 1000 + epoch))
        losses = _train_epoch(model, optimiser, loader, progress, len(batches), opts, device, save_state)
        schedule.step()
        metrics = {**losses, **validate(model, held_out, opts.batch_size, device, opts.workers)}
        for name, value in metrics.items():
            writer.add_scalar(name, value, epoch + 1)
        writer.flush()
        progress = Progress(epoch + 1, metrics=metrics)
        _save(opts.out, {"model": _on_cpu(model.state_dict()), "epoch": epoch + 1, "metrics": metrics, **meta})
        save_state(progress)
    writer.close()
    return progress.metrics


@dataclass(frozen=True)
class Progress:
    """How far a run is: epochs finished, batches done of the next and their loss sums, the last epoch's metrics."""

    epoch: int = 0
    batches: int = 0
    totals: dict = dataclasses.field(default_factory=dict)
    metrics: dict = dataclasses.field(default_factory=dict)


def epoch_batches(n_items: int, batch_size: int, seed: int) -> list[list[int]]:
    """An epoch's batches of item indices: a permutation drawn from `seed` alone, in batches of `batch_size`,
    the last short one dropped unless it is the only one."""
    order = torch.randperm(n_items, generator=torch.Generator().manual_seed(seed)).tolist()
    batches = [order[i:i + batch_size] for i in range(0, n_items, batch_size)]
    return batches[:-1] if len(batches) > 1 and len(batches[-1]) < batch_size else batches


def _resume(path: Path, model: S4GNet, optimiser, schedule, device: torch.device, meta: dict) -> Progress:
    """Load the training state `path` into the model, optimiser, schedule and torch's generator; returns how
    far it went. A state that does not load, or was made on another dataset card or network config than
    `meta`'s, is refused, not trained over."""
    try:
        state = torch.load(path, map_location=device, weights_only=False)
    except (TypeError, RuntimeError, OSError, EOFError, pickle.UnpicklingError) as error:
        raise DatasetError(f"--resume: {path} is not a training state ({str(error).splitlines()[0]}); remove it to train from "
                           "the start") from None
    differ = [name for key, name in RESUME_CHECKS.items() if not isinstance(state, dict) or state.get(key) != meta[key]]
    if differ:
        raise DatasetError(f"--resume: {path} was not trained on this {' and '.join(differ)}; resume with the --data and "
                           f"--config it was trained with, or remove it to train from the start")
    try:
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        schedule.load_state_dict(state["schedule"])
        torch.set_rng_state(state["torch_rng"].cpu())
        return Progress(state["epoch"], state.get("batches", 0), state.get("totals", {}), state["metrics"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        raise DatasetError(f"--resume: {path} is not a training state of this network ({str(error).splitlines()[0]}); "
                           f"remove it to train from the start") from None


def _initial_weights(path: Path, config) -> dict:
    """The weights of checkpoint `path`, which must hold an S4G network of `config`'s shape."""
    if not path.is_file():
        raise DatasetError(f"--init checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
        stored, weights = payload["network_config"], payload["model"]
    except (KeyError, TypeError, RuntimeError, OSError, EOFError, pickle.UnpicklingError) as error:
        raise DatasetError(f"--init {path} is not an `s4g-drake train` checkpoint ({error})") from None
    if config_from_dict(stored).weights_config() != config.weights_config():
        raise DatasetError(f"--init {path} holds a network of another shape; train with the config it was trained with")
    return {name: value.float() for name, value in weights.items()}


def _on_device(batch: dict, device: torch.device) -> dict:
    """The batch with every tensor, its neighbourhoods' included, on `device`."""
    def move(value):
        if isinstance(value, Neighbourhoods):
            return value.map(lambda t: t.to(device))
        return value.to(device) if isinstance(value, torch.Tensor) else value
    return {key: move(value) for key, value in batch.items()}


def _on_cpu(state):
    """A state dict (nested dicts and lists of tensors, as Adam's) with every tensor on the CPU."""
    if isinstance(state, torch.Tensor):
        return state.cpu()
    if isinstance(state, dict):
        return {key: _on_cpu(value) for key, value in state.items()}
    if isinstance(state, list):
        return [_on_cpu(value) for value in state]
    return state


def _train_epoch(model: S4GNet, optimiser, loader: DataLoader, start: Progress, n_batches: int, opts: TrainOptions,
                 device: torch.device, save_state: Callable[[Progress], None]) -> dict:
    """The epoch's remaining batches (`start.batches` of `n_batches` are done); the state is saved every
    `opts.save_every` batches. Returns the epoch's mean losses."""
    model.train()
    done, totals = start.batches, dict(start.totals)
    bar = tqdm(loader, desc=f"epoch {start.epoch + 1}/{opts.epochs}", initial=done, total=n_batches, leave=False)
    for batch in bar:
        terms = train_step(model, optimiser, _on_device(batch, device))
        for name, value in terms.as_floats().items():
            totals[name] = totals.get(name, 0.0) + value
        done += 1
        bar.set_postfix(loss=f"{terms.total.item():.3f}")
        if done % opts.save_every == 0 and done < n_batches:
            save_state(Progress(start.epoch, done, totals, start.metrics))
    if model.width_head is None:
        totals.pop("width", None)
    return {f"loss/{name}": value / max(n_batches, 1) for name, value in totals.items()}


def train_step(model: S4GNet, optimiser: torch.optim.Optimizer, batch: dict,
               timer: Callable[[str], contextlib.AbstractContextManager] = contextlib.nullcontext) -> LossTerms:
    """One optimiser step on a batch, searching its neighbourhoods unless it brings them; `timer(phase)`
    wraps each phase (for the benchmark's breakdown)."""
    with timer("neighbour search"):
        points, mean = centre_batch(batch["points"])
        neighbourhoods = batch.get("neighbourhoods")
        if neighbourhoods is None:
            neighbourhoods = find_neighbourhoods(points, model.config)
    with timer("forward"):
        output = model(points, neighbourhoods)
    with timer("loss"):
        terms = s4g_loss(output, batch["score_class"], batch["rotation"], _centred(batch["translation"], mean),
                         model.config.loss, model.anchor, batch.get("target_mask"), batch.get("width"))
    with timer("backward"):
        optimiser.zero_grad()
        terms.total.backward()
    with timer("optimiser"):
        optimiser.step()
    return terms


def _centred(translation: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
    """Translation labels (B, N, 3) or target sets (B, N, K, 3) minus each cloud's mean (B, 1, 3)."""
    return translation - (mean[:, :, None] if translation.dim() == 4 else mean)


@torch.no_grad()
def validate(model: S4GNet, held_out: ViewSamples | WithNeighbourhoods, batch_size: int,
             device: torch.device = torch.device("cpu"), workers: int = 0) -> dict:
    """Score-class accuracy and top-class precision; rotation (deg) and translation (mm) errors on positives.

    The errors are to the stored (best-scored) label; with target sets, `val/nearest_*` are to the
    target the multiple-choice loss picks.
    """
    model.eval()
    correct = total = top_hit = top_called = 0
    errors: dict[str, list[torch.Tensor]] = {"rotation": [], "translation": [], "anchor": [], "nearest_rotation": [],
                                             "nearest_translation": [], "width": []}
    top = model.config.n_classes - 1
    for batch in DataLoader(held_out, batch_size, num_workers=workers):
        batch = _on_device(batch, device)
        points, mean = centre_batch(batch["points"])
        output = model(points, batch.get("neighbourhoods"))
        predicted, labels = output.logits.argmax(-1), batch["score_class"]
        correct += (predicted == labels).sum().item()
        total += labels.numel()
        top_called += (predicted == top).sum().item()
        top_hit += ((predicted == top) & (labels == top)).sum().item()
        viable = labels > 0
        label_r, label_t = batch["rotation"], _centred(batch["translation"], mean)
        if "target_mask" in batch:
            nearest = _nearest_target(model, output, label_r, label_t, batch["target_mask"])
            errors["nearest_rotation"].append(symmetric_rotation_error_deg(output.rotation[viable], nearest[0][viable]))
            errors["nearest_translation"].append((output.translation - nearest[1])[viable].norm(dim=-1) * 1000)
            label_r, label_t = label_r[:, :, 0], label_t[:, :, 0]
        errors["rotation"].append(symmetric_rotation_error_deg(output.rotation[viable], label_r[viable]))
        errors["translation"].append((output.translation - label_t)[viable].norm(dim=-1) * 1000)
        offset = anchor_point(output.translation, output.rotation, model.anchor) - anchor_point(label_t, label_r, model.anchor)
        errors["anchor"].append(offset[viable].norm(dim=-1) * 1000)
        if output.width is not None:
            errors["width"].append((output.width - batch["width"])[viable].abs() * 1000)
    metrics = {"val/score_accuracy": correct / max(total, 1), "val/top_class_precision": top_hit / max(top_called, 1)}
    units = {"rotation": "deg", "translation": "mm", "anchor": "mm", "nearest_rotation": "deg", "nearest_translation": "mm",
             "width": "mm"}
    for name, parts in errors.items():
        if parts:
            values = torch.cat(parts)
            metrics[f"val/{name}_error_{units[name]}"] = values.mean().item() if len(values) else float("nan")
    return metrics


def _nearest_target(model: S4GNet, output, rotations: torch.Tensor, translations: torch.Tensor, mask: torch.Tensor):
    """Per point, the (rotation, translation) of its target set that the multiple-choice loss picks."""
    pick = nearest_target(*pose_terms(output, rotations, translations, model.anchor), mask, model.config.loss)
    rows = torch.arange(len(pick), device=pick.device)[:, None], torch.arange(pick.shape[1], device=pick.device)[None]
    return rotations[(*rows, pick)], translations[(*rows, pick)]


def _save(path: Path, payload: dict) -> None:
    write_atomic(path, lambda tmp: torch.save(payload, tmp))
