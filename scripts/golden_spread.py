"""How far the golden configurations' logged scalars move under other CPU dispatches, against how far small
real changes move them: the measurement behind tests/test_golden.py's tolerance.

Each golden run (both scripts, the four methods) is repeated with the CPU dispatch pinned by environment
variables, and with small changes of one hyperparameter, and compared with the committed record. Per case it
prints the share of the test's tolerance used, max |a - b| / max(RTOL * max(|a|, |b|), ATOL) over every logged
value (at most 1: the test passes), and the tag where that maximum is. A dispatch must stay below 1 and a
change must exceed it.

    python scripts/golden_spread.py [--scripts continuous procgen] [--methods gae bae rad drac] [--jobs 2]
                                    [--json OUT.json] [--reuse OUT.json]

--reuse compares the scalars a run with --json saved (with the record it was compared with) under the test's
tolerance of today, without running.
"""

import json
import os
import sys
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
from test_golden import ATOL, CONFIGS, METHODS, RECORD, RTOL, logged_scalars  # noqa: E402

# A CPU can be pinned below its own ISA, not above it. ATEN_CPU_CAPABILITY also sets torch.compile's
# generated code; =default is left out, as that code then fails to build (torch 2.13).
DISPATCHES = {
    "native": {},
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"},
    "mkl-compatible": {"MKL_CBWR": "COMPATIBLE"},
    "mkl-sse4_2": {"MKL_ENABLE_INSTRUCTIONS": "SSE4_2"},
    "onednn-sse41": {"ONEDNN_MAX_CPU_ISA": "SSE41"},
    "all-low": {"MKL_CBWR": "COMPATIBLE", "MKL_ENABLE_INSTRUCTIONS": "SSE4_2", "ONEDNN_MAX_CPU_ISA": "SSE41"},
}
DEFAULTS = {  # the scripts' defaults of the changed flags
    "continuous": {"clip-coef": 0.2, "learning-rate": 3e-4, "vf-coef": 0.5, "ent-coef": 0.0, "drac-coef": 0.1},
    "procgen": {"clip-coef": 0.2, "learning-rate": 5e-4, "vf-coef": 0.5, "ent-coef": 0.01, "drac-coef": 0.1},
}


def changes(name, method):
    """{label: extra flags}: clip 0.2 -> 0.21 and each nonzero coefficient or rate +1%."""
    out = {"clip-coef 0.2 -> 0.21": ["--clip-coef", "0.21"]}
    for flag, value in DEFAULTS[name].items():
        if flag != "clip-coef" and value != 0 and (flag != "drac-coef" or method == "drac"):
            out[f"{flag} +1%"] = [f"--{flag}", repr(value * 1.01)]
    return out


def tolerance_used(recorded, logged):
    """{tag: max |a - b| / max(RTOL max(|a|, |b|), ATOL)} over the tags of the record (inf: steps differ)."""
    used = {}
    for tag, old in recorded.items():
        new = logged.get(tag, [])
        if [s for s, _ in old] != [s for s, _ in new]:
            used[tag] = float("inf")
            continue
        used[tag] = max(abs(a - b) / max(RTOL * max(abs(a), abs(b)), ATOL) for (_, a), (_, b) in zip(old, new))
    return used


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--scripts", nargs="+", default=sorted(CONFIGS), choices=sorted(CONFIGS), help="golden configurations"
    )
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="methods to run")
    p.add_argument(
        "--dispatches", nargs="+", default=list(DISPATCHES), choices=list(DISPATCHES), help="CPU dispatches to pin"
    )
    p.add_argument("--no-changes", action="store_true", help="measure the dispatches only")
    p.add_argument("--jobs", type=int, default=2, help="runs at a time (each uses one thread)")
    p.add_argument(
        "--json", help="also write every case's record, logged scalars and tolerance used per tag to this file"
    )
    p.add_argument("--reuse", help="compare the logged scalars of a --json file instead of running")
    args = p.parse_args()
    with open(RECORD) as f:
        record = json.load(f)

    cases = []  # (script name, method, dispatch, change, extra flags)
    for name in args.scripts:
        for method in args.methods:
            cases += [(name, method, dispatch, "none", []) for dispatch in args.dispatches]
            if not args.no_changes:
                cases += [(name, method, "native", c, extra) for c, extra in changes(name, method).items()]

    def run(case):
        name, method, dispatch, change, extra = case
        script, flags = CONFIGS[name]
        return case, record[name][method], logged_scalars(script, flags + extra, method, env=DISPATCHES[dispatch])

    print(f"RTOL {RTOL:g}, ATOL {ATOL:g}; share of the tolerance used (<= 1 passes), and where")
    if args.reuse:
        with open(args.reuse) as f:
            saved = json.load(f)
        results = [
            ((r["script"], r["method"], r["dispatch"], r["change"]), r["recorded"], r["logged"])
            for r in saved
            if r["script"] in args.scripts and r["method"] in args.methods
        ]
    else:
        with ThreadPoolExecutor(args.jobs) as pool:
            results = pool.map(run, cases)
    rows = []
    for (name, method, dispatch, change, *_), recorded, logged in results:
        used = tolerance_used(recorded, logged)
        top = max(used, key=used.get)
        rows.append(
            {"script": name, "method": method, "dispatch": dispatch, "change": change, "used": used}
            | {"recorded": recorded, "logged": logged}
        )
        print(f"{name:10s} {method:4s} {dispatch:14s} {change:22s} {used[top]:9.3g}  {top}", flush=True)

    same = [max(r["used"].values()) for r in rows if r["change"] == "none"]
    moved = [max(r["used"].values()) for r in rows if r["change"] != "none"]
    if same:
        print(f"dispatches: at most {max(same):.3g} of the tolerance ({sum(u <= 1 for u in same)}/{len(same)} pass)")
    if moved:
        print(f"changes: at least {min(moved):.3g} of the tolerance ({sum(u > 1 for u in moved)}/{len(moved)} fail)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
