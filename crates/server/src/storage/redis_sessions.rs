//! Vehicle sessions on Redis: one node (`redis://…`) or a Redis Cluster (`redis+cluster://…`).
//!
//! Every key of a session carries the session id as its hash tag (`l2rsi:s:{ID}`,
//! `l2rsi:q:{ID}`, `l2rsi:t:{ID}`, `l2rsi:lock:{ID}`), so a cluster keeps them in one slot and a
//! Lua script can read and write them atomically:
//! - `s` is a hash of the session record (its state as the binary blob the app encodes),
//! - `q` maps each applied sequence number to its stored answer (replays read it; the last one is
//!   the session's last answer),
//! - `t` maps each applied sequence number to its track point,
//! - `lock` is a lease that serialises posts to one session across replicas.
//!
//! An update is two round trips: one script takes the lease and reads the session with the
//! stored answers of the batch; the update runs; a second script writes the session and its new
//! rows only if it still holds the lease **and** the session's `last_seq` is the one it read (a
//! compare-and-set on the sequence number), then drops the lease. A replica killed while it holds
//! the lease stalls that one session for at most [`LEASE`]; nothing half-written is ever visible.
//! All keys of a session expire after the session's idle timeout (refreshed on every update), so
//! Redis holds live sessions only. A per-map sorted set (score: `updated_at_ms`) lists a map's
//! sessions for the dashboard; it lives in another slot, is written after the session, and
//! readers skip members whose session has gone.

use super::*;
use redis::aio::{ConnectionLike, ConnectionManager, ConnectionManagerConfig};
use redis::cluster_async::ClusterConnection;
use redis::{Cmd, Pipeline, RedisFuture, Script, Value};
use std::time::Duration;

/// How long a post may hold a session's lease. A post is a few milliseconds of refinement; a
/// replica that dies holding it delays that session's next post by at most this.
pub const LEASE: Duration = Duration::from_secs(5);
/// How long a post waits for another post of the same session before answering 503.
const LOCK_WAIT: Duration = Duration::from_secs(4);
/// Connect and response timeouts: past them a call fails (→ 503 `storage_unavailable`).
const NET_TIMEOUT: Duration = Duration::from_secs(2);

/// One connection to a Redis node or to a cluster; both multiplex and reconnect by themselves,
/// and clones share the connection.
#[derive(Clone)]
pub enum RedisConn {
    Node(ConnectionManager),
    Cluster(ClusterConnection),
}

impl ConnectionLike for RedisConn {
    fn req_packed_command<'a>(&'a mut self, cmd: &'a Cmd) -> RedisFuture<'a, Value> {
        match self {
            Self::Node(c) => c.req_packed_command(cmd),
            Self::Cluster(c) => c.req_packed_command(cmd),
        }
    }
    fn req_packed_commands<'a>(
        &'a mut self,
        pipeline: &'a Pipeline,
        offset: usize,
        count: usize,
    ) -> RedisFuture<'a, Vec<Value>> {
        match self {
            Self::Node(c) => c.req_packed_commands(pipeline, offset, count),
            Self::Cluster(c) => c.req_packed_commands(pipeline, offset, count),
        }
    }
    fn get_db(&self) -> i64 {
        match self {
            Self::Node(c) => c.get_db(),
            Self::Cluster(c) => c.get_db(),
        }
    }
}

impl RedisConn {
    /// Connects to `redis://host:port[/db]` (also `rediss://`) or to the cluster of
    /// `redis+cluster://host:port,host:port,…` (any reachable node finds the others).
    pub async fn connect(url: &str) -> StorageResult<Self> {
        if let Some(nodes) = url.strip_prefix("redis+cluster://") {
            let nodes: Vec<String> = nodes
                .split(',')
                .map(str::trim)
                .filter(|n| !n.is_empty())
                .map(|n| format!("redis://{n}"))
                .collect();
            if nodes.is_empty() {
                return Err(StorageError::BadSessionUrl(url.to_string()));
            }
            let client = redis::cluster::ClusterClientBuilder::new(nodes)
                .connection_timeout(NET_TIMEOUT)
                .response_timeout(NET_TIMEOUT)
                .build()?;
            Ok(Self::Cluster(client.get_async_connection().await?))
        } else if url.starts_with("redis://") || url.starts_with("rediss://") {
            let client = redis::Client::open(url)?;
            let config = ConnectionManagerConfig::new()
                .set_connection_timeout(Some(NET_TIMEOUT))
                .set_response_timeout(Some(NET_TIMEOUT))
                .set_number_of_retries(2);
            Ok(Self::Node(client.get_connection_manager_with_config(config).await?))
        } else {
            Err(StorageError::BadSessionUrl(url.to_string()))
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Self::Node(_) => "redis",
            Self::Cluster(_) => "redis-cluster",
        }
    }

    /// One GCRA step for `key` (a token bucket of `burst` requests refilled at one per
    /// `interval`), atomic in Redis so that every replica shares the bucket: `None` when the
    /// request is allowed, else how long until the next one is.
    pub async fn rate_check(
        &self,
        key: &str,
        interval: Duration,
        burst: u32,
    ) -> StorageResult<Option<Duration>> {
        let interval_us = interval.as_micros().max(1) as u64;
        let tolerance_us = interval_us.saturating_mul(burst.max(1) as u64 - 1);
        let wait_us: i64 = GCRA
            .key(format!("l2rsi:rate:{{{key}}}"))
            .arg(interval_us)
            .arg(tolerance_us)
            .invoke_async(&mut self.clone())
            .await?;
        Ok((wait_us > 0).then(|| Duration::from_micros(wait_us as u64)))
    }
}

/// Generic cell rate algorithm: the key holds the theoretical arrival time (µs, Redis clock).
static GCRA: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
local t = redis.call('TIME')
local now = tonumber(t[1]) * 1000000 + tonumber(t[2])
local interval = tonumber(ARGV[1])
local tolerance = tonumber(ARGV[2])
local tat = tonumber(redis.call('GET', KEYS[1]) or now)
if tat < now then tat = now end
if now < tat - tolerance then return tat - tolerance - now end
local new_tat = tat + interval
redis.call('SET', KEYS[1], string.format('%d', new_tat), 'PX', math.ceil((new_tat - now) / 1000) + 1)
return 0
"#,
    )
});

/// Sessions on Redis; see the module documentation for the key layout.
pub struct RedisSessionStore {
    conn: RedisConn,
    /// TTL of a session's keys: the session idle timeout.
    ttl_ms: u64,
    /// Stored answers kept per session: the newest this many sequence numbers.
    answers_kept: u64,
}

impl RedisSessionStore {
    /// `answers_kept`: how many of the newest answers a session keeps for replays. A client
    /// re-sends at most its last batch, so a few batches suffice; an older number re-sent is
    /// answered 409 `sequence_conflict` (never with a recomputed answer). Memory per session is
    /// then bounded by the state, these answers and the track, not by the session's length.
    pub async fn connect(url: &str, idle_timeout_ms: u64, answers_kept: u64) -> StorageResult<Self> {
        Ok(Self {
            conn: RedisConn::connect(url).await?,
            ttl_ms: idle_timeout_ms.max(1),
            answers_kept: answers_kept.max(1),
        })
    }

    /// The shared connection (for the rate limit).
    pub fn connection(&self) -> RedisConn {
        self.conn.clone()
    }
}

/// Session ids are generated (hex); anything else cannot name a stored session, and is never
/// put into a key (an empty or brace-holding hash tag would split a session across slots).
fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 128
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

struct Keys {
    session: String,
    answers: String,
    track: String,
    lock: String,
}

fn keys(id: &str) -> Keys {
    Keys {
        session: format!("l2rsi:s:{{{id}}}"),
        answers: format!("l2rsi:q:{{{id}}}"),
        track: format!("l2rsi:t:{{{id}}}"),
        lock: format!("l2rsi:lock:{{{id}}}"),
    }
}

fn map_index(map_name: &str) -> String {
    format!("l2rsi:sessions-of:{map_name}")
}

/// The set of map names that have (or had) sessions, for [`SessionStore::count_sessions_since`].
const MAPS_WITH_SESSIONS: &str = "l2rsi:maps-with-sessions";

/// `{fields of SESSION_FIELDS…, legacy last_result, answer at last_seq}` or nil.
static READ: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
local s = redis.call('HMGET', KEYS[1], 'map_name', 'map_import_id', 'refiner', 'params', 'state',
  'last_seq', 'query_count', 'created_at_ms', 'updated_at_ms', 'last_result')
if not s[1] then return false end
if s[6] and s[6] ~= '' then s[11] = redis.call('HGET', KEYS[2], s[6]) else s[11] = false end
return s
"#,
    )
});

/// Takes the lease (ARGV[1] token, ARGV[2] ms) and reads the session with the stored answers
/// of ARGV[3..]: `{0}` no session, `{1}` leased by another post, `{2, session, answers}`.
static LOCK_AND_READ: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
if redis.call('EXISTS', KEYS[1]) == 0 then return {0} end
if not redis.call('SET', KEYS[3], ARGV[1], 'NX', 'PX', ARGV[2]) then return {1} end
local s = redis.call('HMGET', KEYS[1], 'map_name', 'map_import_id', 'refiner', 'params', 'state',
  'last_seq', 'query_count', 'created_at_ms', 'updated_at_ms', 'last_result')
if s[6] and s[6] ~= '' then s[11] = redis.call('HGET', KEYS[2], s[6]) else s[11] = false end
local stored = {}
for i = 3, #ARGV do stored[#stored + 1] = redis.call('HGET', KEYS[2], ARGV[i]) end
return {2, s, stored}
"#,
    )
});

/// Writes an update if the post still holds the lease and `last_seq` is still ARGV[2]:
/// 1 written, 0 lease lost or raced, -1 session gone. KEYS: session, answers, track, lock.
/// ARGV: token, expected last_seq, ttl ms, state, last_seq, query_count, updated_at_ms, rows,
/// then (seq, answer, track, seq whose answer to drop or "") per row.
static WRITE: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
if redis.call('GET', KEYS[4]) ~= ARGV[1] then return 0 end
local cur = redis.call('HGET', KEYS[1], 'last_seq')
if not cur then redis.call('DEL', KEYS[4]) return -1 end
if cur ~= ARGV[2] then redis.call('DEL', KEYS[4]) return 0 end
redis.call('HSET', KEYS[1], 'state', ARGV[4], 'last_seq', ARGV[5], 'query_count', ARGV[6], 'updated_at_ms', ARGV[7])
redis.call('HDEL', KEYS[1], 'last_result')
local n = tonumber(ARGV[8])
for i = 0, n - 1 do
  local b = 9 + i * 4
  redis.call('HSET', KEYS[2], ARGV[b], ARGV[b + 1])
  redis.call('HSET', KEYS[3], ARGV[b], ARGV[b + 2])
  if ARGV[b + 3] ~= '' then redis.call('HDEL', KEYS[2], ARGV[b + 3]) end
end
for i = 1, 3 do redis.call('PEXPIRE', KEYS[i], ARGV[3]) end
redis.call('DEL', KEYS[4])
return 1
"#,
    )
});

/// Drops the lease if this post holds it (the update was refused).
static UNLOCK: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
if redis.call('GET', KEYS[1]) == ARGV[1] then redis.call('DEL', KEYS[1]) end
return 1
"#,
    )
});

/// Creates the session unless its id exists: 1 created, 0 exists.
static CREATE: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
if redis.call('EXISTS', KEYS[1]) == 1 then return 0 end
redis.call('HSET', KEYS[1], 'map_name', ARGV[2], 'map_import_id', ARGV[3], 'refiner', ARGV[4], 'params', ARGV[5],
  'state', ARGV[6], 'last_seq', ARGV[7], 'query_count', ARGV[8], 'created_at_ms', ARGV[9], 'updated_at_ms', ARGV[10])
if ARGV[11] ~= '' then redis.call('HSET', KEYS[1], 'last_result', ARGV[11]) end
redis.call('PEXPIRE', KEYS[1], ARGV[1])
return 1
"#,
    )
});

/// Deletes the session's keys; returns its map name, or nil if there was none.
static DELETE: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
local map = redis.call('HGET', KEYS[1], 'map_name')
redis.call('DEL', KEYS[1], KEYS[2], KEYS[3], KEYS[4])
return map
"#,
    )
});

/// Deletes the session if it was last updated before ARGV[1]: 1 deleted, 0 kept (still live),
/// -1 already gone (expired by its TTL or deleted).
static DELETE_IF_IDLE: std::sync::LazyLock<Script> = std::sync::LazyLock::new(|| {
    Script::new(
        r#"
local u = redis.call('HGET', KEYS[1], 'updated_at_ms')
if not u then return -1 end
if tonumber(u) < tonumber(ARGV[1]) then
  redis.call('DEL', KEYS[1], KEYS[2], KEYS[3], KEYS[4])
  return 1
end
return 0
"#,
    )
});

fn bytes(v: &Value) -> Option<&[u8]> {
    match v {
        Value::BulkString(b) => Some(b),
        Value::SimpleString(s) => Some(s.as_bytes()),
        _ => None,
    }
}

fn text(v: &Value, field: &str) -> StorageResult<String> {
    let b = bytes(v).ok_or_else(|| StorageError::Corrupt(format!("session field {field} is missing")))?;
    String::from_utf8(b.to_vec())
        .map_err(|_| StorageError::Corrupt(format!("session field {field} is not UTF-8")))
}

fn opt_text(v: &Value) -> Option<String> {
    bytes(v).and_then(|b| String::from_utf8(b.to_vec()).ok())
}

fn number<T: std::str::FromStr>(v: &Value, field: &str) -> StorageResult<T> {
    text(v, field)?
        .parse()
        .map_err(|_| StorageError::Corrupt(format!("session field {field} is not a number")))
}

fn array(v: Value) -> StorageResult<Vec<Value>> {
    match v {
        Value::Array(a) => Ok(a),
        other => Err(StorageError::Corrupt(format!("unexpected reply {other:?}"))),
    }
}

/// Session `id` as the READ script gives it (`None`: no such session, or not a session id).
async fn read_session(mut conn: RedisConn, id: impl AsRef<str>) -> StorageResult<Option<SessionRecord>> {
    let id = id.as_ref();
    if !valid_id(id) {
        return Ok(None);
    }
    let k = keys(id);
    let v: Value = READ.key(&k.session).key(&k.answers).invoke_async(&mut conn).await?;
    match v {
        Value::Nil => Ok(None),
        v => record(id, array(v)?).map(Some),
    }
}

/// A session record from the 11 values of the READ script.
fn record(id: &str, v: Vec<Value>) -> StorageResult<SessionRecord> {
    if v.len() < 11 {
        return Err(StorageError::Corrupt(format!("session {id:?}: {} fields", v.len())));
    }
    let last_seq = text(&v[5], "last_seq")?;
    Ok(SessionRecord {
        id: id.to_string(),
        map_name: text(&v[0], "map_name")?,
        map_import_id: text(&v[1], "map_import_id")?,
        refiner: text(&v[2], "refiner")?,
        params: text(&v[3], "params")?,
        state: bytes(&v[4])
            .ok_or_else(|| StorageError::Corrupt("session field state is missing".into()))?
            .to_vec(),
        // Redis keeps whole states (see `SessionStore::keeps_window_rows`).
        window_from_seq: None,
        window_rows: Vec::new(),
        last_seq: if last_seq.is_empty() {
            None
        } else {
            Some(last_seq.parse().map_err(|_| StorageError::Corrupt("session field last_seq".into()))?)
        },
        query_count: number(&v[6], "query_count")?,
        created_at_ms: number(&v[7], "created_at_ms")?,
        updated_at_ms: number(&v[8], "updated_at_ms")?,
        // A legacy answer kept on the session wins, as in the SQL stores.
        last_result: opt_text(&v[9]).or_else(|| opt_text(&v[10])),
        // Maps live in SQL, not here.
        map_import_now: MapImportNow::NotRead,
    })
}

fn seq_text(seq: Option<u64>) -> String {
    seq.map(|s| s.to_string()).unwrap_or_default()
}

/// A track point as text that parses back to the same f64s (Rust prints floats round-trip).
fn track_text(p: [f64; 2]) -> String {
    format!("{} {}", p[0], p[1])
}

fn lease_token() -> String {
    use rand::RngCore;
    let mut b = [0u8; 16];
    rand::rng().fill_bytes(&mut b);
    hex::encode(b)
}

impl RedisSessionStore {
    async fn index(&self, map_name: &str, id: &str, updated_at_ms: i64) -> StorageResult<()> {
        let _: () = redis::cmd("ZADD")
            .arg(map_index(map_name))
            .arg(updated_at_ms)
            .arg(id)
            .query_async(&mut self.conn.clone())
            .await?;
        Ok(())
    }

    async fn map_names(&self) -> StorageResult<Vec<String>> {
        let mut names: Vec<String> =
            redis::cmd("SMEMBERS").arg(MAPS_WITH_SESSIONS).query_async(&mut self.conn.clone()).await?;
        names.sort();
        Ok(names)
    }
}

#[async_trait]
impl SessionStore for RedisSessionStore {
    fn session_backend(&self) -> &'static str {
        self.conn.kind()
    }

    async fn session_ping(&self) -> StorageResult<()> {
        let _: String = redis::cmd("PING").query_async(&mut self.conn.clone()).await?;
        Ok(())
    }

    async fn create_session(&self, s: &SessionRecord) -> StorageResult<()> {
        if !valid_id(&s.id) {
            return Err(StorageError::Conflict(format!("session id {:?} is not a valid key", s.id)));
        }
        let k = keys(&s.id);
        let created: i64 = CREATE
            .key(&k.session)
            .arg(self.ttl_ms)
            .arg(&s.map_name)
            .arg(&s.map_import_id)
            .arg(&s.refiner)
            .arg(&s.params)
            .arg(&s.state[..])
            .arg(seq_text(s.last_seq))
            .arg(s.query_count)
            .arg(s.created_at_ms)
            .arg(s.updated_at_ms)
            .arg(s.last_result.as_deref().unwrap_or(""))
            .invoke_async(&mut self.conn.clone())
            .await?;
        if created == 0 {
            return Err(StorageError::Conflict(format!("session {:?} exists", s.id)));
        }
        let _: () = redis::cmd("SADD")
            .arg(MAPS_WITH_SESSIONS)
            .arg(&s.map_name)
            .query_async(&mut self.conn.clone())
            .await?;
        self.index(&s.map_name, &s.id, s.updated_at_ms).await
    }

    async fn get_session(&self, id: &str) -> StorageResult<Option<SessionRecord>> {
        read_session(self.conn.clone(), id).await
    }

    async fn list_sessions(&self, map_name: &str, limit: u32) -> StorageResult<Vec<SessionRecord>> {
        let index = map_index(map_name);
        let mut out = Vec::new();
        let mut start = 0i64;
        let page = (limit as i64).clamp(1, 1000);
        while out.len() < limit as usize {
            let ids: Vec<String> = redis::cmd("ZREVRANGE")
                .arg(&index)
                .arg(start)
                .arg(start + page - 1)
                .query_async(&mut self.conn.clone())
                .await?;
            if ids.is_empty() {
                break;
            }
            start += ids.len() as i64;
            // The page's sessions are read at once: the connection pipelines the reads, so a
            // page costs about one round trip, not one per session.
            let reads: Vec<_> =
                ids.iter().map(|id| tokio::spawn(read_session(self.conn.clone(), id.clone()))).collect();
            let mut records = Vec::with_capacity(reads.len());
            for read in reads {
                records.push(read.await.map_err(|e| StorageError::Corrupt(format!("session read: {e}")))??);
            }
            for (id, rec) in ids.into_iter().zip(records) {
                match rec {
                    Some(r) if r.map_name == map_name => out.push(r),
                    // Expired (TTL) or deleted: the index forgets it.
                    _ => {
                        let _: () = redis::cmd("ZREM")
                            .arg(&index)
                            .arg(&id)
                            .query_async(&mut self.conn.clone())
                            .await?;
                        start -= 1;
                    }
                }
                if out.len() == limit as usize {
                    break;
                }
            }
        }
        // The index is written after the session: order by what the sessions say.
        out.sort_by(|a, b| b.updated_at_ms.cmp(&a.updated_at_ms).then_with(|| a.id.cmp(&b.id)));
        Ok(out)
    }

    async fn delete_session(&self, id: &str) -> StorageResult<bool> {
        if !valid_id(id) {
            return Ok(false);
        }
        let k = keys(id);
        let map: Option<String> = DELETE
            .key(&k.session)
            .key(&k.answers)
            .key(&k.track)
            .key(&k.lock)
            .invoke_async(&mut self.conn.clone())
            .await?;
        let Some(map) = map else { return Ok(false) };
        let _: () =
            redis::cmd("ZREM").arg(map_index(&map)).arg(id).query_async(&mut self.conn.clone()).await?;
        Ok(true)
    }

    async fn session_track(&self, id: &str) -> StorageResult<Vec<(u64, [f64; 2])>> {
        if !valid_id(id) {
            return Ok(Vec::new());
        }
        let fields: Vec<(String, String)> =
            redis::cmd("HGETALL").arg(keys(id).track).query_async(&mut self.conn.clone()).await?;
        let mut track = fields
            .into_iter()
            .map(|(seq, p)| {
                let bad = || StorageError::Corrupt(format!("session {id:?}: track point {seq:?} = {p:?}"));
                let (x, y) = p.split_once(' ').ok_or_else(bad)?;
                Ok((
                    seq.parse().map_err(|_| bad())?,
                    [x.parse().map_err(|_| bad())?, y.parse().map_err(|_| bad())?],
                ))
            })
            .collect::<StorageResult<Vec<(u64, [f64; 2])>>>()?;
        track.sort_by_key(|(seq, _)| *seq);
        Ok(track)
    }

    async fn update_session(
        &self,
        id: &str,
        seqs: &[u64],
        update: SessionUpdate,
    ) -> StorageResult<SessionRecord> {
        if !valid_id(id) {
            return Err(StorageError::NotFound(format!("no session {id:?}")));
        }
        let k = keys(id);
        let token = lease_token();
        let deadline = std::time::Instant::now() + LOCK_WAIT;
        let mut backoff = Duration::from_millis(1);
        let (session, stored) = loop {
            let mut inv = LOCK_AND_READ.key(&k.session);
            inv.key(&k.answers).key(&k.lock).arg(&token).arg(LEASE.as_millis() as u64);
            for s in seqs {
                inv.arg(*s);
            }
            let mut reply = array(inv.invoke_async(&mut self.conn.clone()).await?)?.into_iter();
            match reply.next() {
                Some(Value::Int(0)) => return Err(StorageError::NotFound(format!("no session {id:?}"))),
                Some(Value::Int(1)) => {
                    if std::time::Instant::now() >= deadline {
                        return Err(StorageError::Busy(format!(
                            "session {id:?} is being updated by another request; retry with the same seq"
                        )));
                    }
                    tokio::time::sleep(backoff).await;
                    backoff = (backoff * 2).min(Duration::from_millis(50));
                }
                Some(Value::Int(2)) => {
                    let session = record(id, array(reply.next().unwrap_or(Value::Nil))?)?;
                    let stored: Vec<Option<String>> =
                        array(reply.next().unwrap_or(Value::Nil))?.iter().map(opt_text).collect();
                    break (session, stored);
                }
                other => return Err(StorageError::Corrupt(format!("unexpected reply {other:?}"))),
            }
        };
        let expected = seq_text(session.last_seq);
        let (mut session, rows) = match update(session, stored).await {
            Ok(v) => v,
            Err(e) => {
                let _: i64 = UNLOCK.key(&k.lock).arg(&token).invoke_async(&mut self.conn.clone()).await?;
                return Err(StorageError::Rejected(e));
            }
        };
        // A split state would lose its window here: the service only splits for SQL stores.
        if session.window_from_seq.is_some() || rows.iter().any(|r| r.window_entry.is_some()) {
            return Err(StorageError::Corrupt(format!(
                "session {id:?}: the Redis store keeps whole states, not window rows"
            )));
        }
        session.updated_at_ms = now_ms();
        let mut inv = WRITE.key(&k.session);
        inv.key(&k.answers)
            .key(&k.track)
            .key(&k.lock)
            .arg(&token)
            .arg(&expected)
            .arg(self.ttl_ms)
            .arg(&session.state[..])
            .arg(seq_text(session.last_seq))
            .arg(session.query_count)
            .arg(session.updated_at_ms)
            .arg(rows.len());
        for r in &rows {
            // Sequence numbers are consecutive: each new answer retires the one `answers_kept` older.
            let retired = r.seq.checked_sub(self.answers_kept).map(|s| s.to_string()).unwrap_or_default();
            inv.arg(r.seq).arg(&r.result).arg(track_text(r.track)).arg(retired);
        }
        let written: i64 = inv.invoke_async(&mut self.conn.clone()).await?;
        match written {
            1 => {}
            -1 => return Err(StorageError::NotFound(format!("no session {id:?}"))),
            _ => {
                return Err(StorageError::Busy(format!(
                    "session {id:?} was updated by another request meanwhile; retry with the same seq"
                )))
            }
        }
        self.index(&session.map_name, id, session.updated_at_ms).await?;
        // As the SQL stores: the last answer is the row at last_seq (a legacy one was dropped).
        session.last_result = match session.last_seq {
            Some(last) => {
                rows.iter().rev().find(|r| r.seq == last).map(|r| r.result.clone()).or(session.last_result)
            }
            None => session.last_result,
        };
        Ok(session)
    }

    async fn expire_sessions(&self, before_ms: i64) -> StorageResult<u64> {
        let mut deleted = 0;
        for map in self.map_names().await? {
            let index = map_index(&map);
            let ids: Vec<String> = redis::cmd("ZRANGEBYSCORE")
                .arg(&index)
                .arg("-inf")
                .arg(format!("({before_ms}"))
                .query_async(&mut self.conn.clone())
                .await?;
            for id in ids {
                if !valid_id(&id) {
                    continue;
                }
                let k = keys(&id);
                let n: i64 = DELETE_IF_IDLE
                    .key(&k.session)
                    .key(&k.answers)
                    .key(&k.track)
                    .key(&k.lock)
                    .arg(before_ms)
                    .invoke_async(&mut self.conn.clone())
                    .await?;
                deleted += (n == 1) as u64;
                // Deleted now or gone before: the index forgets it.
                if n != 0 {
                    let _: () =
                        redis::cmd("ZREM").arg(&index).arg(&id).query_async(&mut self.conn.clone()).await?;
                }
            }
        }
        Ok(deleted)
    }

    async fn count_sessions_since(&self, since_ms: i64) -> StorageResult<Vec<(String, u64)>> {
        let mut out = Vec::new();
        for map in self.map_names().await? {
            let n: u64 = redis::cmd("ZCOUNT")
                .arg(map_index(&map))
                .arg(since_ms)
                .arg("+inf")
                .query_async(&mut self.conn.clone())
                .await?;
            if n > 0 {
                out.push((map, n));
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_that_cannot_be_keys_are_refused() {
        assert!(valid_id("0a1b2c") && valid_id("bench-x_1"));
        for bad in ["", "a}b", "{x}", "a b", "é", &"a".repeat(129)] {
            assert!(!valid_id(bad), "{bad:?}");
        }
    }

    #[test]
    fn track_points_round_trip_exactly() {
        for p in
            [[0.1 + 0.2, -1e-300], [691_234.123_456_789, 5_334_567.987_654_321], [f64::MIN_POSITIVE, 0.0]]
        {
            let t = track_text(p);
            let (x, y) = t.split_once(' ').unwrap();
            assert_eq!([x.parse::<f64>().unwrap(), y.parse::<f64>().unwrap()], p);
        }
    }
}
