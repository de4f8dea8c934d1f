#!/usr/bin/env python3
"""Where a refiner's wrong answers are, over drive seeds of `l2rsi eval` reports (report.json).

Usage: scripts/wrong_answers.py [--refiner stpe-recover] LABEL=DIR [LABEL=DIR ...] > table.md
Each DIR holds one sub-folder per seed with a report.json (as for scripts/summarize_seeds.py).
A wrong answer (rank 1 farther than the recall radius from the truth) is counted once, in the
first of: *off the map* (no submap within the radius: no answer can be right, so Recall@1 of
all queries is at most the reachable share, the "ceiling"), *before the first correct answer*
(the drive's start, before any fix), *later* (a wrong stretch after the first correct answer).
Shares are of all queries of the row, pooled over its seeds.
"""

import argparse
import sys

from summarize_seeds import row_reports


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--refiner", default="stpe-recover")
    parser.add_argument("rows", nargs="+", metavar="LABEL=DIR")
    opts = parser.parse_args()
    print(f"| map ({opts.refiner}) | seeds | queries | wrong % | off the map % | before the first correct % | later % | ceiling % |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for arg in opts.rows:
        label, loaded = row_reports(arg)
        n = off = start = later = unreachable = 0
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
        pct = lambda k: f"{100 * k / n:.1f}"
        print(
            f"| {label} | {len(loaded)} | {n} | {pct(off + start + later)} | {pct(off)} | {pct(start)} | {pct(later)} "
            f"| {pct(n - unreachable)} |"
        )


if __name__ == "__main__":
    main()
