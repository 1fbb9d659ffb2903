"""Which demo world and training decide "trained vs random-init" within the demo's 45 s? The
demo's pipeline (:func:`ssda_core.pipelines.demo.run_demo_pipeline`, no recording) at each
candidate size on seeds 1-3, never on seed 0, the one ``make demo`` runs: each candidate's
seconds and its SOT claim (trained minus random-init, paired bootstrap over test tracks) per
seed. A candidate is kept when every seed decides within the time left for start-up, the
report and the recording. Prints one JSON line per run and writes them to ``--out``; ``--table
FILE`` prints the table of docs/investigations.md from such a file (docs/results/demo-size.jsonl).

    .venv/bin/python studies/demo_size.py [--out /tmp/demo-size.jsonl]   (about 12 minutes)
    .venv/bin/python studies/demo_size.py --table docs/results/demo-size.jsonl
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

from ssda_core.pipelines.demo import DemoConfig, run_demo_pipeline

CANDIDATES = {
    "10hz 10x30, 3x20 batches (the 2 Hz demo's size at 10 Hz)": dict(setting="10hz", sequences=10, frames=30),
    "10hz 20x30, 3x20 batches": dict(setting="10hz", sequences=20, frames=30),
    "10hz 15x60, 3x40 batches": dict(setting="10hz", sequences=15, frames=60, batches_per_epoch=40),
    "10hz 20x40, 4x40 batches": dict(setting="10hz", sequences=20, frames=40, epochs=4, batches_per_epoch=40),
    "10hz 20x30, 4x50 batches": dict(setting="10hz", sequences=20, frames=30, epochs=4, batches_per_epoch=50),
    "10hz 20x30, 3x20 batches of 64": dict(setting="10hz", sequences=20, frames=30, batch_size=64),
}
SEEDS = (1, 2, 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/demo-size.jsonl")
    ap.add_argument("--candidates", default=",".join(str(i) for i in range(len(CANDIDATES))),
                    help="indices into CANDIDATES, comma separated")
    ap.add_argument("--table", help="print the markdown table of this results file and stop")
    args = ap.parse_args()
    if args.table:
        print("| candidate | seed | seconds | test tracks | trained - random-init, 95 % interval | decided |")
        print("|---|---|---|---|---|---|")
        for line in open(args.table):
            r = json.loads(line)
            print(f"| {r['candidate']} | {r['seed']} | {r['seconds']:.0f} | {r['sot_tracks']} | "
                  f"{r['effect']:+.2f} [{r['ci'][0]:+.2f}, {r['ci'][1]:+.2f}] | {'yes' if r['decided'] else 'no'} |")
        return
    names = [list(CANDIDATES)[int(i)] for i in args.candidates.split(",")]
    with open(args.out, "a") as log:
        for name in names:
            for seed in SEEDS:
                with tempfile.TemporaryDirectory() as tmp:
                    start = time.perf_counter()
                    r = run_demo_pipeline(tmp, DemoConfig(seed=seed, **CANDIDATES[name]))
                    row = {"candidate": name, "seed": seed, "seconds": round(time.perf_counter() - start, 1),
                           "sot_tracks": r.sot_tracks, "sot_choices": r.sot_choices, "trained": r.sot["trained"],
                           "random_init": r.sot["random-init"], "effect": r.sot_effect.effect,
                           "ci": [r.sot_effect.ci_low, r.sot_effect.ci_high],
                           "decided": bool(r.sot_effect.ci_low > 0 or r.sot_effect.ci_high < 0)}
                print(json.dumps(row), flush=True)
                log.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
