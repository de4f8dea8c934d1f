#!/usr/bin/env python3
"""Mean, min and max over drive seeds of `l2rsi eval` reports (report.json), per map and refiner.

Usage: scripts/summarize_seeds.py [--seeds 1,2,3,4] LABEL=DIR [LABEL=DIR ...] > summary.md
Each DIR holds one sub-folder per seed with a report.json (e.g. var/bench/seeds/li-S/seed-3/,
or gK-seed-N for draw K of a gap map); --seeds reads only those seeds' sub-folders, of every
draw (a folder may hold more seeds than a table is of). DIR may be a glob of seed folders.
Recall@1 and the robustness figures are averaged over seeds; trusted precision and recall are
also pooled over every answer of every seed (the share a fleet would see). "Trusted off the map"
counts, over all seeds, the trusted answers to queries with no submap within the radius (always
wrong; maps smaller than the drives). The longest wrong stretch splits in two: the drive's start
until its first correct answer ("first correct after": nothing to recover from yet) and the
longest stretch after it that ended in a correct answer ("longest recovery": a lock-in).
"""

import argparse
import glob
import json
import os
import statistics
import sys


def fmt(values, scale=100.0, digits=1):
    if not values:
        return "–"
    v = [x * scale for x in values]
    return f"{statistics.mean(v):.{digits}f} ({min(v):.{digits}f}–{max(v):.{digits}f})"


def row_reports(arg, seeds=None):
    """`LABEL=DIR` → (LABEL, [(path, report)]) of DIR's seed folders (only `seeds`' when given);
    exits when there is none. Shared with scripts/wrong_answers.py.

    A drive seed's folder is `seed-N`, or `gK-seed-N` for the same drive on draw K of the map
    (the gap table's realisations, scripts/bench_gap.sh): `seeds` keeps every draw of those
    drives. DIR may also be a glob of seed folders (`…/gap-1/g2-seed-*`: one draw alone)."""
    label, _, folder = arg.partition("=")
    if glob.has_magic(folder):
        paths = sorted(glob.glob(os.path.join(folder, "report.json")))
    elif seeds is None:
        paths = sorted(glob.glob(os.path.join(folder, "*", "report.json")))
    else:
        paths = [
            p
            for s in seeds
            for pattern in (f"seed-{s}", f"g*-seed-{s}")
            for p in sorted(glob.glob(os.path.join(folder, pattern, "report.json")))
        ]
    if not paths:
        sys.exit(f"no report.json under {folder}")
    return label, [(p, json.load(open(p))) for p in paths]


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", help="comma-separated seeds: read only their seed-N sub-folders")
    parser.add_argument("rows", nargs="+", metavar="LABEL=DIR")
    opts = parser.parse_args()
    seeds = [s for s in opts.seeds.split(",") if s] if opts.seeds else None
    print("| map | refiner | seeds | R@1 % mean (min–max) | longest wrong stretch m | first correct after m | longest recovery m | trusted precision % | trusted recall % | pooled trusted precision / recall % | R@30 % | R@1 reachable % | trusted off the map |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for arg in opts.rows:
        label, loaded = row_reports(arg, seeds)
        reports = [rep for _, rep in loaded]
        for refiner in [r["refiner"] for r in reports[0]["results"]]:
            rows = [next(x for x in rep["results"] if x["refiner"] == refiner) for rep in reports]
            r1 = [next(a["recall"] for a in row["recall"] if a["n"] == 1) for row in rows]
            r30 = [next((a["recall"] for a in row["recall"] if a["n"] == 30), None) for row in rows]
            r1_reach = [next((a["recall"] for a in row.get("recall_reachable", []) if a["n"] == 1), None) for row in rows]
            rob = [row.get("robustness", {}) for row in rows]
            wrong = [b.get("longest_wrong_m", 0.0) for b in rob]
            # A drive never correct has no first; one that never recovered has no recovery (0 m).
            first = [b["first_correct_m"] for b in rob if b.get("first_correct_m") is not None]
            recovery = [b.get("max_recovery_m") or 0.0 for b in rob]
            prec = [b["trusted_precision"] for b in rob if b.get("trusted_precision") is not None]
            rec = [b["trusted_recall"] for b in rob if b.get("trusted_recall") is not None]
            trusted = sum(b.get("trusted", 0) for b in rob)
            good = sum(b.get("trusted_correct", 0) for b in rob)
            correct = sum(b.get("correct", 0) for b in rob)
            off_map = sum(
                1 for rep in reports for q in rep.get("per_query", []) if not q["reachable"] and q["trusted"].get(refiner)
            )
            pooled = (
                f"{100 * good / trusted:.2f} / {100 * good / correct:.1f}" if trusted and correct else "–"
            )
            print(
                f"| {label} | {refiner} | {len(rows)} | {fmt(r1)} | {fmt(wrong, 1.0, 0)} | {fmt(first, 1.0, 0)} "
                f"| {fmt(recovery, 1.0, 0)} | {fmt(prec)} | {fmt(rec)} | {pooled} "
                f"| {fmt([v for v in r30 if v is not None])} | {fmt([v for v in r1_reach if v is not None])} | {off_map} |"
            )


if __name__ == "__main__":
    main()
