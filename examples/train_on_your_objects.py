"""Generate labelled scenes from your own objects, then fine-tune the shipped network on them.

    .venv/bin/python examples/train_on_your_objects.py OBJECTS_FOLDER --out out/my_training --scenes 200

The same as `s4g-drake generate --objects OBJECTS_FOLDER ...` followed by `s4g-drake train ...
--init models/checkpoints/s4g_cpu.pt --targets 8` (the shipped model's pose loss over target sets,
docs/labels.md); both steps resume when rerun. `--from-scratch` trains from random weights instead.
"""

import argparse
from pathlib import Path

from s4g_drake.dataset.generate import generate, prepare
from s4g_drake.grasping.methods import DEFAULT_CHECKPOINT
from s4g_drake.network.train import TrainOptions, train
from s4g_drake.world.config import load_workcell_config

TARGETS = 8


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("objects", type=Path)
    parser.add_argument("--out", type=Path, default=Path("out/my_training"))
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--from-scratch", action="store_true", help="random initial weights, not the shipped model's")
    args = parser.parse_args()

    config = load_workcell_config()
    store, params = prepare(args.out / "data", seed=0, views=4, noise_sigma=0.003, objects=str(args.objects.resolve()), config=config)
    card = generate(store, params, config, scenes=args.scenes, workers=2)
    print(f"dataset: {card['scenes']} scenes, classes {card['class_histogram']}")
    init = None if args.from_scratch else DEFAULT_CHECKPOINT
    metrics = train(TrainOptions(args.out / "data", args.out / "s4g_cpu.pt", "cpu", epochs=args.epochs, resume=True, init=init,
                                 targets=TARGETS))
    print(metrics)


if __name__ == "__main__":  # generation spawns worker processes, which re-import this file
    main()
