#!/usr/bin/env python3
"""Replays trust rules offline over `l2rsi eval` reports and prints pooled precision and recall.

Usage: scripts/trust_sweep.py [--refiner stpe] [--rule U:R:S[:M[:F[:D]]] ...] LABEL=GLOB ...
Each GLOB matches report.json files (e.g. 'var/bench/seeds/l2rsi-cnn-v3-int8/li-S/seed-[1-4]/report.json').
A rule trusts an answer when the evidence (STPE used queries as the rule counts them, PF age)
is ≥ U, the top score is ≥ R × the best rival's (no rival: clear) and, for the STPE refiners, the estimate's spread is
≤ S (`trust_min_used`, `trust_min_ratio`, `trust_max_spread`), and, when M is 1 (the default),
the density's mode lies on the map (`trust_mode_on_map`; reports made before it was recorded
replay with M = 0), and the current query's top similarity is ≥ F
(`trust_min_similarity`, default 0.7; older reports replay with −1), and the answer of
`trust_stable_queries` queries back, shifted by the track, lies within D m of this one
(`trust_stable_m`, default 30; −1 turns the check off; only the report's own
`trust_stable_queries` can be replayed, older reports replay with −1). Without --rule a grid
around the defaults is swept. Every report's own rule
(its `params`) is replayed first and must reproduce the report's `trusted` flags exactly, or the
script stops: that is the check that the replay is the rule the service runs.

Precision: share of trusted answers that are correct (Recall@1 within 30 m); recall: share of
correct answers that are trusted. Pooled over every answer of every report, per label and over
all labels; the worst label's precision is shown too (the cities are the hard rows).
"""

import argparse
import glob
import itertools
import json
import sys


def trusted(q, refiner, u, ratio, max_spread, mode_check=1, min_sim=0.7, max_drift=30.0):
    margin = q["trust_margin"][refiner]
    spread = q["trust_spread"][refiner]
    on_map = q.get("trust_mode_on_map", {}).get(refiner)
    sim = q.get("top_similarity")
    drift = q.get("trust_answer_drift_m", {}).get(refiner)
    return (
        q["trust_evidence"][refiner] >= u
        and (margin is None or margin >= ratio)
        and (spread is None or spread <= max_spread)
        and not (mode_check and on_map is False)
        and (sim if sim is not None else -1.0) >= min_sim
        and (max_drift < 0 or (drift is not None and drift <= max_drift))
    )


def load(groups, refiner):
    out = {}
    for label, pattern in groups:
        paths = sorted(glob.glob(pattern))
        if not paths:
            sys.exit(f"trust_sweep: no report matches {pattern}")
        rows = []
        for p in paths:
            rep = json.load(open(p))
            qs = rep["per_query"]
            if not qs or "trust_spread" not in qs[0] or refiner not in qs[0]["trust_spread"]:
                sys.exit(f"trust_sweep: {p} has no {refiner} trust_spread (made before l2rsi eval wrote it)")
            pr = rep["params"]
            stable = pr.get("trust_stable_m", -1.0) if pr.get("trust_stable_queries", 0) > 0 else -1.0
            own = (pr["trust_min_used"], pr["trust_min_ratio"], pr["trust_max_spread"], int(pr.get("trust_mode_on_map", False)), pr.get("trust_min_similarity", -1.0), stable)
            for q in qs:
                # A zero top score is never trusted and has no margin either: the only case the
                # replay cannot see, so it is refused rather than guessed.
                if trusted(q, refiner, *own) != q["trusted"][refiner]:
                    sys.exit(f"trust_sweep: {p} query {q['seq']}: the replayed rule {own} disagrees with the report")
                rows.append((q, q["first_correct"][refiner] == 1))
        out[label] = rows
    return out


def score(rows, refiner, rule):
    t = c = tc = 0
    for q, correct in rows:
        tr = trusted(q, refiner, *rule)
        t += tr
        c += correct
        tc += tr and correct
    return t, c, tc


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--refiner", default="stpe")
    ap.add_argument("--rule", action="append", default=[], help="U:R:S")
    ap.add_argument("groups", nargs="+", metavar="LABEL=GLOB")
    a = ap.parse_args()
    groups = [g.partition("=")[::2] for g in a.groups]
    data = load(groups, a.refiner)
    if a.rule:
        rules = [tuple(float(x) for x in r.split(":")) for r in a.rule]
        rules = [r + (1, 0.7, 30.0)[len(r) - 3 :] for r in rules]  # M, F and D default to the shipped rule
    else:
        rules = list(itertools.product([5, 8, 10], [1.4, 1.5, 1.6, 1.7], [0.96, 0.97, 1.1], [1], [0.7], [-1.0, 25.0, 30.0, 40.0]))
    labels = [g[0] for g in groups]
    print("| U | ratio | spread | mode on map | min similarity | stable within (m) | precision % | recall % | worst row precision % | " + " | ".join(labels) + " |")
    print("|" + "---:|" * (9 + len(labels)))
    for rule in rules:
        per = {lb: score(data[lb], a.refiner, rule) for lb in labels}
        t = sum(x[0] for x in per.values())
        c = sum(x[1] for x in per.values())
        tc = sum(x[2] for x in per.values())
        prec = {lb: (x[2] / x[0] if x[0] else float("nan")) for lb, x in per.items()}
        worst = min(prec.values())
        cells = " | ".join(f"{100 * prec[lb]:.2f} / {100 * per[lb][2] / max(per[lb][1], 1):.1f}" for lb in labels)
        u, ratio, max_spread, mode_check, min_sim, max_drift = rule
        print(f"| {u:g} | {ratio:g} | {max_spread:g} | {'yes' if mode_check else 'no'} | {min_sim:g} | {max_drift:g} | {100 * tc / max(t, 1):.2f} | {100 * tc / max(c, 1):.1f} | {100 * worst:.2f} | {cells} |")


if __name__ == "__main__":
    main()
