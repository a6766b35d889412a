"""How closely each run fitted its own training batches against its held-out ones, from its metrics.csv and
eval.json: the actor's BC loss (-log pi(a | s, g)) and the critic's binary accuracy, on training batches (the mean
of the last `--last` logged values) and at the last validation, beside the run's final success. A large gap
between training and held-out BC means the actor memorised its training episodes. Used for the paper-sized-dataset
diagnosis in docs/results.md:

    python tools/fit_gap.py runs/a runs/b ...
"""
import argparse
import json
from pathlib import Path

import numpy as np

from crl.plots import read_metrics


def last_values(metrics: dict[str, list[tuple[int, float]]], key: str, count: int) -> float:
    values = [v for _, v in metrics.get(key, [])][-count:]
    return float(np.mean(values)) if values else float("nan")


def report(run: Path, count: int) -> str:
    metrics = read_metrics(run / "metrics.csv")
    train_bc, val_bc = last_values(metrics, "train/actor/bc_loss", count), last_values(metrics, "val/actor/bc_loss", 1)
    train_acc = last_values(metrics, "train/critic/binary_accuracy", count)
    val_acc = last_values(metrics, "val/critic/binary_accuracy", 1)
    evaluation = run / "eval.json"
    evaluated = json.loads(evaluation.read_text()) if evaluation.is_file() else {}
    step, success = evaluated.get("step", "?"), evaluated.get("success_rate", float("nan"))
    return (f"{run.name}: step {step}; BC train {train_bc:.2f}, held-out {val_bc:.2f}, gap {val_bc - train_bc:+.2f}; "
            f"binary acc. train {train_acc:.3f}, held-out {val_acc:.3f}; success {success:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders")
    parser.add_argument("--last", type=int, default=10, help="training logs averaged (one every trainer.log_every)")
    args = parser.parse_args()
    for run in args.runs:
        print(report(run, args.last))


if __name__ == "__main__":
    main()
