-- SQLite's migration 7 adds a change counter for api_keys that its servers poll; PostgreSQL
-- notifies them instead (migration 6), so this one only keeps the two schemas' version
-- numbers equal.
SELECT 1;
