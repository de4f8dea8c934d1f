"""A small made-up town as OpenStreetMap XML, for `l2rsi sim world` (test data for
scripts/clients.sh; no download): an irregular street lattice (shared nodes at crossings, so
the drive can turn), a curved main road, buildings in most blocks, parks with trees.

Usage: python town_osm.py OUT.osm [--seed N] [--size-m M]   (standard library only)
"""

import argparse
import math
import random

LAT0, LON0 = 47.10, 9.52  # somewhere in UTM zone 32N


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--size-m", type=float, default=700.0)
    a = ap.parse_args()
    rnd = random.Random(a.seed)
    size = a.size_m
    m_lat = 1.0 / 111_320.0
    m_lon = 1.0 / (111_320.0 * math.cos(math.radians(LAT0)))
    nodes, ways = [], []

    def node(e, n, tags=()):
        nodes.append((len(nodes) + 1, LAT0 + n * m_lat, LON0 + e * m_lon, tags))
        return len(nodes)

    def way(refs, tags):
        ways.append((len(ways) + 1, refs, tags))

    # Irregular lattice: column and row spacings of 60-140 m, every crossing jittered.
    def spacings():
        xs, x = [0.0], 0.0
        while x < size - 60:
            x += rnd.uniform(60, 140)
            xs.append(min(x, size))
        return xs

    xs, ys = spacings(), spacings()
    grid = [[None] * len(ys) for _ in xs]
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            jx = 0 if i in (0, len(xs) - 1) else rnd.uniform(-15, 15)
            jy = 0 if j in (0, len(ys) - 1) else rnd.uniform(-15, 15)
            grid[i][j] = (x + jx, y + jy, node(x + jx, y + jy))
    kinds = ["residential", "residential", "residential", "tertiary", "secondary"]

    def street(refs):
        # A street of the lattice, with a few segments left out (dead ends, T-crossings).
        run = [refs[0]]
        kind = rnd.choice(kinds)
        for r in refs[1:]:
            if rnd.random() < 0.12 and len(run) > 1:
                way(run, [("highway", kind), ("name", f"Street {len(ways)}")])
                run = [r]
            elif rnd.random() < 0.12:
                run = [r]
            else:
                run.append(r)
        if len(run) > 1:
            way(run, [("highway", kind), ("name", f"Street {len(ways)}")])

    for i in range(len(xs)):
        street([grid[i][j][2] for j in range(len(ys))])
    for j in range(len(ys)):
        street([grid[i][j][2] for i in range(len(xs))])
    # A curved main road from the south-west to the north-east corner, joining the lattice
    # at its corners.
    pts = [grid[0][0][2]]
    for k in range(1, 20):
        t = k / 20
        e = t * size + 60 * math.sin(t * math.pi * 2)
        n = t * size - 60 * math.sin(t * math.pi * 2)
        pts.append(node(e, n))
    pts.append(grid[-1][-1][2])
    way(pts, [("highway", "primary"), ("name", "Main Road"), ("lanes", "4")])

    def rect(cx, cy, w, h, ang, tags):
        c, s = math.cos(ang), math.sin(ang)
        refs = [
            node(cx + dx * c - dy * s, cy + dx * s + dy * c)
            for dx, dy in ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))
        ]
        way(refs + refs[:1], tags)

    # Blocks: a park (with trees), or buildings of random sizes set back from the streets.
    for i in range(len(xs) - 1):
        for j in range(len(ys) - 1):
            (x0, y0, _), (x1, y1, _) = grid[i][j], grid[i + 1][j + 1]
            w, h = x1 - x0, y1 - y0
            if w < 40 or h < 40:
                continue
            r = rnd.random()
            if r < 0.15:
                rect((x0 + x1) / 2, (y0 + y1) / 2, w - 24, h - 24, 0.0, [("leisure", "park")])
                for _ in range(rnd.randint(4, 12)):
                    node(rnd.uniform(x0 + 15, x1 - 15), rnd.uniform(y0 + 15, y1 - 15), [("natural", "tree")])
                continue
            if r < 0.25:
                rect((x0 + x1) / 2, (y0 + y1) / 2, w - 30, h - 30, rnd.uniform(-0.1, 0.1),
                     [("building", "commercial"), ("building:levels", str(rnd.randint(2, 6)))])
                continue
            way_tags = [("landuse", "residential")]
            rect((x0 + x1) / 2, (y0 + y1) / 2, w - 14, h - 14, 0.0, way_tags)
            for _ in range(rnd.randint(2, 7)):
                bw, bh = rnd.uniform(8, min(28, w / 2 - 12)), rnd.uniform(8, min(24, h / 2 - 12))
                if bw < 8 or bh < 8:
                    continue
                cx = rnd.uniform(x0 + 12 + bw / 2, x1 - 12 - bw / 2)
                cy = rnd.uniform(y0 + 12 + bh / 2, y1 - 12 - bh / 2)
                rect(cx, cy, bw, bh, rnd.uniform(-0.2, 0.2), [("building", rnd.choice(["house", "apartments", "yes"]))])

    with open(a.out, "w", encoding="utf-8") as f:
        f.write('<?xml version="1.0" encoding="UTF-8"?>\n<osm version="0.6" generator="l2rsi clients test town">\n')
        f.write(
            f' <bounds minlat="{LAT0 - 20 * m_lat:.7f}" minlon="{LON0 - 20 * m_lon:.7f}" '
            f'maxlat="{LAT0 + (size + 20) * m_lat:.7f}" maxlon="{LON0 + (size + 20) * m_lon:.7f}"/>\n'
        )
        for nid, lat, lon, tags in nodes:
            if tags:
                f.write(f' <node id="{nid}" lat="{lat:.7f}" lon="{lon:.7f}">\n')
                for k, v in tags:
                    f.write(f'  <tag k="{k}" v="{v}"/>\n')
                f.write(" </node>\n")
            else:
                f.write(f' <node id="{nid}" lat="{lat:.7f}" lon="{lon:.7f}"/>\n')
        for wid, refs, tags in ways:
            f.write(f' <way id="{wid}">\n')
            for r in refs:
                f.write(f'  <nd ref="{r}"/>\n')
            for k, v in tags:
                f.write(f'  <tag k="{k}" v="{v}"/>\n')
            f.write(" </way>\n")
        f.write("</osm>\n")
    print(f"town: {len(nodes)} nodes, {len(ways)} ways, {size:.0f} m square, seed {a.seed}")


if __name__ == "__main__":
    main()
