#!/usr/bin/env python3
"""Where a refiner's wrong answers are, over drive seeds of `l2rsi eval` reports (report.json).

Usage: scripts/wrong_answers.py [--refiner stpe-recover] [--seeds 1,2,3,4] LABEL=DIR [LABEL=DIR ...] > table.md
Each DIR holds one sub-folder per seed with a report.json (as for scripts/summarize_seeds.py, and
--seeds likewise reads only those seeds' sub-folders).
A wrong answer (rank 1 farther than the recall radius from the truth) is counted once, in the
first of: *off the map* (no submap within the radius: no answer can be right, so Recall@1 of
all queries is at most the reachable share, the "ceiling"), *before the first correct answer*
(the drive's start, before any fix), *later* (a wrong stretch after the first correct answer).
Shares are of all queries of the row, pooled over its seeds.

Two figures say how much of a long wrong stretch the queries themselves did not see: *unseen* is
the longest run of queries whose own candidates (the `none` ranking) hold nothing within the
radius, measured as the longest wrong stretch is (from the run's first query to the next one
after it, along the truth's path); *unseen at the start* the longest such run that begins before
the refiner's first correct answer, where no fix exists yet to carry the vehicle through it (only
the window's older queries could). Both in metres, the longest over the row's seeds; "–" when
the reports hold no `none` answers.
"""

import argparse
import math
import sys

from summarize_seeds import row_reports


def unseen_runs(queries):
    """(length m, first index) of each run of queries whose `none` ranking holds nothing within
    the radius, measured along the truth's path like the eval's wrong stretches."""
    dist = [0.0]
    for a, b in zip(queries, queries[1:]):
        dist.append(dist[-1] + math.dist(a["truth"], b["truth"]))
    runs, i = [], 0
    while i < len(queries):
        if queries[i]["first_correct"]["none"] is not None:
            i += 1
            continue
        start = i
        while i < len(queries) and queries[i]["first_correct"]["none"] is None:
            i += 1
        end = dist[i] if i < len(queries) else dist[-1]
        runs.append((end - dist[start], start))
    return runs


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--refiner", default="stpe-recover")
    parser.add_argument("--seeds", help="comma-separated seeds: read only their seed-N sub-folders")
    parser.add_argument("rows", nargs="+", metavar="LABEL=DIR")
    opts = parser.parse_args()
    seeds = [s for s in opts.seeds.split(",") if s] if opts.seeds else None
    print(
        f"| map ({opts.refiner}) | seeds | queries | wrong % | off the map % | before the first correct % | later % "
        "| ceiling % | unseen m | unseen at the start m |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for arg in opts.rows:
        label, loaded = row_reports(arg, seeds)
        n = off = start = later = unreachable = 0
        unseen = unseen_start = None
        for path, report in loaded:
            queries = report["per_query"]
            if not queries or opts.refiner not in queries[0]["first_correct"]:
                sys.exit(f"{path}: no answers of refiner {opts.refiner!r}")
            correct = [q["first_correct"][opts.refiner] == 1 for q in queries]
            first = correct.index(True) if True in correct else len(queries)
            for i, (q, ok) in enumerate(zip(queries, correct)):
                unreachable += not q["reachable"]
                if ok:
                    continue
                if not q["reachable"]:
                    off += 1
                elif i < first:
                    start += 1
                else:
                    later += 1
            n += len(queries)
            if "none" in queries[0]["first_correct"]:
                runs = unseen_runs(queries)
                unseen = max([unseen or 0.0] + [m for m, _ in runs])
                unseen_start = max([unseen_start or 0.0] + [m for m, i in runs if i < first])
        pct = lambda k: f"{100 * k / n:.1f}"
        metres = lambda m: "–" if m is None else f"{m:.0f}"
        print(
            f"| {label} | {len(loaded)} | {n} | {pct(off + start + later)} | {pct(off)} | {pct(start)} | {pct(later)} "
            f"| {pct(n - unreachable)} | {metres(unseen)} | {metres(unseen_start)} |"
        )


if __name__ == "__main__":
    main()
