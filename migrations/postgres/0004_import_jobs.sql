-- Map imports started over HTTP (POST /v1/maps). A job lives only as long as the server running
-- it: that server refreshes heartbeat_at_ms while the job is queued or running, and a job whose
-- heartbeat is stale is ended (succeeded if its map was written — the map's import_id is the
-- job's id — failed otherwise). The map itself is written in one transaction, as a CLI import.
CREATE TABLE import_jobs (
    id               TEXT    PRIMARY KEY,
    map_name         TEXT    NOT NULL,
    state            TEXT    NOT NULL,          -- queued, running, succeeded, failed
    phase            TEXT    NOT NULL,          -- what a running job is doing (reading, embedding, ...)
    done             BIGINT  NOT NULL,          -- submaps embedded
    total            BIGINT,                    -- submaps to embed, once the raster is read
    source           TEXT    NOT NULL,          -- the uploaded file's name
    error_code       TEXT,
    error_message    TEXT,
    created_at_ms    BIGINT  NOT NULL,
    heartbeat_at_ms  BIGINT  NOT NULL,
    finished_at_ms   BIGINT
);

-- One queued or running import per map name, across every replica.
CREATE UNIQUE INDEX import_jobs_one_active_per_map ON import_jobs (map_name)
    WHERE state IN ('queued', 'running');
CREATE INDEX import_jobs_by_creation ON import_jobs (created_at_ms);
