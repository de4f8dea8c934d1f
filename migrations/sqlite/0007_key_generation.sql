-- SQLite cannot notify another process of a commit, so every change to api_keys (a revocation
-- by the server, by the CLI or by hand in sqlite3) raises this one counter, which a server
-- polls: while it reads the same value, the keys it has checked may be answered from memory
-- (issue 15: one statement less per request). Creating a key changes nothing a cache holds
-- (unknown keys are never cached), as on PostgreSQL.
CREATE TABLE api_key_generation (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    generation INTEGER NOT NULL
);
INSERT INTO api_key_generation (id, generation) VALUES (1, 0);
CREATE TRIGGER api_keys_updated AFTER UPDATE ON api_keys
BEGIN
    UPDATE api_key_generation SET generation = generation + 1 WHERE id = 1;
END;
CREATE TRIGGER api_keys_deleted AFTER DELETE ON api_keys
BEGIN
    UPDATE api_key_generation SET generation = generation + 1 WHERE id = 1;
END;
