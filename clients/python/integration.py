"""End-to-end run of the Python client generated from openapi/openapi.yaml (scripts/clients.sh)
against a running `l2rsi serve`: every request goes through the generated client; this script
only makes test data (an ASCII PCD from a KITTI cloud) and checks the answers.

Two generated packages are used (clients/variant.py says why): `l2rsi_client` from the document
as it is, and `l2rsi_client_alt` from its variant with the second media types, for the GeoJSON
and PNG answers only (openapi-python-client 0.29.1 reads one media type per answer).

Usage: python integration.py --url URL --key SECRET --map NAME --drive DRIVE_DIR --bev-dir DIR
       --work DIR --import-tif GEOTIFF
with target/clients/python on PYTHONPATH. Exits 1 at the first failed step.
"""

import argparse
import base64
import json
import math
import sys
import time
from io import BytesIO
from pathlib import Path

import httpx  # for httpx.Timeout only: every request goes through the generated client

import l2rsi_client as main_client
import l2rsi_client_alt as alt_client
from l2rsi_client.api.keys import create_key, list_keys, revoke_key
from l2rsi_client.api.localize import localize, render_bev
from l2rsi_client.api.maps import get_job, import_map, list_jobs, list_maps
from l2rsi_client.api.service import get_version
from l2rsi_client.api.sessions import create_session, delete_session, get_session, get_session_density, post_queries
from l2rsi_client.models import (
    BevForm,
    CloudParams,
    CreateKey,
    CreatedKey,
    CreateSession,
    DensityGrid,
    ImportForm,
    ImportJob,
    ImportRequest,
    JobList,
    JobState,
    KeyList,
    LocalizeForm,
    LocalizeJson,
    LocalizeResult,
    MapList,
    OdomIn,
    QueryBatch,
    QueryBatchForm,
    QueryBatchResult,
    QueryItem,
    Refiner,
    RefineParams,
    Scope,
    SessionInfo,
    TruthIn,
    VersionInfo,
)
from l2rsi_client.types import UNSET, File
from l2rsi_client_alt.api.localize import localize as localize_geo
from l2rsi_client_alt.api.sessions import get_session as get_session_geo
from l2rsi_client_alt.api.sessions import get_session_density as get_session_density_png
from l2rsi_client_alt.api.sessions import post_queries as post_queries_geo
from l2rsi_client_alt.models import EstimateFeatureCollection, LocalizeFeatureCollection, SessionFeatureCollection
from l2rsi_client_alt.models import CloudParams as AltCloudParams
from l2rsi_client_alt.models import LocalizeForm as AltLocalizeForm
from l2rsi_client_alt.models import OdomIn as AltOdomIn
from l2rsi_client_alt.models import QueryBatch as AltQueryBatch
from l2rsi_client_alt.models import QueryBatchForm as AltQueryBatchForm
from l2rsi_client_alt.models import QueryItem as AltQueryItem
from l2rsi_client_alt.models import TruthIn as AltTruthIn
from l2rsi_client_alt.types import File as AltFile

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
BATCH = 5


class Failed(Exception):
    pass


def log(msg):
    print(msg, flush=True)


def expect(response, status, kind, what):
    """The generated client's answer, checked: its status and the model it was parsed into."""
    if response.status_code != status or not isinstance(response.parsed, kind):
        body = response.content[:300].decode("utf-8", "replace")
        raise Failed(f"{what}: expected {status} {kind.__name__}, got {int(response.status_code)}: {body}")
    return response.parsed


def distance(e, n, truth):
    return math.hypot(e - truth["x"], n - truth["y"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--map", required=True)
    ap.add_argument("--drive", required=True, type=Path)
    ap.add_argument("--bev-dir", required=True, type=Path)
    ap.add_argument("--work", required=True, type=Path)
    ap.add_argument("--import-tif", required=True, type=Path)
    ap.add_argument("--pcd", required=True, type=Path, help="the KITTI cloud of query 4·BATCH as a PCD")
    args = ap.parse_args()

    timeout = httpx.Timeout(120.0)
    client = main_client.AuthenticatedClient(base_url=args.url, token=args.key, timeout=timeout)
    # The variant client, for the second media types: GeoJSON answers (asked for by Accept) and
    # the PNG density (asked for by `format=png`).
    geo = alt_client.AuthenticatedClient(
        base_url=args.url, token=args.key, timeout=timeout, headers={"Accept": "application/geo+json"}
    )
    alt = alt_client.AuthenticatedClient(base_url=args.url, token=args.key, timeout=timeout)
    drive = json.loads((args.drive / "drive.json").read_text())
    queries = drive["queries"]
    if len(queries) < 8 * BATCH:
        raise Failed(f"the drive has {len(queries)} queries, {8 * BATCH} needed")
    queries = queries[: 8 * BATCH]
    read = lambda rel: (args.drive / rel).read_bytes()  # noqa: E731
    bev = lambda q: (args.bev_dir / f"{q['seq']:06}.png").read_bytes()  # noqa: E731
    started = time.monotonic()

    # Service and maps.
    v = expect(get_version.sync_detailed(client=client), 200, VersionInfo, "getVersion")
    log(f"getVersion: service {v.service}, model {v.model.name}, schema {v.schema_version}")
    maps = expect(list_maps.sync_detailed(client=client), 200, MapList, "listMaps")
    names = [m.name for m in maps.maps]
    log(f"listMaps: {', '.join(f'{m.name} ({m.submap_count} submaps, EPSG {m.epsg})' for m in maps.maps)}")
    if args.map not in names:
        raise Failed(f"listMaps: no map {args.map!r} in {names}")

    # A map imported through the API: the upload starts a job, polled until it succeeds.
    job = expect(
        import_map.sync_detailed(
            client=client,
            body=ImportForm(
                import_=ImportRequest(name="city-api"),
                raster=File(payload=BytesIO(args.import_tif.read_bytes()), file_name=args.import_tif.name),
            ),
        ),
        202,
        ImportJob,
        "importMap",
    )
    log(f"importMap: job {job.id} for map {job.map_} {job.state.value} ({job.phase})")
    deadline = time.monotonic() + 120
    while job.state in (JobState.QUEUED, JobState.RUNNING):
        if time.monotonic() > deadline:
            raise Failed(f"getJob: job {job.id} still {job.state.value} after 120 s")
        time.sleep(0.2)
        job = expect(get_job.sync_detailed(job.id, client=client), 200, ImportJob, "getJob")
    if job.state != JobState.SUCCEEDED:
        raise Failed(f"getJob: job {job.id} {job.state.value}: {job.error}")
    jobs = expect(list_jobs.sync_detailed(client=client), 200, JobList, "listJobs")
    if job.id not in [j.id for j in jobs.jobs]:
        raise Failed("listJobs: the import job is not listed")
    maps = expect(list_maps.sync_detailed(client=client), 200, MapList, "listMaps")
    imported = [m for m in maps.maps if m.name == "city-api"]
    if not imported or imported[0].submap_count == 0:
        raise Failed(f"listMaps after the import: {[(m.name, m.submap_count) for m in maps.maps]}")
    log(
        f"getJob: {job.state.value}, {job.done}/{job.total} submaps embedded; listJobs: {len(jobs.jobs)} job(s); "
        f"listMaps: {', '.join(f'{m.name} ({m.submap_count})' for m in maps.maps)}"
    )
    if job.done != imported[0].submap_count:
        log(f"note: the succeeded job reports {job.done} submaps embedded, the map has {imported[0].submap_count}")

    # Single localisations: a BEV PNG as JSON and as multipart, a KITTI cloud, a PCD cloud.
    q0, qc = queries[0], queries[4 * BATCH]
    r = expect(
        localize.sync_detailed(
            args.map,
            client=client,
            body=LocalizeJson(image_png_base64=base64.b64encode(bev(q0)).decode(), yaw=q0["mag_yaw"], top_n=5),
        ),
        200,
        LocalizeResult,
        "localize (JSON)",
    )
    top = r.candidates[0]
    log(
        f"localize JSON BEV: {len(r.candidates)} candidates, top-1 submap {top.submap} at "
        f"{distance(top.easting, top.northing, q0['truth']):.1f} m from the truth "
        f"(embed {r.timings.embed_ms:.1f} ms)"
    )
    r = expect(
        localize.sync_detailed(
            args.map,
            client=client,
            body=LocalizeForm(
                query=CloudParams(yaw=q0["mag_yaw"], top_n=5),
                image=File(payload=BytesIO(bev(q0)), file_name="bev.png", mime_type="image/png"),
            ),
        ),
        200,
        LocalizeResult,
        "localize (multipart image)",
    )
    log(f"localize multipart BEV: top-1 at {distance(r.candidates[0].easting, r.candidates[0].northing, q0['truth']):.1f} m")
    g = expect(
        localize_geo.sync_detailed(
            args.map,
            client=geo,
            body=AltLocalizeForm(
                query=AltCloudParams(yaw=q0["mag_yaw"], top_n=5),
                image=AltFile(payload=BytesIO(bev(q0)), file_name="bev.png", mime_type="image/png"),
            ),
        ),
        200,
        LocalizeFeatureCollection,
        "localize (GeoJSON)",
    )
    if g.type_ != "FeatureCollection" or len(g.features) != 5 or g.features[0].properties.submap != r.candidates[0].submap:
        raise Failed(f"localize (GeoJSON): {g.type_} of {len(g.features)} features disagrees with the JSON answer")
    lon, lat = g.features[0].geometry.coordinates
    log(f"localize GeoJSON: FeatureCollection of {len(g.features)}, top-1 at lon {lon:.6f} lat {lat:.6f}")
    cloud, labels = read(qc["cloud"]), read(qc["labels"])
    r = expect(
        localize.sync_detailed(
            args.map,
            client=client,
            body=LocalizeForm(
                query=CloudParams(yaw=qc["mag_yaw"], top_n=5, format_="kitti"),
                cloud=File(payload=BytesIO(cloud), file_name="submap.bin"),
                labels=File(payload=BytesIO(labels), file_name="submap.label"),
            ),
        ),
        200,
        LocalizeResult,
        "localize (KITTI cloud)",
    )
    log(
        f"localize KITTI cloud ({len(cloud) // 16} points): top-1 at "
        f"{distance(r.candidates[0].easting, r.candidates[0].northing, qc['truth']):.1f} m (bev {r.timings.bev_ms:.1f} ms)"
    )
    # The same submap as a PCD, written by `l2rsi cloud convert` (as the README does).
    pcd = args.pcd.read_bytes()
    r = expect(
        localize.sync_detailed(
            args.map,
            client=client,
            body=LocalizeForm(
                query=CloudParams(yaw=qc["mag_yaw"], top_n=5, label_field="label"),
                cloud=File(payload=BytesIO(pcd), file_name="submap.pcd"),
            ),
        ),
        200,
        LocalizeResult,
        "localize (PCD cloud)",
    )
    log(
        f"localize PCD cloud ({len(pcd)} bytes, binary): top-1 at "
        f"{distance(r.candidates[0].easting, r.candidates[0].northing, qc['truth']):.1f} m"
    )

    # A north-up BEV of a cloud, as a PNG.
    resp = render_bev.sync_detailed(
        client=client,
        body=BevForm(
            cloud=File(payload=BytesIO(cloud), file_name="submap.bin"),
            labels=File(payload=BytesIO(labels), file_name="submap.label"),
            query=CloudParams(yaw=qc["mag_yaw"]),
        ),
        render="color",
    )
    png = expect(resp, 200, File, "renderBev").payload.read()
    if not png.startswith(PNG_MAGIC) or resp.headers.get("content-type") != "image/png":
        raise Failed(f"renderBev: not a PNG ({resp.headers.get('content-type')}, {png[:8]!r})")
    log(f"renderBev: {len(png)} byte PNG; {resp.headers.get('x-l2rsi-bev-stats')}")

    # An STPE session along the drive: 4 batches of JSON BEVs, then 4 of multipart KITTI clouds.
    s = expect(
        create_session.sync_detailed(
            client=client, body=CreateSession(map_=args.map, refiner=Refiner.STPE, params=RefineParams(k=30))
        ),
        201,
        SessionInfo,
        "createSession",
    )
    sid = s.id
    log(f"createSession: {sid} ({s.refiner.value}, window {s.params.window_len} queries, K {s.params.k})")

    def item(q, cls=QueryItem, odom=OdomIn, truth=TruthIn, **extra):
        o = q["odom"]
        return cls(
            seq=q["seq"],
            timestamp=q["timestamp_s"],
            yaw=q["mag_yaw"],
            odom=odom(x=o["x"], y=o["y"], yaw=o["yaw"]),
            truth=truth(easting=q["truth"]["x"], northing=q["truth"]["y"]),
            **extra,
        )

    answers = []
    for b in range(8):
        batch = queries[b * BATCH : (b + 1) * BATCH]
        if b < 4:
            body = QueryBatch(
                queries=[item(q, bev_png_base64=base64.b64encode(bev(q)).decode()) for q in batch]
            )
            how = "JSON BEVs"
        else:
            body = QueryBatchForm(
                queries=QueryBatch(
                    queries=[
                        item(q, cloud_part=f"c{q['seq']}", labels_part=f"l{q['seq']}", format_="kitti") for q in batch
                    ]
                )
            )
            for q in batch:
                body[f"c{q['seq']}"] = File(payload=BytesIO(read(q["cloud"])), file_name=f"c{q['seq']}.bin")
                body[f"l{q['seq']}"] = File(payload=BytesIO(read(q["labels"])), file_name=f"l{q['seq']}.label")
            how = "multipart KITTI clouds"
        res = expect(post_queries.sync_detailed(sid, client=client, body=body), 200, QueryBatchResult, "postQueries")
        if [x.seq for x in res.results] != [q["seq"] for q in batch]:
            raise Failed(f"postQueries: answers for {[x.seq for x in res.results]}, sent {[q['seq'] for q in batch]}")
        answers += res.results
        last = res.results[-1]
        err = f"{last.error_m:.1f} m" if isinstance(last.error_m, float) else "none yet"
        log(
            f"postQueries batch {b + 1}/8 ({how}, seq {batch[0]['seq']}-{batch[-1]['seq']}): "
            f"estimate error {err}, trusted {last.trusted}, used {last.used_queries}/{last.window_queries}"
        )

    # The last batch again, answered as GeoJSON: stored answers, marked replayed.
    batch = queries[7 * BATCH :]
    body = AltQueryBatchForm(
        queries=AltQueryBatch(
            queries=[
                item(
                    q, AltQueryItem, AltOdomIn, AltTruthIn,
                    cloud_part=f"c{q['seq']}", labels_part=f"l{q['seq']}", format_="kitti",
                )
                for q in batch
            ]
        )
    )
    for q in batch:
        body[f"c{q['seq']}"] = AltFile(payload=BytesIO(read(q["cloud"])), file_name=f"c{q['seq']}.bin")
        body[f"l{q['seq']}"] = AltFile(payload=BytesIO(read(q["labels"])), file_name=f"l{q['seq']}.label")
    fc = expect(
        post_queries_geo.sync_detailed(sid, client=geo, body=body), 200, EstimateFeatureCollection, "postQueries (GeoJSON)"
    )
    with_estimate = [a for a in answers[7 * BATCH :] if not isinstance(a.estimate, type(UNSET)) and a.estimate]
    if (
        fc.type_ != "FeatureCollection"
        or len(fc.features) != len(with_estimate)
        or not all(f.properties.replayed for f in fc.features)
        or any(abs(f.properties.easting - a.estimate.easting) > 1e-6 for f, a in zip(fc.features, with_estimate))
    ):
        raise Failed("postQueries (GeoJSON): the re-sent batch's FeatureCollection disagrees with the stored answers")
    log(f"postQueries GeoJSON (last batch re-sent): {len(fc.features)} replayed estimate features, same as stored")

    # The session, its track and its density.
    info = expect(get_session.sync_detailed(sid, client=client, track=True), 200, SessionInfo, "getSession")
    if info.query_count != 8 * BATCH or info.last_seq != queries[-1]["seq"]:
        raise Failed(f"getSession: {info.query_count} queries, last seq {info.last_seq}")
    track = info.track if isinstance(info.track, list) else []
    if len(track) == 0:
        raise Failed("getSession: no track with track=true")
    est = info.last.estimate
    truth = queries[-1]["truth"]
    final_err = distance(est.easting, est.northing, truth)
    log(
        f"getSession: {info.query_count} queries, track of {len(track)} points, final estimate "
        f"({est.easting:.1f}, {est.northing:.1f}) σ {est.sigma_major_m:.1f} m, {final_err:.1f} m from the truth, "
        f"trusted {info.last.trusted}"
    )
    # The same session as GeoJSON: the last estimate (a Point) and the track placed at it (a LineString).
    fc = expect(
        get_session_geo.sync_detailed(sid, client=geo, track=True), 200, SessionFeatureCollection, "getSession (GeoJSON)"
    )
    kinds = [f.geometry.type_ for f in fc.features]
    if fc.type_ != "FeatureCollection" or kinds != ["Point", "LineString"]:
        raise Failed(f"getSession (GeoJSON): {fc.type_} of {kinds}")
    line = fc.features[1].geometry.coordinates
    if len(line) != len(track) or [round(c, 7) for c in fc.features[0].geometry.coordinates] != [round(c, 7) for c in line[-1]]:
        raise Failed("getSession (GeoJSON): the track does not end at the estimate")
    log(f"getSession GeoJSON: estimate Point and a {len(line)}-point track LineString ending at it")
    grid = expect(get_session_density.sync_detailed(sid, client=client), 200, DensityGrid, "getSessionDensity (JSON)")
    if len(grid.values) != grid.width * grid.height:
        raise Failed(f"getSessionDensity: {len(grid.values)} values for {grid.width}×{grid.height}")
    log(f"getSessionDensity JSON: {grid.width}×{grid.height} cells of {grid.cell_m:.0f} m, max {grid.max_:.3g}")
    resp = get_session_density_png.sync_detailed(sid, client=alt, format_="png")
    png = expect(resp, 200, AltFile, "getSessionDensity (PNG)").payload.read()
    if not png.startswith(PNG_MAGIC):
        raise Failed(f"getSessionDensity (PNG): not a PNG: {png[:8]!r}")
    log(f"getSessionDensity PNG: {len(png)} bytes")

    # Keys: create one (read scope), use it, list, revoke it, see it refused.
    created = expect(
        create_key.sync_detailed(client=client, body=CreateKey(name="clients-integration", scopes=[Scope.READ])),
        201,
        CreatedKey,
        "createKey",
    )
    reader = main_client.AuthenticatedClient(base_url=args.url, token=created.secret, timeout=timeout)
    expect(get_version.sync_detailed(client=reader), 200, VersionInfo, "getVersion with the new key")
    keys = expect(list_keys.sync_detailed(client=client), 200, KeyList, "listKeys")
    if created.key.id not in [k.id for k in keys.keys]:
        raise Failed("listKeys: the new key is not listed")
    resp = revoke_key.sync_detailed(created.key.id, client=client)
    if resp.status_code != 204:
        raise Failed(f"revokeKey: {int(resp.status_code)} {resp.content[:200]!r}")
    keys = expect(list_keys.sync_detailed(client=client), 200, KeyList, "listKeys")
    revoked = [k for k in keys.keys if k.id == created.key.id and isinstance(k.revoked_at_ms, int)]
    refused = get_version.sync_detailed(client=reader).status_code
    if not revoked or refused != 401:
        raise Failed(f"revokeKey: listed revoked {bool(revoked)}, the revoked key got {int(refused)}")
    log(f"keys: created {created.key.id} (read), used it, listed {len(keys.keys)} keys, revoked it: now 401")

    resp = delete_session.sync_detailed(sid, client=client)
    if resp.status_code != 204:
        raise Failed(f"deleteSession: {int(resp.status_code)}")
    log(f"deleteSession: 204; {len(answers)} queries in {time.monotonic() - started:.1f} s")
    log(f"figures: final estimate error {final_err:.1f} m after {len(answers)} queries "
        f"({sum(1 for a in answers if a.trusted)} trusted answers)")


if __name__ == "__main__":
    try:
        main()
    except Failed as e:
        print(f"FAILED: {e}", file=sys.stderr)
        sys.exit(1)
    except Exception as e:  # a bug here or in the generated client: the run fails all the same
        print(f"FAILED: {type(e).__name__}: {e}", file=sys.stderr)
        raise
