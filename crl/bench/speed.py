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


# The paper's networks at 128 px and batch 2048 need more than 24 GiB in fp32 on a CPU (the Linux OOM killer ended
# that cell on the development machine): `full` includes it, for machines with the memory; `cpu` leaves it out.
TOO_BIG_FOR_24_GIB = {("paper", 2048, 128)}


def grid(kind: str) -> list[tuple[str, int, int]]:
    if kind == "small":
        return [(net, 256, 48) for net in NETWORKS]
    full = list(itertools.product(NETWORKS, (256, 2048), (48, 128)))
    if kind == "cpu":
        return [cell for cell in full if cell not in TOO_BIG_FOR_24_GIB]
    if kind != "full":
        from crl.config import ConfigError

        raise ConfigError(f"bench.grid: expected full, cpu or small, got {kind!r}")
    return full


def run_speed_suite(overrides: list[str], steps: int, warmup: int, action_dim: int, kind: str = "full") -> list[dict]:
    from crl.bench import require_stable_crl, run_step
    from crl.config import load_config

    require_stable_crl(load_config(list(overrides)), "speed")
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
        print_table([row], header=n == 0)  # each cell as it completes: a cell that runs out of memory loses no other
        elapsed = time.time() - started
        eta = elapsed / (n + 1) * (len(cells) - n - 1)
        print(f"[{n + 1}/{len(cells)}] {net} batch {batch} {size}px done, ETA {eta / 60:.1f} min", flush=True)
    print_table(rows)
    return rows


def print_table(rows: list[dict], header: bool = True) -> None:
    columns = ("| networks | batch | px | perf | full loop ms/step | transitions/s | bare eager ms/step | "
               "bare / full | outside the step | fast loop vs fp32 bare |")
    if header:
        print("\n" + columns)
        print("|" + " --- |" * (columns.count("|") - 1))
    for row in rows:
        for perf in ("fp32", "fast"):
            r = row[perf]
            speedup = f"{row['fast_over_fp32_reference']:.2f}x" if perf == "fast" else ""
            print(f"| {row['networks']} | {row['batch']} | {row['image']} | {perf} | {r['full_ms']:.1f} | "
                  f"{row['batch'] / r['full_ms'] * 1000:.0f} | {r['reference_ms']:.1f} | "
                  f"{r['reference_ms'] / r['full_ms']:.2f} | {100 * r['outside_share']:.1f}% | {speedup} |", flush=True)


PIECES = [
    ("fp32 (the authors' setting)", []),
    ("+ bf16 autocast", ["trainer.precision=bf16-mixed"]),
    ("+ shared encodings", ["perf.share_encodings=true"]),
    ("+ channels_last", ["perf.channels_last=true"]),
    ("+ torch.compile", ["perf.compile=true"]),
    ("+ foreach Adam", ["perf.adam=foreach"]),
    ("+ fused Adam", ["perf.adam=fused"]),
    ("1 intra-op thread", ["perf.threads=1"]),
    ("1 DataLoader worker", ["data.num_workers=1"]),
    ("perf=fast", ["perf=fast"]),
]


def run_pieces_suite(overrides: list[str], steps: int, warmup: int, action_dim: int, rounds: int = 3) -> list[dict]:
    """Each piece of the fast path alone on top of perf=fp32, then all of them (perf=fast), at one configuration.

    Runs of the same configuration differ by about 10% on these machines, more than some pieces change, so each
    piece is timed in `rounds` A/B rounds against perf=fp32 (baseline, then piece, in one process) and reported as
    the median of its per-round speed-ups."""
    from crl.bench import require_stable_crl, run_step
    from crl.config import load_config

    baseline_cfg = load_config(["perf=fp32", *overrides])
    require_stable_crl(baseline_cfg, "pieces")
    rows = []
    for name, extra in PIECES[1:]:
        base = [] if extra == ["perf=fast"] else ["perf=fp32"]
        cfg = load_config([*base, *overrides, *extra])
        pairs = [(run_step(baseline_cfg, steps, warmup, action_dim), run_step(cfg, steps, warmup, action_dim))
                 for _ in range(rounds)]
        speedups = sorted(b["full_ms"] / p["full_ms"] for b, p in pairs)
        ref_speedups = sorted(b["reference_ms"] / p["reference_ms"] for b, p in pairs)
        row = {"piece": name, "overrides": extra, "speedup": speedups[len(speedups) // 2],
               "speedups": speedups, "fp32_ms": sorted(b["full_ms"] for b, _ in pairs)[rounds // 2],
               "ms": sorted(p["full_ms"] for _, p in pairs)[rounds // 2],
               "reference_speedup": ref_speedups[len(ref_speedups) // 2],
               "outside_share": pairs[-1][1]["outside_share"]}
        rows.append(row)
        print(f"{name}: {row['ms']:.1f} ms/step against {row['fp32_ms']:.1f} for perf=fp32: "
              f"{row['speedup']:.2f}x (rounds: {', '.join(f'{x:.2f}' for x in speedups)})", flush=True)
    print("\n| piece | overrides | ms/step | perf=fp32 ms/step | speed-up (median of rounds) | rounds | "
          "bare eager speed-up |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['piece']} | `{' '.join(r['overrides'])}` | {r['ms']:.1f} | {r['fp32_ms']:.1f} | "
              f"{r['speedup']:.2f}x | {', '.join(f'{x:.2f}' for x in r['speedups'])} | "
              f"{r['reference_speedup']:.2f}x |")
    return rows
