-- Every change to api_keys (a revocation by any replica, by the CLI or by hand in psql)
-- notifies channel l2rsi_api_keys when it commits, so that a replica may keep the keys it has
-- checked in memory and drop them as soon as any of them changes (issue 15: one database
-- round trip less per request).
CREATE FUNCTION l2rsi_notify_api_keys() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN
    PERFORM pg_notify('l2rsi_api_keys', '');
    RETURN NULL;
END
$$;
CREATE TRIGGER api_keys_changed AFTER UPDATE OR DELETE OR TRUNCATE ON api_keys
    FOR EACH STATEMENT EXECUTE FUNCTION l2rsi_notify_api_keys();
