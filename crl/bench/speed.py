"""`python -m crl.bench suite=speed`: the speed table of docs/performance.md.

For perf=fp32 and perf=fast, the default experiment's networks and the paper's ((1024, 4) MLPs), batch 256 and
2048, 48 and 128 pixels, it times the full training loop (b) and the bare eager reference step (a) at the same
precision, all in one process, and prints ms/step, transitions/s, (a)/(b) (the loop's speed relative to the
reference: above 1 the loop is faster), fast/fp32 (the fast loop's speed relative to the fp32 reference) and the
share of each step spent outside the module's step (data, Lightning).
"""

from __future__ import annotations

import itertools
import time

NETWORKS = {"default": [], "paper": ["algo.mlp_width=1024", "algo.mlp_depth=4"]}


def grid(kind: str) -> list[tuple[str, int, int]]:
    if kind == "small":
        return [(net, 256, 48) for net in NETWORKS]
    if kind != "full":
        from crl.config import ConfigError

        raise ConfigError(f"bench.grid: expected full or small, got {kind!r}")
    return list(itertools.product(NETWORKS, (256, 2048), (48, 128)))


def run_speed_suite(overrides: list[str], steps: int, warmup: int, action_dim: int, kind: str = "full") -> list[dict]:
    from crl.bench import run_step
    from crl.config import load_config

    rows = []
    cells = grid(kind)
    started = time.time()
    for n, (net, batch, size) in enumerate(cells):
        # big steps take seconds each: fewer of them still average over several
        cell_steps, cell_warmup = (steps, warmup) if batch <= 256 else (max(3, steps // 4), max(2, warmup // 2))
        row = {"networks": net, "batch": batch, "image": size}
        for perf in ("fp32", "fast"):
            cfg = load_config([f"perf={perf}", *NETWORKS[net], f"data.batch_size={batch}", f"task.image_size={size}",
                               *overrides])
            result = run_step(cfg, cell_steps, cell_warmup, action_dim)
            row[perf] = result
        row["fast_over_fp32_reference"] = row["fp32"]["reference_ms"] / row["fast"]["full_ms"]
        rows.append(row)
        elapsed = time.time() - started
        eta = elapsed / (n + 1) * (len(cells) - n - 1)
        print(f"[{n + 1}/{len(cells)}] {net} batch {batch} {size}px done, ETA {eta / 60:.1f} min", flush=True)
    print_table(rows)
    return rows


def print_table(rows: list[dict]) -> None:
    header = ("| networks | batch | px | perf | full loop ms/step | transitions/s | bare eager ms/step | "
              "bare / full | outside the step | fast loop vs fp32 bare |")
    print("\n" + header)
    print("|" + " --- |" * (header.count("|") - 1))
    for row in rows:
        for perf in ("fp32", "fast"):
            r = row[perf]
            speedup = f"{row['fast_over_fp32_reference']:.2f}x" if perf == "fast" else ""
            print(f"| {row['networks']} | {row['batch']} | {row['image']} | {perf} | {r['full_ms']:.1f} | "
                  f"{row['batch'] / r['full_ms'] * 1000:.0f} | {r['reference_ms']:.1f} | "
                  f"{r['reference_ms'] / r['full_ms']:.2f} | {100 * r['outside_share']:.1f}% | {speedup} |")
