-- PostgreSQL's migration 6 notifies replicas of changes to api_keys. SQLite has no such
-- notification, so a server on SQLite reads the key on every request and this migration only
-- keeps the two schemas' version numbers equal.
SELECT 1;
