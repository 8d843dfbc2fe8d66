"""Train a hand's synergy and write everything the service needs to models/<hand>/.

    python -m planner.train --hand icub [--data DIR] [--models DIR] [--seed 0]

Writes cvae.npz (weights, normalisation), cvae.json (architecture, config, data hash, metrics)
and library.json (grasp library). Deterministic for a seed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from planner.data import conditions_of, load_grasp_data, resolve_data_dir, training_subset
from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, load_hand
from planner.library import build_library
from planner.synergy.evaluate import latent_box, reconstruction_mse_deg2, smoothness
from planner.synergy.train_cvae import CvaeConfig, train_cvae

SMOOTHNESS_GRIDS = (5, 15, 25)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None, help="recorded data directory (else $REGRASP_DATA_DIR, else ../shared/data/<hand>)")
    parser.add_argument("--robots", type=Path, default=DEFAULT_ROBOTS_DIR)
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=CvaeConfig.epochs)
    args = parser.parse_args(argv)

    hand = load_hand(args.hand, args.robots)
    data_dir = resolve_data_dir(hand.name, args.data)
    data = load_grasp_data(hand, data_dir)
    train = training_subset(hand, data)
    conditions = conditions_of(hand, train.configuration_ids)

    config = CvaeConfig(seed=args.seed, epochs=args.epochs)
    started = time.perf_counter()
    synergy, _, info = train_cvae(train.positions_deg, conditions, config)
    train_s = time.perf_counter() - started

    box = latent_box(synergy, train.positions_deg, conditions)
    metrics = {
        "reconstruction_mse_deg2": reconstruction_mse_deg2(synergy, train.positions_deg, conditions),
        "latent_box": box.tolist(),
        "smoothness_deg": {
            str(n): {"mean": s.mean_deg, "std": s.std_deg}
            for n in SMOOTHNESS_GRIDS
            for s in [smoothness(synergy, n, box, conditions)]
        },
    }
    metrics["reconstruction_rmse_deg"] = float(np.sqrt(metrics["reconstruction_mse_deg2"]))
    info["data"] = {"sha256": data.sha256, "n_grasps": len(data), "n_training": len(train)}
    info["metrics"] = metrics
    synergy = type(synergy)(**{**synergy.__dict__, "info": info})

    out = args.models / hand.name
    synergy.save(out)
    library = build_library(hand, data, synergy)
    library.save(out / "library.json", hand.name, synergy.name)
    # Wall time goes to stdout only, so the committed files are identical for a seed.
    print(json.dumps({"written": str(out), "library_entries": len(library.entries), "train_seconds": round(train_s, 2), **metrics}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
