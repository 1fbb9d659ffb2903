"""The demo as ``make demo`` runs it after set-up: the whole ``ssda-viz demo`` process, its
disk, and whether its summary decides an effect, against the in-run baseline of simulating
the demo's world alone (``ssda-viz simulate``, the same sequences, frames and seed).

    .venv/bin/python bench/bench_demo.py [--precision auto|fp32|bf16]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ssda_core.pipelines import DemoConfig


def cli(*args: str) -> tuple[float, subprocess.CompletedProcess]:
    start = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", "from apps.cli import main; main()", *args], capture_output=True, text=True,
                       check=True)
    return time.perf_counter() - start, r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--precision", default="auto")
    args = ap.parse_args()
    cfg = DemoConfig()
    with tempfile.TemporaryDirectory() as tmp:
        base, _ = cli("simulate", "--out", f"{tmp}/world", "--sequences", str(cfg.sequences), "--frames", str(cfg.frames),
                      "--seed", str(cfg.seed))
        seconds, r = cli("demo", "--out", f"{tmp}/demo", "--precision", args.precision, "--json")
        disk = sum(p.stat().st_size for p in Path(tmp, "demo").rglob("*") if p.is_file())
    numbers = json.loads(r.stdout)
    sot = numbers["trained_minus_random_init"]
    print(f"demo defaults: {cfg.sequences} sequences x {cfg.frames} frames at {cfg.setting}, seed {cfg.seed}; "
          f"embedding on {numbers['compute']}")
    print(f"baseline, simulate the demo's world (whole sweeps): {base:5.1f} s  1.00x")
    print(f"ssda-viz demo, whole process:                       {seconds:5.1f} s  {seconds / base:.2f}x  (bar: 45 s)")
    print(f"disk of its output: {disk / 1e6:.0f} MB (bar: 300 MB)")
    print(f"trained minus random-init: {sot['effect']:+.2f} [{sot['ci_low']:+.2f}, {sot['ci_high']:+.2f}] "
          f"({'decided' if sot['ci_low'] > 0 or sot['ci_high'] < 0 else 'not decided'})")


if __name__ == "__main__":
    main()
