-- API keys: only the SHA-256 of a secret is stored; a revoked key stays listed.
CREATE TABLE api_keys (
    id              TEXT    PRIMARY KEY,
    name            TEXT    NOT NULL,
    scopes          TEXT    NOT NULL,          -- comma-separated: admin, query, read
    secret_sha256   TEXT    NOT NULL UNIQUE,
    created_at_ms   INTEGER NOT NULL,
    revoked_at_ms   INTEGER
);

-- The map's semantic raster as a pyramid of 256 px palette PNG tiles for dashboards, written in
-- the map's import transaction (z = max zoom is the native resolution).
CREATE TABLE map_tiles (
    map_id  INTEGER NOT NULL REFERENCES maps(id) ON DELETE CASCADE,
    z       INTEGER NOT NULL,
    x       INTEGER NOT NULL,
    y       INTEGER NOT NULL,
    png     BLOB    NOT NULL,
    PRIMARY KEY (map_id, z, x, y)
);
