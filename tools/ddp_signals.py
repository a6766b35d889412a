"""Signal every process of a two-rank CPU DDP training run, as a terminal's Ctrl-C or a queue's SIGTERM to the job
does, and report how each run ended: its exit status, the seconds from the signal to the last process's exit, and
`interrupted.ckpt`'s step. A run with a process left 120 s after the signal counts as a hang (then SIGKILLed).

    python tools/ddp_signals.py SIGINT --tries 8
    python tools/ddp_signals.py SIGINT --twice 0.3 --tries 8     # Ctrl-C, and again 0.3 s later
    python tools/ddp_signals.py SIGINT --main-only --tries 5     # `kill -INT <main pid>`: rank 0 alone

Each run is `crl.train experiment=smoke` on two gloo processes in its own temporary folder, signalled once its
`metrics.csv` has three rows (docs/reliability.md)."""
import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

TRAIN = ["-m", "crl.train", "experiment=smoke", "trainer.max_steps=1000000", "trainer.val_every=1000000",
         "trainer.accelerator=cpu", "trainer.devices=2", "trainer.strategy=ddp", "eval.workers=1", "logger=none"]
HANG_AFTER_S = 120


def _group_alive(run: subprocess.Popen) -> bool:
    """Whether any process of the run's group is left (the main one reaped first: a zombie would count)."""
    run.poll()
    try:
        os.killpg(run.pid, 0)
        return True
    except ProcessLookupError:
        return False


def one_run(signum: int, twice: float | None, wait_s: float, work: Path, main_only: bool = False) -> dict:
    run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=work))
    with open(run_dir / "log.txt", "w") as log:
        # its own process group, with SIGINT's default disposition whoever started this script
        run = subprocess.Popen([sys.executable, *TRAIN, f"run_dir={run_dir}"], stdout=log, stderr=subprocess.STDOUT,
                               start_new_session=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 600
    while time.time() < deadline and run.poll() is None:
        metrics = list(run_dir.rglob("metrics.csv"))
        if metrics and len(metrics[0].read_text().splitlines()) >= 4:
            break
        time.sleep(0.5)
    send = run.send_signal if main_only else (lambda signum: os.killpg(run.pid, signum))
    time.sleep(wait_s)
    send(signum)
    sent = time.time()
    if twice is not None:
        time.sleep(twice)
        send(signum)
    while _group_alive(run) and time.time() - sent < HANG_AFTER_S:
        time.sleep(0.1)
    ended, hung = time.time(), _group_alive(run)
    if hung:  # what was left, and where it was
        print(subprocess.run(["ps", "-o", "pid,ppid,stat,wchan:20,args", "-g", str(run.pid)], capture_output=True,
                             text=True).stdout, (run_dir / "log.txt").read_text()[-3000:], sep="\n", flush=True)
        os.killpg(run.pid, signal.SIGKILL)
    status = run.wait()
    interrupted = list(run_dir.rglob("interrupted.ckpt"))
    step = torch.load(interrupted[0], map_location="cpu", weights_only=True)["global_step"] if interrupted else None
    return {"outcome": "hang" if hung else "exit", "status": status, "seconds": round(ended - sent, 1),
            "interrupted_step": step}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("signal", choices=["SIGINT", "SIGTERM"])
    parser.add_argument("--tries", type=int, default=8)
    parser.add_argument("--twice", type=float, default=None, metavar="S",
                        help="send the signal again S seconds after the first")
    parser.add_argument("--main-only", action="store_true",
                        help="signal the main process (rank 0) alone, not every process of the run")
    args = parser.parse_args(argv)
    signum = getattr(signal, args.signal)
    outcomes = []
    with tempfile.TemporaryDirectory(prefix="ddp-signals-") as work:
        for i in range(args.tries):
            # the signal lands at different points of a step from one try to the next
            outcome = one_run(signum, args.twice, wait_s=(i % 3) * 0.37, work=Path(work), main_only=args.main_only)
            print(f"try {i}: {outcome}", flush=True)
            outcomes.append(outcome)
    hangs = sum(o["outcome"] == "hang" for o in outcomes)
    print(f"{args.signal}{' to rank 0 alone' if args.main_only else ''}"
          f"{'' if args.twice is None else f' twice, {args.twice} s apart'}: {args.tries} tries, "
          f"{hangs} hangs; exit statuses {[o['status'] for o in outcomes]}; "
          f"interrupted.ckpt steps {[o['interrupted_step'] for o in outcomes]}")
    return 1 if hangs else 0


if __name__ == "__main__":
    sys.exit(main())
