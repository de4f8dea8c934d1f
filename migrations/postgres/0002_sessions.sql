-- Vehicle sessions. The refinement state is written in the same transaction as the query's
-- sequence number and result, so a restarted server or another replica continues exactly.
CREATE TABLE sessions (
    id              TEXT    PRIMARY KEY,
    map_name        TEXT    NOT NULL,
    map_import_id   TEXT    NOT NULL,
    refiner         TEXT    NOT NULL,
    params          TEXT    NOT NULL,   -- JSON refinement parameters
    state           BYTEA   NOT NULL,   -- JSON refinement state (window mixtures, track, particles)
    last_seq        BIGINT,             -- NULL until the first query
    query_count     BIGINT  NOT NULL,
    last_result     TEXT,               -- JSON answer of the last query
    created_at_ms   BIGINT  NOT NULL,
    updated_at_ms   BIGINT  NOT NULL
);
CREATE INDEX sessions_by_map ON sessions (map_name, updated_at_ms);

CREATE TABLE session_queries (
    session_id      TEXT             NOT NULL REFERENCES sessions(id) ON DELETE CASCADE,
    seq             BIGINT           NOT NULL,
    track_x         DOUBLE PRECISION NOT NULL,
    track_y         DOUBLE PRECISION NOT NULL,
    result          TEXT             NOT NULL,   -- JSON answer, returned as is to a retry
    created_at_ms   BIGINT           NOT NULL,
    PRIMARY KEY (session_id, seq)
);
