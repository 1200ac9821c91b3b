"""Generate labelled scenes from your own objects, then train the network on them.

    .venv/bin/python examples/train_on_your_objects.py OBJECTS_FOLDER --out out/my_training --scenes 200

The same as `s4g-drake generate --objects OBJECTS_FOLDER ...` followed by `s4g-drake train ...`; both
steps resume when rerun.
"""

import argparse
from pathlib import Path

from s4g_drake.config import load_workcell_config
from s4g_drake.dataset.generate import generate, prepare
from s4g_drake.train import TrainOptions, train


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("objects", type=Path)
    parser.add_argument("--out", type=Path, default=Path("out/my_training"))
    parser.add_argument("--scenes", type=int, default=200)
    parser.add_argument("--epochs", type=int, default=20)
    args = parser.parse_args()

    config = load_workcell_config()
    store, params = prepare(args.out / "data", seed=0, views=4, noise_sigma=0.003, objects=str(args.objects.resolve()), config=config)
    card = generate(store, params, config, scenes=args.scenes, workers=2)
    print(f"dataset: {card['scenes']} scenes, classes {card['class_histogram']}")
    metrics = train(TrainOptions(args.out / "data", args.out / "s4g_cpu.pt", "cpu", epochs=args.epochs, resume=True))
    print(metrics)


if __name__ == "__main__":  # generation spawns worker processes, which re-import this file
    main()
