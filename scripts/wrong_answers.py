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

Two figures say how much of a long wrong stretch the queries themselves did not see, as
`l2rsi eval` reports them: *unseen* is the longest run of queries whose own first 30 candidates
(what `none` ranks) hold nothing within the radius (`unseen.longest_m`), measured as the longest
wrong stretch is; *unseen at the start* the longest such run that begins before the refiner's
first correct answer, where no fix exists yet to carry the vehicle through it (only the
window's older queries could; `robustness.unseen_at_start_m`). Both in metres, the longest over
the row's seeds; "–" for reports made before `l2rsi eval` gave them.
"""

import argparse
import sys

from summarize_seeds import row_reports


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
            robustness = next(r["robustness"] for r in report["results"] if r["refiner"] == opts.refiner)
            if "unseen" in report:
                unseen = max(unseen or 0.0, report["unseen"]["longest_m"])
                unseen_start = max(unseen_start or 0.0, robustness["unseen_at_start_m"])
        pct = lambda k: f"{100 * k / n:.1f}"
        metres = lambda m: "–" if m is None else f"{m:.0f}"
        print(
            f"| {label} | {len(loaded)} | {n} | {pct(off + start + later)} | {pct(off)} | {pct(start)} | {pct(later)} "
            f"| {pct(n - unreachable)} | {metres(unseen)} | {metres(unseen_start)} |"
        )


if __name__ == "__main__":
    main()
