"""Train a hand's synergy and write everything the service needs to models/<hand>/.

    python -m planner.train --hand icub [--data DIR] [--models DIR] [--seed 0]

Trains the CVAE of paper 000 and its comparison models (paper 000 Sect. 5): VAE, AE, PCA and
back-constrained GPLVMs with linear, MLP and RBF back constraints. For each model NAME writes
NAME.npz (weights, normalisation) and NAME.json (kind, architecture, config, data hash,
metrics), library.json (grasp library: recorded postures, from the data alone) and placements.json
(the object placement of every recorded training grasp, the placement's warm start: from the data
and the robot alone). Deterministic for a seed. ``--only cvae,pca`` trains a subset (the library
and the placements are rewritten every time; ``--only none`` trains nothing else).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from planner.data import GraspData, conditions_of, load_grasp_data, resolve_data_dir, training_subset
from planner.hands import DEFAULT_MODELS_DIR, DEFAULT_ROBOTS_DIR, Hand, load_hand
from planner.kinematics.grasp_placement import search_placement
from planner.kinematics.recorded_placements import RecordedPlacement, RecordedPlacements
from planner.library import build_library
from planner.synergy.evaluate import latent_box, reconstruction_mse_deg2, smoothness
from planner.synergy.exported import SYNERGY_NAMES
from planner.synergy.train_cvae import CvaeConfig, train_cvae

SMOOTHNESS_GRIDS = (5, 15, 25)
GPLVM_MAX_ITERS = 300


def train_model(
    name: str,
    positions_deg: np.ndarray,
    conditions: np.ndarray,
    seed: int,
    epochs: int,
    latent_dim: int = 2,
    gplvm_iters: int = GPLVM_MAX_ITERS,
    size_label: str = "input",
):
    """One synergy by name, exported; its info dict holds the training config."""
    if name in ("cvae", "vae", "ae"):
        config = CvaeConfig(seed=seed, epochs=epochs, kind=name, latent_dim=latent_dim, size_label=size_label if name == "cvae" else "input")
        synergy, _, _ = train_cvae(positions_deg, conditions, config)
        return synergy
    from planner.synergy.train_others import GplvmConfig, train_gplvm, train_pca

    if name == "pca":
        return train_pca(positions_deg, conditions.shape[1], latent_dim)
    if name.startswith("gplvm_"):
        config = GplvmConfig(mapping=name.removeprefix("gplvm_"), latent_dim=latent_dim, max_iters=gplvm_iters, seed=seed)
        return train_gplvm(positions_deg, conditions.shape[1], config)[0]
    raise ValueError(f"unknown model {name!r}; valid: {', '.join(SYNERGY_NAMES)}")


def space_metrics(synergy, positions_deg: np.ndarray, conditions: np.ndarray) -> dict:
    """Paper 000's reconstruction error and smoothness (N = 5, 15, 25) of a 2-D synergy."""
    mse = reconstruction_mse_deg2(synergy, positions_deg, conditions)
    metrics = {"reconstruction_mse_deg2": mse, "reconstruction_rmse_deg": float(np.sqrt(mse))}
    if synergy.latent_dim == 2:
        box = latent_box(synergy, positions_deg, conditions)
        # unconditional models decode the same grid whatever c is: one condition suffices
        grid_conditions = conditions if synergy.conditional else conditions[:1]
        metrics["latent_box"] = box.tolist()
        metrics["smoothness_deg"] = {
            str(n): {"mean": s.mean_deg, "std": s.std_deg}
            for n in SMOOTHNESS_GRIDS
            for s in [smoothness(synergy, n, box, grid_conditions)]
        }
    return metrics


def record_placements(hand: Hand, data: GraspData) -> RecordedPlacements:
    """The placement search's own result (not warm-started) for every recorded training grasp."""
    entries = []
    for row in np.flatnonzero(np.isin(data.configuration_ids, hand.training_configuration_ids)):
        c = int(data.configuration_ids[row])
        held = np.array(data.positions_deg[row], dtype=np.float64)
        opened = hand.preshape_deg(held)
        found = search_placement(hand.kinematics, hand.fingers.thumb, hand.configurations[c], held, opened, recorded=None)
        entries.append(RecordedPlacement(c, int(row), held, opened, found.pose, found.opposing, found.span_fraction))
    return RecordedPlacements.grouped(hand.name, entries, hand.configurations)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--data", default=None, help="recorded data directory (else $REGRASP_DATA_DIR, else ../shared/data/<hand>)")
    parser.add_argument("--robots", type=Path, default=DEFAULT_ROBOTS_DIR)
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=CvaeConfig.epochs, help="for the (C)VAE and AE")
    parser.add_argument(
        "--size-label", choices=("input", "linear"), default=CvaeConfig.size_label,
        help="the CVAE decoder's size label: a network input (paper 000) or a linear term per shape",
    )
    parser.add_argument("--only", default=",".join(SYNERGY_NAMES), help="comma-separated subset of: " + ", ".join(SYNERGY_NAMES))
    args = parser.parse_args(argv)

    hand = load_hand(args.hand, args.robots)
    data_dir = resolve_data_dir(hand.name, args.data)
    data = load_grasp_data(hand, data_dir)
    train = training_subset(hand, data)
    conditions = conditions_of(hand, train.configuration_ids)

    out = args.models / hand.name
    out.mkdir(parents=True, exist_ok=True)
    library = build_library(hand, data)
    library.save(out / "library.json", hand.name)
    placements = record_placements(hand, data)
    placements.save(out / "placements.json")
    summary = {"written": str(out), "library_entries": len(library.entries), "recorded_placements": sum(len(g) for g in placements.by_shape.values())}
    for name in [] if args.only == "none" else args.only.split(","):
        started = time.perf_counter()
        synergy = train_model(name, train.positions_deg, conditions, args.seed, args.epochs, size_label=args.size_label)
        train_s = time.perf_counter() - started
        synergy.info["data"] = {"sha256": data.sha256, "n_grasps": len(data), "n_training": len(train)}
        synergy.info["metrics"] = space_metrics(synergy, train.positions_deg, conditions)
        synergy.save(out)
        # Wall time goes to stdout only, so the committed files are identical for a seed.
        summary[name] = {"train_seconds": round(train_s, 2), **synergy.info["metrics"]}
        print(json.dumps({name: summary[name]}), flush=True)
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
