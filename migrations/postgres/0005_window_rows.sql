-- The STPE window is stored as one entry per query in its own row, written once, instead of
-- inside the session state that every query rewrites (issue 15: bytes written per query).
-- window_from_seq: the first query row that may hold an entry (NULL: the state holds its whole
-- window, as every state written before this migration does; they migrate on their next query).
ALTER TABLE sessions ADD COLUMN window_from_seq BIGINT;
ALTER TABLE session_queries ADD COLUMN window_entry BYTEA;    -- postcard WindowQuery
