#!/usr/bin/env python3
"""Worst-case server CPU and wall time per route, within the configured limits.

Starts `l2rsi serve` (a SQLite file, a generated 600 m city as map `city`, an all-scope key),
sends each worst-case request RUNS times and prints, per case, the median server CPU time (from
/proc/PID/stat, utime + stime) and wall time, and the server's peak RSS at the end. Standard
library only.

Usage: scripts/bench_worst_case.py [--bin target/release/l2rsi] [--runs 3]
"""

import argparse
import base64
import http.client
import json
import os
import random
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
import zlib

TICKS = os.sysconf("SC_CLK_TCK")


def png_gray(side, rng):
    """An 8-bit grayscale PNG of random class indices 0..4 (incompressible: the most decoding work)."""
    raw = bytearray()
    for _ in range(side):
        raw.append(0)
        raw.extend(rng.randrange(5) for _ in range(side))

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(raw), 6)) + chunk(b"IEND", b"")


def kitti(points, rng):
    """A KITTI .bin (x, y, z, intensity float32) of `points` points within 40 m, and its .label (road 40 / building 50)."""
    xyz = bytearray()
    labels = bytearray()
    for _ in range(points):
        xyz += struct.pack("<ffff", rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-2, 10), 0.5)
        labels += struct.pack("<I", rng.choice((40, 50, 70)))
    return bytes(xyz), bytes(labels)


def multipart(parts):
    boundary = "l2rsiBoundary7e3"
    out = bytearray()
    for name, filename, data in parts:
        out += f"--{boundary}\r\ncontent-disposition: form-data; name=\"{name}\"".encode()
        if filename:
            out += f"; filename=\"{filename}\"".encode()
        out += b"\r\n\r\n" + (data if isinstance(data, bytes) else data.encode()) + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return f"multipart/form-data; boundary={boundary}", bytes(out)


def cpu_s(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def peak_rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default="target/release/l2rsi")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    os.chdir(root)
    work = tempfile.mkdtemp(prefix="l2rsi-worst-")
    cfg = os.path.join(work, "config.toml")
    with open(cfg, "w") as f:
        f.write(f'[server]\nbind = "127.0.0.1:0"\n[database]\nurl = "sqlite://{work}/l2rsi.db"\n'
                f'[index]\ncache_dir = "{work}/index"\n[auth]\nrequests_per_s = 0\n')
    env = dict(os.environ, L2RSI_LOG="warn")
    l2 = [args.bin, "--config", cfg]
    subprocess.run(l2 + ["bench", "synthetic-map", "--width-m", "600", "--height-m", "600", "--out", f"{work}/city.tif"],
                   check=True, env=env, stdout=subprocess.DEVNULL)
    subprocess.run(l2 + ["map", "import", f"{work}/city.tif", "--name", "city"], check=True, env=env,
                   stdout=subprocess.DEVNULL)
    key = subprocess.run(l2 + ["key", "create", "--name", "bench", "--scope", "admin,query,read"], check=True,
                         env=env, capture_output=True, text=True).stdout.strip()
    server = subprocess.Popen(l2 + ["serve", "--addr-file", f"{work}/addr"], env=env, stderr=subprocess.DEVNULL)
    try:
        for _ in range(600):
            if os.path.exists(f"{work}/addr") and open(f"{work}/addr").read():
                break
            time.sleep(0.1)
        host, port = open(f"{work}/addr").read().split(":")
        auth = {"authorization": f"Bearer {key}"}

        def request(method, path, body=None, ctype=None):
            conn = http.client.HTTPConnection(host, int(port), timeout=120)
            headers = dict(auth)
            if ctype:
                headers["content-type"] = ctype
            conn.request(method, path, body=body, headers=headers)
            r = conn.getresponse()
            data = r.read()
            conn.close()
            return r.status, data

        rng = random.Random(7)
        print("making payloads …", file=sys.stderr)
        big_png = png_gray(2048, rng)
        pngs_512 = [png_gray(512, rng) for _ in range(64)]
        cloud_2m = kitti(2_000_000, rng)
        cloud_1m6 = kitti(1_600_000, rng)

        def session():
            s, b = request("POST", "/v1/sessions", json.dumps({"map": "city"}), "application/json")
            assert s == 201, b
            return json.loads(b)["id"]

        def q(seq, png):
            return {"seq": seq, "yaw": 0.4, "odom": {"x": seq * 5.0, "y": 0.0, "yaw": 0.0},
                    "bev_png_base64": base64.b64encode(png).decode()}

        dens_id = session()
        for seq in range(20):
            s, b = request("POST", f"/v1/sessions/{dens_id}/queries",
                           json.dumps({"queries": [q(seq, pngs_512[seq])]}), "application/json")
            assert s == 200, b
        bounds = json.loads(request("GET", "/v1/maps/city")[1])["bounds"]
        e0, n0 = bounds["min_e"], bounds["min_n"]

        def case_localize_png():
            return "POST", "/v1/maps/city/localize", json.dumps(
                {"image_png_base64": base64.b64encode(big_png).decode(), "yaw": 0.4}), "application/json"

        def case_localize_cloud():
            ct, body = multipart([("query", None, '{"yaw": 0.4, "format": "kitti"}'), ("cloud", "c.bin", cloud_2m[0]),
                                  ("labels", "c.label", cloud_2m[1])])
            return "POST", "/v1/maps/city/localize", body, ct

        def case_bev():
            ct, body = multipart([("query", None, '{"yaw": 0.4, "format": "kitti"}'), ("cloud", "c.bin", cloud_2m[0]),
                                  ("labels", "c.label", cloud_2m[1])])
            return "POST", "/v1/bev", body, ct

        def case_batch_2048():
            sid = session()
            return "POST", f"/v1/sessions/{sid}/queries", json.dumps({"queries": [q(i, big_png) for i in range(4)]}), \
                "application/json"

        def case_batch_512():
            sid = session()
            return "POST", f"/v1/sessions/{sid}/queries", json.dumps({"queries": [q(i, pngs_512[i]) for i in range(64)]}), \
                "application/json"

        def case_batch_clouds():
            sid = session()
            items = [{"seq": i, "yaw": 0.4, "odom": {"x": i * 5.0, "y": 0.0, "yaw": 0.0}, "cloud_part": f"c{i}",
                      "labels_part": f"l{i}", "format": "kitti"} for i in range(2)]
            parts = [("queries", None, json.dumps({"queries": items}))]
            for i in range(2):
                parts += [(f"c{i}", "c.bin", cloud_1m6[0]), (f"l{i}", "c.label", cloud_1m6[1])]
            ct, body = multipart(parts)
            return "POST", f"/v1/sessions/{sid}/queries", body, ct

        def case_density():
            return "GET", f"/v1/sessions/{dens_id}/density?bbox={e0},{n0},{e0 + 5120},{n0 + 5120}&cell_m=10", None, None

        cases = [
            ("localize: one 2048² PNG (JSON, 5.6 MB)", case_localize_png),
            ("localize: one KITTI cloud of 2 M points (40 MB)", case_localize_cloud),
            ("bev: one KITTI cloud of 2 M points", case_bev),
            ("session batch: 4 × 2048² PNGs (16 Mpx)", case_batch_2048),
            ("session batch: 64 × 512² PNGs (16 Mpx)", case_batch_512),
            ("session batch: 2 KITTI clouds of 1.6 M points (64 MB)", case_batch_clouds),
            ("density: 512 × 512 cells, 20-query STPE window", case_density),
        ]
        pid = server.pid
        print(f"| request | status | server CPU (median of {args.runs}) | wall (median) |")
        print("|---|---:|---:|---:|")
        for name, make in cases:
            cpus, walls, status = [], [], None
            for _ in range(args.runs):
                method, path, body, ct = make()
                c0, t0 = cpu_s(pid), time.monotonic()
                status, data = request(method, path, body, ct)
                walls.append(time.monotonic() - t0)
                time.sleep(0.05)  # let the server's threads settle before reading its CPU time
                cpus.append(cpu_s(pid) - c0)
                if status >= 400:
                    print(f"  {name}: {status} {data[:200]!r}", file=sys.stderr)
            print(f"| {name} | {status} | {statistics.median(cpus) * 1e3:.0f} ms | "
                  f"{statistics.median(walls) * 1e3:.0f} ms |")
        print(f"\nserver peak RSS over the run: {peak_rss_mb(pid):.0f} MB")
    finally:
        server.terminate()
        server.wait()
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
