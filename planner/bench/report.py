"""Paper 000's evaluation as one command: synergy models and planners compared in one report.

    python -m planner.bench [--hand icub] [--out report/<hand>] [--dims 1,2,3] [--quick] [--workers 2] [--ray ADDRESS]

Writes report/<hand>/README.md with PNG plots: reconstruction against latent dimension (Fig. 4), the
smoothness table (Table 2), the CVAE size sweep (Figs. 11-12) and regrasp success in MuJoCo per
model x planner on the paper-protocol pairs (Fig. 8), with paper 000's numbers beside ours where
it gives them. --quick runs a small version (the test suite runs it).
"""

from __future__ import annotations

import argparse
import json
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from planner.bench.evaluate import (
    RegraspTask,
    SweepTask,
    Variant,
    map_tasks,
    run_regrasp_task,
    run_sweep_task,
    size_sweep,
)
from planner.bench.pairs import PAIR_SEED, paper_pairs
from planner.data import load_grasp_data, resolve_data_dir
from planner.hands import DEFAULT_MODELS_DIR
from planner.planning import load_context
from planner.synergy.exported import SYNERGY_NAMES
from planner.train import GPLVM_MAX_ITERS
from planner.synergy.train_cvae import CvaeConfig
from planner.types import PlannerKind

# Paper 000 Table 2 (iCub): smoothness mean (std), degrees, for N = 5, 15, 25.
PAPER_SMOOTHNESS = {
    "pca": ((26.0, 5.0), (7.4, 1.4), (4.3, 0.8)),
    "ae": ((33.9, 8.9), (10.8, 2.9), (6.4, 1.7)),
    "vae": ((29.1, 10.2), (8.7, 3.2), (5.1, 1.9)),
    "cvae": ((21.9, 6.7), (6.3, 2.0), (3.7, 1.2)),
    "gplvm_linear": ((28.2, 8.8), (12.1, 6.0), (7.3, 3.7)),
    "gplvm_mlp": ((27.1, 8.3), (8.9, 3.5), (5.3, 2.1)),
    "gplvm_rbf": ((46.2, 17.5), (26.6, 14.5), (17.1, 10.1)),
}
LABELS = {
    "pca": "PCA", "ae": "AE", "vae": "VAE", "cvae": "CVAE",
    "gplvm_linear": "BC-GPLVM (linear)", "gplvm_mlp": "BC-GPLVM (MLP)", "gplvm_rbf": "BC-GPLVM (RBF)",
}


def variants(ctx) -> list[Variant]:
    out = [Variant("JOINT_LINEAR", "cvae", PlannerKind.JOINT_LINEAR, 0.0)]
    for name, synergy in ctx.synergies.items():
        out.append(Variant(f"{name} LINEAR", name, PlannerKind.LINEAR, 0.0))
        if synergy.conditional:
            # the paper's offset, and half of it (below label 0 the CVAE's grip opens again)
            out.append(Variant(f"{name} LINEAR size -0.5", name, PlannerKind.LINEAR, -0.5))
            # paper 000's plan as published: both ends decoded, the first command a jump
            out.append(Variant(f"{name} LINEAR size -0.5 decoded ends", name, PlannerKind.LINEAR, -0.5, decoded_ends=True))
            out.append(Variant(f"{name} LINEAR size -0.25", name, PlannerKind.LINEAR, -0.25))
        out.append(Variant(f"{name} OPTIMISED", name, PlannerKind.OPTIMISED, -0.5 if synergy.conditional else 0.0))
    # the search with the physics in the loop, in the CVAE's synergy space and on the joint line
    offset = ctx.hand.default_size_offset
    out.append(Variant("cvae SIMULATED", "cvae", PlannerKind.SIMULATED, offset, search_space="synergy"))
    out.append(Variant("SIMULATED joint", "cvae", PlannerKind.SIMULATED, offset, search_space="joint"))
    return out


def _plot_reconstruction(rows: list[dict], out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    by_model = defaultdict(dict)
    for r in rows:
        by_model[r["model"]][r["latent_dim"]] = r["mse_deg2"]
    floor = 1e-2  # exact reconstructions (PCA at d = 9 gives ~1e-27) would flatten the rest
    for model, values in by_model.items():
        dims = sorted(values)
        ax.plot(dims, [max(values[d], floor) for d in dims], marker="o", label=LABELS[model])
    ax.set_xlabel("latent dimension")
    ax.set_ylabel("reconstruction MSE (deg², values below 0.01 drawn at 0.01)")
    ax.set_yscale("log")
    ax.set_title("Reconstruction vs latent dimension (paper 000 Fig. 4)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig4_reconstruction.png", dpi=110)
    plt.close(fig)


def _plot_size_sweep(sizes: np.ndarray, distances: np.ndarray, out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for row in distances:
        a.plot(sizes, row, color="tab:blue", alpha=0.25, lw=0.8)
    a.set_xlabel("size label")
    a.set_ylabel("thumb to opposing fingertip distance (mm)")
    a.set_title("CVAE grasps vs size label (Fig. 11)")
    b.errorbar(sizes, distances.mean(axis=0), yerr=distances.std(axis=0), marker="o", capsize=3)
    b.set_xlabel("size label")
    b.set_title("mean ± std over latent points and shapes (Fig. 12)")
    fig.tight_layout()
    fig.savefig(out / "fig11_12_size_sweep.png", dpi=110)
    plt.close(fig)


def _plot_success(per_variant_run_rates: dict[str, list[float]], out: Path) -> None:
    import matplotlib.pyplot as plt

    labels = list(per_variant_run_rates)
    fig, ax = plt.subplots(figsize=(max(6, 0.55 * len(labels)), 4.5))
    ax.boxplot([np.array(per_variant_run_rates[k]) * 100 for k in labels])
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("successful trajectories per run (%)")
    ax.set_title("Regrasp success in MuJoCo (paper 000 Fig. 8: box over the runs)")
    fig.tight_layout()
    fig.savefig(out / "fig8_regrasp_success.png", dpi=110)
    plt.close(fig)


def flexion_change_by_configuration(ctx, data, offset: float) -> dict[str, float]:
    """Per training configuration, the mean change of the summed flexion motors (deg) when its
    recorded grasps are encoded at their label and decoded at label + offset (CVAE)."""
    from planner.data import training_subset
    from planner.types import Condition

    hand, cvae = ctx.hand, ctx.synergies["cvae"]
    train = training_subset(hand, data)
    flexion = [k for k, m in enumerate(hand.motors) if m.role == "flexion"]
    out = {}
    for cid in sorted(set(train.configuration_ids.tolist())):
        rows = np.flatnonzero(train.configuration_ids == cid)
        condition = Condition(hand.configurations[cid].size_label, hand.configurations[cid].shape)
        own = np.tile(condition.vector(hand.shapes), (len(rows), 1))
        shifted = np.tile(condition.shifted(offset).vector(hand.shapes), (len(rows), 1))
        z = cvae.encode(train.positions_deg[rows], own)
        change = cvae.decode(z, shifted)[:, flexion].sum(axis=1) - cvae.decode(z, own)[:, flexion].sum(axis=1)
        out[str(cid)] = float(change.mean())
    return out


def size_sweep_summary(sizes: np.ndarray, mean_mm: np.ndarray, std_mm: np.ndarray) -> dict:
    """Slopes of the mean aperture against the size label inside the training range [0, 1] and
    below it (the grid is balanced, so the slope of the means is the pooled least-squares slope)."""
    sizes, mean_mm = np.asarray(sizes), np.asarray(mean_mm)
    inside = (sizes >= 0.0) & (sizes <= 1.0)
    below = sizes <= 0.0
    return {
        "sizes": sizes.tolist(),
        "mean_mm": mean_mm.tolist(),
        "std_mm": np.asarray(std_mm).tolist(),
        "slope_training_range_mm_per_label": float(np.polyfit(sizes[inside], mean_mm[inside], 1)[0]),
        "slope_below_zero_mm_per_label": float(np.polyfit(sizes[below], mean_mm[below], 1)[0]),
        "label_of_smallest_aperture": float(sizes[np.argmin(mean_mm)]),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--hand", default="icub")
    parser.add_argument("--out", type=Path, default=None, help="default report/<hand>")
    parser.add_argument("--dims", default=None, help="latent dimensions of the reconstruction sweep, e.g. 1,2,3,5,8 (default: 1 to the motor count; --quick: 1,2,3)")
    parser.add_argument("--data", default=None, help="recorded data directory (else $REGRASP_DATA_DIR, else ../shared/data/<hand>)")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS_DIR)
    parser.add_argument("--quick", action="store_true", help="small version: fewer dims, epochs, pairs")
    parser.add_argument("--workers", type=int, default=2, help="processes for the independent evaluations (0 = in this process)")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="run the evaluations on this Ray cluster instead")
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    args.out = args.out or Path("report") / args.hand
    args.out.mkdir(parents=True, exist_ok=True)

    ctx = load_context(args.hand, models_dir=args.models)
    data = load_grasp_data(ctx.hand, resolve_data_dir(ctx.hand.name, args.data))
    quick = args.quick
    if args.dims:
        dims = tuple(int(d) for d in args.dims.split(","))
    else:
        dims = (1, 2, 3) if quick else tuple(range(1, ctx.hand.n_motors + 1))
    epochs = 300 if quick else CvaeConfig.epochs
    gplvm_iters = 30 if quick else GPLVM_MAX_ITERS
    per_configuration = 1 if quick else 5
    n_size_points = 20 if quick else 100
    models_dir = str(args.models)

    # Fig. 4: reconstruction against latent dimension. The slow trainings (GPLVM MLP, then
    # the networks) go first so the pool ends on short tasks.
    sweep = [SweepTask(args.hand, args.data, m, d, epochs, gplvm_iters) for m in SYNERGY_NAMES for d in dims]
    sweep.sort(key=lambda t: (t.model != "gplvm_mlp", t.model not in ("cvae", "vae", "ae"), -t.latent_dim))
    sweep_rows = map_tasks(run_sweep_task, sweep, args.workers, args.ray, "reconstruction sweep")
    _plot_reconstruction(sweep_rows, args.out)

    # Figs. 11-12: fingertip distance against the size label.
    sizes = np.linspace(-1.0, 2.0, 20)
    distances = size_sweep(args.hand, models_dir, n_size_points, sizes)
    _plot_size_sweep(sizes, distances, args.out)

    # Fig. 8: regrasp success in MuJoCo per model x planner.
    pairs = paper_pairs(ctx.hand, data, per_configuration, PAIR_SEED)
    tasks = [
        RegraspTask(args.hand, models_dir, v, k, p.configuration_id, tuple(p.initial_deg), tuple(p.target_deg), args.runs)
        for v in variants(ctx)
        for k, p in enumerate(pairs)
    ]
    results = map_tasks(run_regrasp_task, tasks, args.workers, args.ray, "regrasps in MuJoCo")
    by_variant = defaultdict(list)
    for r in results:
        by_variant[r["variant"]].append(r)
    success = {}
    for label, rows in by_variant.items():
        run_rates = [float(np.mean([r["run_held"][k] for r in rows])) for k in range(args.runs)]
        success[label] = {
            "held_run_rate": sum(r["held_runs"] for r in rows) / sum(r["runs"] for r in rows),
            "all_runs_held": sum(r["held_runs"] == r["runs"] for r in rows) / len(rows),
            "run_rates": run_rates,
            "median_grip_margin_n": float(np.median([r["grip_margin_n"] for r in rows])),
            "median_max_jump_deg": float(np.median([r["max_joint_jump_deg"] for r in rows])),
            "median_start_jump_deg": float(np.median([r.get("start_jump_deg", 0.0) for r in rows])),
            "median_endpoint_error_deg": float(np.median([r.get("endpoint_error_deg", 0.0) for r in rows])),
            "median_aperture_deviation_mm": float(np.median([r["aperture_deviation_mm"] for r in rows])),
            "n_trajectories": len(rows),
            "median_plan_ms": float(np.median([r.get("plan_ms", 0.0) for r in rows])),
        }
        searched = [r for r in rows if r.get("search_scenes")]
        if searched:
            success[label]["search_estimate"] = sum(r["search_held_scenes"] for r in searched) / sum(r["search_scenes"] for r in searched)
    _plot_success({k: v["run_rates"] for k, v in success.items()}, args.out)

    summary = {
        "hand": ctx.hand.name,
        "n_grasps": len(data),
        "n_training": int(np.isin(data.configuration_ids, ctx.hand.training_configuration_ids).sum()),
        "aperture_fingers": [ctx.hand.fingers.thumb, *ctx.hand.fingers.opposing_default],
        "quick": quick,
        "reconstruction": sweep_rows,
        "smoothness": {name: s.info["metrics"].get("smoothness_deg") for name, s in ctx.synergies.items()},
        "reconstruction_2d": {name: s.info["metrics"]["reconstruction_mse_deg2"] for name, s in ctx.synergies.items()},
        "mean_posture_mse_deg2": float(np.mean((data.positions_deg - data.positions_deg.mean(axis=0)) ** 2)),
        "size_sweep": size_sweep_summary(sizes, distances.mean(axis=0), distances.std(axis=0)),
        "flexion_change_deg": flexion_change_by_configuration(ctx, data, ctx.hand.default_size_offset),
        "regrasp": success,
        "pairs": len(pairs),
        "runs": args.runs,
        "displacement_rule": "follows_plan" if ctx.validation_settings.displacement_follows_plan else "fixed",
        "object_width": "resized" if ctx.validation_settings.resize_object_to_grip else "nominal",
        "seconds": round(time.perf_counter() - started, 1),
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    (args.out / "README.md").write_text(render_markdown(summary, ctx))
    print(f"report written to {args.out}/ in {summary['seconds']} s")
    return 0


def render_markdown(summary: dict, ctx) -> str:
    hand_name = summary.get("hand", ctx.hand.name)
    aperture = "-".join(summary.get("aperture_fingers", ["thumb", "index"])).capitalize()
    lines = [
        "# Synergy models and planners compared (paper 000's evaluation)",
        "",
        f"Hand: {hand_name}. Generated by `python -m planner.bench --hand {hand_name}{' --quick' if summary['quick'] else ''}` "
        f"in {summary['seconds']} s on a 2-core machine. Our numbers come first, paper 000's (iCub) beside them where it "
        "gives them.",
        "",
        "## Reconstruction against latent dimension (Fig. 4)",
        "",
        "![reconstruction](fig4_reconstruction.png)",
        "",
        f"MSE (deg²) of decode(encode(x)) on the {summary.get('n_training', 330)} training grasps:",
        "",
    ]
    dims = sorted({r["latent_dim"] for r in summary["reconstruction"]})
    lines.append("| model | " + " | ".join(f"d = {d}" for d in dims) + " |")
    lines.append("|---|" + "---|" * len(dims))
    table = defaultdict(dict)
    for r in summary["reconstruction"]:
        table[r["model"]][r["latent_dim"]] = r["mse_deg2"]
    for model in SYNERGY_NAMES:
        if model in table:
            lines.append(f"| {LABELS[model]} | " + " | ".join(f"{table[model].get(d, float('nan')):.1f}" for d in dims) + " |")
    lines += [
        "",
        f"For scale: predicting the mean posture gives {summary['mean_posture_mse_deg2']:.1f} deg² (all {summary.get('n_grasps', 536)} grasps).",
        "",
        "## Smoothness of the 2-D synergy spaces (Table 2)",
        "",
        "Mean (std) in degrees of ||d(z_a) − d(z_b)|| between neighbouring points of an N × N grid spanning ±1 std of the "
        "training encodings (the paper does not state its grid's extent), pooled over the training conditions. Shipped models.",
        "",
        "| model | recon. MSE (deg²) | N = 5 | N = 15 | N = 25 | paper N = 5 | paper N = 15 | paper N = 25 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for model in SYNERGY_NAMES:
        s = summary["smoothness"].get(model)
        if not s:
            continue
        ours = " | ".join(f"{s[n]['mean']:.1f} ({s[n]['std']:.1f})" for n in ("5", "15", "25"))
        paper = " | ".join(f"{m:.1f} ({sd:.1f})" for m, sd in PAPER_SMOOTHNESS[model])
        lines.append(f"| {LABELS[model]} | {summary['reconstruction_2d'][model]:.1f} | {ours} | {paper} |")
    sw = summary["size_sweep"]
    fc = summary.get("flexion_change_deg", {"?": float("nan")})
    lines += [
        "",
        "## The size label (Figs. 11-12)",
        "",
        "![size sweep](fig11_12_size_sweep.png)",
        "",
        f"{aperture} fingertip distance (Pinocchio) of CVAE grasps decoded from random latent points and shapes, "
        f"20 size labels in [−1, 2]. Inside the training range [0, 1] the mean distance changes by "
        f"{sw['slope_training_range_mm_per_label']:+.1f} mm per unit of size label (paper 000, iCub: almost linear growth). "
        f"Below the training range it changes by {sw['slope_below_zero_mm_per_label']:+.1f} mm per unit; it is smallest "
        f"near label {sw['label_of_smallest_aperture']:.2f} ({min(sw['mean_mm']):.1f} mm; {sw['mean_mm'][0]:.1f} mm at −1). "
        f"Decoded at the default offset ({ctx.hand.default_size_offset:+.2f}) the summed flexion of the decoded training "
        f"grasps rises in {sum(v > 0 for v in fc.values())} of {len(fc)} training configurations (by "
        f"{min(fc.values()):.0f} to {max(fc.values()):.0f} deg)"
        + (
            ": the fingers close further while, below label 0, the aperture grows: the thumb tip passes its opposing "
            "finger, so the aperture is a poor measure of firmness there."
            if sw["slope_below_zero_mm_per_label"] < 0 and all(v > 0 for v in fc.values())
            else "."
        ),
        "",
        "## Regrasp success in MuJoCo (Fig. 8)",
        "",
        "![regrasp success](fig8_regrasp_success.png)",
        "",
        f"{summary['pairs']} paper-protocol pairs (random pairs of recorded grasps per training configuration, seed {PAIR_SEED}), "
        f"10 steps, {summary['runs']} seeded runs each (object pose, mass, friction and actuator gains perturbed), "
        "simulated from the requested initial grasp held in the hand"
        + (
            ", the object resized to what the held and the target grasp grip (the opt-in of README.md). "
            if summary.get("object_width", "nominal") in ("resized", "gripped")
            else ", the object as named, at its nominal size. "
        )
        + "Held run = the strict rule of README.md "
        "(thumb and another finger each pressing >= 0.2 N every 20 ms, at most 10 mm (or 15% of the width) from "
        + (
            "the planned travel (the segment from the settled start towards where the target grasp holds the object), "
            if summary.get("displacement_rule", "fixed") == "follows_plan"
            else "the settled start (the fixed bound), "
        )
        + "at rest at the end, resisting 2 x the weight in six directions). Run spread: the held rate of "
        "each seeded run index on its own (min-max). Max jump includes the first command's move from the held grasp.",
        "",
        "| variant | held runs | run spread | trajectories held in every run | median grip margin (N) | median max jump (deg) | median start jump (deg) | median endpoint error (deg) | median aperture dev. (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, s in summary["regrasp"].items():
        spread = f"{min(s['run_rates']):.0%}-{max(s['run_rates']):.0%}"
        lines.append(
            f"| {label} | {s['held_run_rate']:.1%} | {spread} | {s['all_runs_held']:.1%} | {s['median_grip_margin_n']:.2f} | "
            f"{s['median_max_jump_deg']:.1f} | {s.get('median_start_jump_deg', float('nan')):.1f} | "
            f"{s.get('median_endpoint_error_deg', float('nan')):.1f} | {s['median_aperture_deviation_mm']:.1f} |"
        )
    estimates = {label: s for label, s in summary["regrasp"].items() if "search_estimate" in s}
    if estimates:
        lines += [
            "",
            "SIMULATED searches on perturbed scenes the validation never uses (run indices from 1000 of the pair's seed); its "
            "own estimate (the held rule without the grip-margin ramps, at its planning step, 5 ms by default) beside the validation: "
            + "; ".join(
                f"{label} {s['search_estimate']:.1%} own estimate, {s['held_run_rate']:.1%} validated, median plan {s['median_plan_ms'] / 1e3:.1f} s"
                for label, s in estimates.items()
            ) + ".",
        ]
    lines += [
        "",
        "Paper 000 (real iCub, Fig. 8) gives no table; its text says the CVAE with the size label lowered by 0.5 produced "
        "about twice as many successful regrasps as the CVAE with the original labels, which did not surpass the other models.",
        "",
    ]
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
