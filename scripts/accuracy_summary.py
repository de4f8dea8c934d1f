#!/usr/bin/env python3
"""Summarises the `l2rsi eval` reports of scripts/bench_accuracy.sh into one Markdown page.

Usage: scripts/accuracy_summary.py REPORT_DIR   (reads REPORT_DIR/*/report.json, timings.tsv)
"""
import json
import pathlib
import sys

ORDER = ["li-S", "li-M", "li-L", "li-G", "porto", "monaco", "munich"]


def pct(v):
    return "–" if v is None else f"{100 * v:.1f}"


def recall(result, n, key="recall"):
    for r in result[key]:
        if r["n"] == n:
            return r["recall"]
    return None


def main(root):
    root = pathlib.Path(root)
    reports = {}
    for p in sorted(root.glob("*/report.json")):
        reports[p.parent.name] = json.loads(p.read_text())
    names = [n for n in ORDER if n in reports] + [n for n in reports if n not in ORDER]
    if not names:
        sys.exit(f"no */report.json under {root}")
    first = reports[names[0]]
    out = [f"# Accuracy benchmark — {first['model']}", ""]
    out.append(f"Model `{first['model']}` (sha256 `{first['model_sha256'][:12]}…`); recall radius "
               f"{first['recall_radius_m']:.0f} m; produced by `scripts/bench_accuracy.sh` (seed {first['seed']}).")
    out.append("")
    out.append("| database | submaps | queries | unreachable | refiner | R@1 | R@5 | R@10 | R@30 |")
    out.append("|---|---:|---:|---:|---|---:|---:|---:|---:|")
    for name in names:
        r = reports[name]
        for res in r["results"]:
            out.append(
                f"| {name} | {r['map']['submaps']} | {r['queries']} | {r['unreachable']} | {res['refiner']} | "
                + " | ".join(pct(recall(res, n)) for n in (1, 5, 10, 30))
                + " |"
            )
    out.append("")
    out.append("Per-stage time per query (median ms; this machine, 2 cores):")
    out.append("")
    out.append("| database | BEV | embedding | search | refine none | refine pf | refine stpe |")
    out.append("|---|---:|---:|---:|---:|---:|---:|")
    for name in names:
        t = reports[name]["times"]
        ref = t["refine"]
        out.append(
            f"| {name} | {t['bev']['median_ms']:.2f} | {t['embed']['median_ms']:.2f} | {t['search']['median_ms']:.2f} | "
            + " | ".join(f"{ref[k]['median_ms']:.3f}" if k in ref else "–" for k in ("none", "pf", "stpe"))
            + " |"
        )
    for name in names:
        noise = reports[name].get("noise")
        if not noise:
            continue
        out.append("")
        out.append(f"Motion-model noise on {name} (Recall@1 %, mean of {noise['runs']} runs; extra uniform noise "
                   f"per odometry increment, translation {noise['translation_per_axis']}):")
        out.append("")
        out.append("| refiner | ε_yaw | ε_xy | R@1 | runs |")
        out.append("|---|---:|---:|---:|---|")
        for c in noise["cells"]:
            runs = ", ".join(pct(v) for v in c["runs"])
            out.append(f"| {c['refiner']} | ±{c['yaw_deg']:g}° | ±{c['xy_m']:g} m | {pct(c['recall_at_1'])} | {runs} |")
    timings = root / "timings.tsv"
    if timings.exists():
        out.append("")
        out.append("Wall time and peak memory of each step (one run each):")
        out.append("")
        out.append("| step | wall | peak RSS |")
        out.append("|---|---:|---:|")
        seen = {}
        for line in timings.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) == 3:
                seen[parts[0]] = parts
        for label, wall, rss in seen.values():
            out.append(f"| {label} | {wall} | {rss} |")
    sbs = sorted((root / "side_by_side").glob("*.png")) if (root / "side_by_side").exists() else []
    if sbs:
        out.append("")
        out.append("Satellite submap (left) beside the LiDAR BEV (right) at the same test-drive positions:")
        out.append("")
        out.extend(f"![{p.stem}](side_by_side/{p.name})" for p in sbs)
    print("\n".join(out))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
