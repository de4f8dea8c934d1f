-- Maps and their submaps. A map row is written in the same transaction as all its submaps,
-- so a map is visible only when complete.
CREATE TABLE maps (
    id              INTEGER PRIMARY KEY AUTOINCREMENT,
    name            TEXT    NOT NULL UNIQUE,
    epsg            INTEGER NOT NULL,
    min_e           REAL    NOT NULL,
    min_n           REAL    NOT NULL,
    max_e           REAL    NOT NULL,
    max_n           REAL    NOT NULL,
    raster          TEXT    NOT NULL,  -- JSON: source file, size, pixel size, sha256
    model_sha256    TEXT    NOT NULL,
    model_name      TEXT    NOT NULL,
    descriptor_dim  INTEGER NOT NULL,
    input_px        INTEGER NOT NULL,
    params          TEXT    NOT NULL,  -- JSON: submap geometry
    submap_count    INTEGER NOT NULL,
    import_id       TEXT    NOT NULL,  -- new on every import: keys the on-disk index cache
    created_at_ms   INTEGER NOT NULL
);

CREATE TABLE submaps (
    map_id      INTEGER NOT NULL REFERENCES maps(id) ON DELETE CASCADE,
    idx         INTEGER NOT NULL,
    e           REAL    NOT NULL,
    n           REAL    NOT NULL,
    descriptor  BLOB    NOT NULL,      -- little-endian f32 × descriptor_dim
    PRIMARY KEY (map_id, idx)
);
