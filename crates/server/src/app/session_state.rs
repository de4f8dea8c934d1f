//! How a session's refinement state is stored. Three formats, told apart by their first byte:
//!
//! - **Split** (`8`, the SQL stores): the STPE window is not in the state. Each window query
//!   is written once, in `postcard`, into the row of the query that made it
//!   (`session_queries.window_entry`), and the state keeps the rest: the track, the filter's
//!   scalars and the sequence numbers of its window rows. A query then writes its own ~1.2 KB
//!   entry and a small state instead of rewriting the whole window (61 KB at L = 50); the window
//!   is read back from at most `L` rows. Window entries are never changed once pushed (STPE
//!   pushes, trims from the front and cuts; none edits an entry), which is what makes this exact.
//! - **Whole** (`7`, the Redis store, and a state before its first query): the whole state in
//!   `postcard`.
//! - **JSON** (`{`, written by earlier versions): read as such.
//!
//! Bytes `1` (whole) and `2` (split) are those two formats as versions before the trust rule's
//! stability check wrote them, without `SessionState::recent_answers`: they read with none, so
//! such a session's next `trust_stable_queries` answers are not trusted; its rankings go on
//! unchanged. Bytes `3` (whole) and `4` (split) are the formats before `stpe-recover` kept its
//! last trusted answer (`RecoverState::fix`): they read without one, so such a session dead
//! reckons from its next trusted answer on; sessions of the other refiners read unchanged.
//! Bytes `5` (whole) and `6` (split) are the formats before the fix counted how long trusted
//! answers had agreed with it (`Fix::agreed_since`): a fix reads as a fresh one (confirmed over
//! 0 m), so such a session's hold treats it as unconfirmed until its trusted answers have agreed
//! for `recover_hold_confirmed_m` again.
//!
//! Every `f64` is kept bit for bit in all three, so a session continues exactly after a restart
//! or on another replica. Sessions stored whole or as JSON migrate without a pause: their next
//! query writes a split state that keeps their older window queries *inline* (in the state)
//! until they leave the window, and puts every new one in its row.

use super::AppError;
use l2rsi_core::refine::pf::PfState;
use l2rsi_core::refine::recover::{Fix, RecoverState};
use l2rsi_core::refine::stpe::{StpeState, WindowQuery};
use l2rsi_core::refine::{FilterState, RecentAnswer, SessionState, Track};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Format byte of a whole `postcard` state before `recent_answers`.
const POSTCARD_V1: u8 = 1;
/// Format byte of a split state (window queries in their rows) before `recent_answers`.
const SPLIT_V1: u8 = 2;
/// Format byte of a whole `postcard` state before `RecoverState::fix`.
const POSTCARD_V2: u8 = 3;
/// Format byte of a split state before `RecoverState::fix`.
const SPLIT_V2: u8 = 4;
/// Format byte of a whole `postcard` state before `Fix::agreed_since`.
const POSTCARD_V3: u8 = 5;
/// Format byte of a split state before `Fix::agreed_since`.
const SPLIT_V3: u8 = 6;
/// Format byte of a whole `postcard` state.
const POSTCARD_V4: u8 = 7;
/// Format byte of a split state.
const SPLIT_V4: u8 = 8;

/// What is stored for a state: its bytes, and for a split state the first sequence number whose
/// row may hold a window entry (where the store starts reading them) and the entries to write.
#[derive(Debug, Default)]
pub struct EncodedState {
    pub state: Vec<u8>,
    pub window_from_seq: Option<u64>,
    /// `(seq, entry)` for the new queries still in the window, ascending.
    pub entries: Vec<(u64, Vec<u8>)>,
}

/// A split state as stored: the state with only its inline window queries (those older than
/// `rows_from`), and the offsets from `rows_from` of the window queries kept in rows.
#[derive(Serialize)]
struct SplitRef<'a, S = SessionState> {
    state: &'a S,
    rows_from: u64,
    row_offsets: &'a [u64],
}

#[derive(Deserialize)]
struct Split<S = SessionState> {
    state: S,
    rows_from: u64,
    row_offsets: Vec<u64>,
}

/// A state as versions before `recent_answers` stored it (formats `1` and `2`).
#[derive(Serialize, Deserialize)]
struct SessionStateV1 {
    seed: u64,
    last_seq: Option<u64>,
    track: Track,
    filter: FilterStateV2,
}

impl From<SessionStateV1> for SessionState {
    fn from(v: SessionStateV1) -> Self {
        let SessionStateV1 { seed, last_seq, track, filter } = v;
        SessionState { seed, last_seq, track, filter: filter.into(), recent_answers: Default::default() }
    }
}

/// A state as versions since `recent_answers` stored it, with the filter state `F` of its
/// version: formats `3` and `4` ([`SessionStateV2`]), `5` and `6` ([`SessionStateV3`]).
#[derive(Serialize, Deserialize)]
struct SessionStateOf<F> {
    seed: u64,
    last_seq: Option<u64>,
    track: Track,
    filter: F,
    recent_answers: VecDeque<RecentAnswer>,
}

impl<F: Into<FilterState>> From<SessionStateOf<F>> for SessionState {
    fn from(v: SessionStateOf<F>) -> Self {
        let SessionStateOf { seed, last_seq, track, filter, recent_answers } = v;
        SessionState { seed, last_seq, track, filter: filter.into(), recent_answers }
    }
}

/// A state as versions before `RecoverState::fix` stored it (formats `3` and `4`).
type SessionStateV2 = SessionStateOf<FilterStateV2>;
/// A state as versions before `Fix::agreed_since` stored it (formats `5` and `6`).
type SessionStateV3 = SessionStateOf<FilterStateV3>;

/// `FilterState` with the `stpe-recover` state `R` of an earlier version (the same variants, in
/// the same order).
#[derive(Serialize, Deserialize)]
enum FilterStateOf<R> {
    None,
    Stpe(StpeState),
    Pf(PfState),
    StpeRecover(R),
}

impl<R: Into<RecoverState>> From<FilterStateOf<R>> for FilterState {
    fn from(v: FilterStateOf<R>) -> Self {
        match v {
            FilterStateOf::None => FilterState::None,
            FilterStateOf::Stpe(s) => FilterState::Stpe(s),
            FilterStateOf::Pf(s) => FilterState::Pf(s),
            FilterStateOf::StpeRecover(r) => FilterState::StpeRecover(r.into()),
        }
    }
}

/// `FilterState` before `RecoverState::fix`.
type FilterStateV2 = FilterStateOf<RecoverStateV2>;
/// `FilterState` before `Fix::agreed_since`.
type FilterStateV3 = FilterStateOf<RecoverStateV3>;

/// `RecoverState` before its `fix`.
#[derive(Serialize, Deserialize)]
struct RecoverStateV2 {
    stpe: StpeState,
    unsupported_m: f64,
    last_dist: Option<f64>,
    cuts: u32,
}

impl From<RecoverStateV2> for RecoverState {
    fn from(RecoverStateV2 { stpe, unsupported_m, last_dist, cuts }: RecoverStateV2) -> Self {
        RecoverState { stpe, unsupported_m, last_dist, cuts, fix: None, unheld: VecDeque::new() }
    }
}

/// `RecoverState` before `Fix::agreed_since`.
#[derive(Serialize, Deserialize)]
struct RecoverStateV3 {
    stpe: StpeState,
    unsupported_m: f64,
    last_dist: Option<f64>,
    cuts: u32,
    fix: Option<FixV3>,
    unheld: VecDeque<RecentAnswer>,
}

/// `Fix` before `agreed_since`.
#[derive(Clone, Copy, Serialize, Deserialize)]
struct FixV3 {
    centre: [f64; 2],
    pos: [f64; 2],
    dist: f64,
}

impl From<RecoverStateV3> for RecoverState {
    fn from(RecoverStateV3 { stpe, unsupported_m, last_dist, cuts, fix, unheld }: RecoverStateV3) -> Self {
        // A fix of that version reads as a fresh one: confirmed over 0 m.
        let fix = fix.map(|FixV3 { centre, pos, dist }| Fix { centre, pos, dist, agreed_since: dist });
        RecoverState { stpe, unsupported_m, last_dist, cuts, fix, unheld }
    }
}

fn internal(e: impl std::fmt::Display) -> AppError {
    AppError::internal(format!("cannot encode a session state: {e}"))
}

fn unreadable(e: &dyn std::fmt::Display) -> AppError {
    AppError::internal(format!("stored session state is unreadable: {e}"))
}

/// The whole state, for stores that keep no window rows.
pub fn encode(state: &SessionState) -> Result<Vec<u8>, AppError> {
    postcard::to_extend(state, vec![POSTCARD_V4]).map_err(internal)
}

/// The split form of `state` after an update that applied the queries `new_seqs` (ascending).
/// `prev_from` is the session's stored `window_from_seq` (`None` before its first split state).
/// States without a window (refiners `none`, `pf`) are stored whole.
pub fn encode_split(
    state: &mut SessionState,
    prev_from: Option<u64>,
    new_seqs: &[u64],
) -> Result<EncodedState, AppError> {
    let whole = |state: &SessionState| Ok(EncodedState { state: encode(state)?, ..Default::default() });
    let Some(st) = state.filter.stpe_window_mut() else { return whole(state) };
    let (Some(front), Some(&first_new)) = (st.window.front().map(|q| q.seq), new_seqs.first()) else {
        return whole(state);
    };
    // Rows start at the first window query written to a row; queries before it (from a state
    // stored whole) stay inline until they leave the window. Once the inline ones are gone the
    // start follows the window's front, so the store reads at most the window's rows.
    let from = prev_from.unwrap_or(first_new).max(front);
    let split_at = st.window.partition_point(|q| q.seq < from);
    let rows = st.window.split_off(split_at);
    let mut entries = Vec::new();
    let mut offsets = Vec::with_capacity(rows.len());
    for q in &rows {
        offsets.push(q.seq - from);
        if new_seqs.binary_search(&q.seq).is_ok() {
            entries.push((q.seq, postcard::to_allocvec(q).map_err(internal)?));
        }
    }
    let bytes =
        postcard::to_extend(&SplitRef { state, rows_from: from, row_offsets: &offsets }, vec![SPLIT_V4]);
    // Put the window back whole before reporting any error: the caller's state is unchanged.
    if let Some(st) = state.filter.stpe_window_mut() {
        st.window.extend(rows);
    }
    Ok(EncodedState { state: bytes.map_err(internal)?, window_from_seq: Some(from), entries })
}

/// The state stored as `bytes`, in any format; `rows` are the session's `(seq, window entry)`
/// rows from its `window_from_seq` on, ascending (ignored by the whole and JSON formats).
pub fn decode(bytes: &[u8], rows: &[(u64, Vec<u8>)]) -> Result<SessionState, AppError> {
    fn read<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, AppError> {
        postcard::from_bytes(&bytes[1..]).map_err(|e| unreadable(&e))
    }
    /// A split state of an older version, its state brought up to date.
    fn older<S: serde::de::DeserializeOwned + Into<SessionState>>(bytes: &[u8]) -> Result<Split, AppError> {
        let Split::<S> { state, rows_from, row_offsets } = read(bytes)?;
        Ok(Split { state: state.into(), rows_from, row_offsets })
    }
    match bytes.first() {
        Some(&POSTCARD_V4) => read(bytes),
        Some(&POSTCARD_V3) => read::<SessionStateV3>(bytes).map(Into::into),
        Some(&POSTCARD_V2) => read::<SessionStateV2>(bytes).map(Into::into),
        Some(&POSTCARD_V1) => read::<SessionStateV1>(bytes).map(Into::into),
        Some(&SPLIT_V4) => with_window_rows(read(bytes)?, rows),
        Some(&SPLIT_V3) => with_window_rows(older::<SessionStateV3>(bytes)?, rows),
        Some(&SPLIT_V2) => with_window_rows(older::<SessionStateV2>(bytes)?, rows),
        Some(&SPLIT_V1) => with_window_rows(older::<SessionStateV1>(bytes)?, rows),
        Some(b'{') => serde_json::from_slice(bytes).map_err(|e| unreadable(&e)),
        Some(other) => Err(unreadable(&format!("unknown format byte {other}"))),
        None => Err(unreadable(&"empty")),
    }
}

/// A split state with its window queries read back from `rows` (see [`decode`]).
fn with_window_rows(split: Split, rows: &[(u64, Vec<u8>)]) -> Result<SessionState, AppError> {
    let mut state = split.state;
    let Some(st) = state.filter.stpe_window_mut() else {
        return Err(unreadable(&"a split state of a refiner without a window"));
    };
    let mut rows = rows.iter().peekable();
    for off in split.row_offsets {
        let seq = split.rows_from.checked_add(off).ok_or_else(|| unreadable(&"window row past u64"))?;
        // Rows come ascending; skip those the window no longer holds.
        while rows.next_if(|(s, _)| *s < seq).is_some() {}
        let Some((_, entry)) = rows.next_if(|(s, _)| *s == seq) else {
            return Err(unreadable(&format!("the window entry of query {seq} is missing")));
        };
        let q: WindowQuery = postcard::from_bytes(entry).map_err(|e| unreadable(&e))?;
        if q.seq != seq || st.window.back().is_some_and(|b| b.seq >= seq) {
            return Err(unreadable(&format!("the window entry of query {seq} is out of place")));
        }
        st.window.push_back(q);
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;
    use l2rsi_core::refine::stpe::trim_window;
    use l2rsi_core::refine::{RecentAnswer, Refiner};
    use std::collections::BTreeMap;

    /// Window query `j` with 30 components of awkward floats.
    fn window_query(j: u64) -> WindowQuery {
        WindowQuery {
            seq: j,
            pos: [j as f64 / 3.0, -(j as f64) * 1.1],
            dist: j as f64 * 5.000_000_000_1,
            comps: (0..30)
                .map(|k| {
                    [
                        1.0 / 30.0,
                        691_000.0 + k as f64 / 7.0,
                        5_334_000.0 - k as f64 / 9.0,
                        20.0,
                        20.0 + f64::EPSILON,
                    ]
                    .into()
                })
                .collect(),
        }
    }

    /// A state with every kind of value: the track, the alignment, an STPE window of mixtures
    /// with awkward floats.
    fn busy_state() -> SessionState {
        let mut s = SessionState::new(Refiner::Stpe, 0xDEAD_BEEF_0123_4567);
        s.last_seq = Some(41);
        s.track.pos = [691_234.567_891_234_5, 5_334_567.000_000_1];
        s.track.dist = 1e-300 + 205.1;
        s.track.align.theta = -std::f64::consts::PI;
        s.track.align.sum = [0.1 + 0.2, -0.0];
        if let FilterState::Stpe(st) = &mut s.filter {
            st.window.extend((0..50u64).map(window_query));
        }
        s.recent_answers.extend((37..42u64).map(|j| RecentAnswer {
            pos: [j as f64 / 3.0, -(j as f64) * 1.1],
            answer: [691_000.0 + j as f64 * 20.0, 5_334_000.000_1],
        }));
        s
    }

    /// `filter` as an earlier version stored it, its `stpe-recover` state converted by `recover`.
    fn filter_of<R>(filter: &FilterState, recover: impl FnOnce(RecoverState) -> R) -> FilterStateOf<R> {
        match filter.clone() {
            FilterState::None => FilterStateOf::None,
            FilterState::Stpe(s) => FilterStateOf::Stpe(s),
            FilterState::Pf(s) => FilterStateOf::Pf(s),
            FilterState::StpeRecover(r) => FilterStateOf::StpeRecover(recover(r)),
        }
    }

    /// `state` as a version since `recent_answers` stored it, its `stpe-recover` state converted
    /// by `recover`.
    fn state_of<R>(
        s: &SessionState,
        recover: impl FnOnce(RecoverState) -> R,
    ) -> SessionStateOf<FilterStateOf<R>> {
        SessionStateOf {
            seed: s.seed,
            last_seq: s.last_seq,
            track: s.track.clone(),
            filter: filter_of(&s.filter, recover),
            recent_answers: s.recent_answers.clone(),
        }
    }

    /// `RecoverState` as versions before its `fix` stored it.
    fn recover_v2(RecoverState { stpe, unsupported_m, last_dist, cuts, .. }: RecoverState) -> RecoverStateV2 {
        RecoverStateV2 { stpe, unsupported_m, last_dist, cuts }
    }

    /// `state` as versions before `RecoverState::fix` stored it: whole (format 3) and split
    /// (format 4, from `split`, a split state of the current format).
    fn v2_bytes(state: &SessionState, split: &[u8]) -> (Vec<u8>, Vec<u8>) {
        older_bytes(state, split, |s| state_of(s, recover_v2), (POSTCARD_V2, SPLIT_V2))
    }

    /// `state` as versions before `Fix::agreed_since` stored it: whole (format 5) and split
    /// (format 6, from `split`, a split state of the current format).
    fn v3_bytes(state: &SessionState, split: &[u8]) -> (Vec<u8>, Vec<u8>) {
        let v3 = |RecoverState { stpe, unsupported_m, last_dist, cuts, fix, unheld }: RecoverState| {
            let fix = fix.map(|Fix { centre, pos, dist, .. }| FixV3 { centre, pos, dist });
            RecoverStateV3 { stpe, unsupported_m, last_dist, cuts, fix, unheld }
        };
        older_bytes(state, split, |s| state_of(s, v3), (POSTCARD_V3, SPLIT_V3))
    }

    /// `busy`'s session as an `stpe-recover` one: its window, `fix`, and every other field set.
    fn recover_session(
        busy: SessionState,
        window: StpeState,
        fix: Fix,
        last_dist: f64,
        cuts: u32,
    ) -> SessionState {
        let recover = RecoverState {
            stpe: window,
            unsupported_m: 0.1 + 0.2,
            last_dist: Some(last_dist),
            cuts,
            fix: Some(fix),
            unheld: [RecentAnswer { pos: [0.5, 1.0 / 7.0], answer: [691_040.0, 5_334_040.0] }].into(),
        };
        SessionState { filter: FilterState::StpeRecover(recover), ..busy }
    }

    /// `s` encoded split with queries 30..50 in rows (query 49 new), and those rows.
    fn split_with_rows(s: &SessionState) -> (EncodedState, Vec<(u64, Vec<u8>)>) {
        let mut live = s.clone();
        let enc = encode_split(&mut live, Some(30), &[49]).unwrap();
        let rows = (30..50u64).map(|j| (j, postcard::to_allocvec(&window_query(j)).unwrap())).collect();
        (enc, rows)
    }

    #[test]
    fn states_of_the_version_before_agreed_since_read_with_a_fresh_fix() {
        // A fix confirmed over 300 m of agreeing trusted answers.
        let busy = busy_state();
        let FilterState::Stpe(window) = busy.filter.clone() else { unreachable!() };
        let fix = Fix {
            centre: [691_020.0, 5_334_040.0],
            pos: [1.0 / 3.0, 2.5],
            dist: 512.25,
            agreed_since: 212.25,
        };
        let s = recover_session(busy, window, fix, 512.25, 2);
        let (enc, rows) = split_with_rows(&s);
        assert_eq!(decode(&enc.state, &rows).unwrap(), s, "the current format keeps agreed_since");
        let (whole, split) = v3_bytes(&s, &enc.state);
        assert_eq!((whole[0], split[0]), (POSTCARD_V3, SPLIT_V3));
        // Read back, the fix is where it was but fresh (confirmed over 0 m); all else is kept.
        let mut fresh = s.clone();
        if let FilterState::StpeRecover(r) = &mut fresh.filter {
            r.fix = Some(Fix { agreed_since: 512.25, ..fix });
        }
        for (name, got) in
            [("whole", decode(&whole, &[]).unwrap()), ("split", decode(&split, &rows).unwrap())]
        {
            assert_eq!(got, fresh, "{name}");
            let FilterState::StpeRecover(r) = &got.filter else { unreachable!() };
            assert_eq!(r.fix.map(|f| f.confirmed_m()), Some(0.0), "{name}");
        }
        // The other refiners' states read unchanged, and damaged old bytes are refused.
        let stpe = busy_state();
        let (enc, _) = split_with_rows(&stpe);
        let (whole, split) = v3_bytes(&stpe, &enc.state);
        assert_eq!(decode(&whole, &[]).unwrap(), stpe);
        assert_eq!(decode(&split, &rows).unwrap(), stpe);
        assert!(decode(&whole[..whole.len() / 2], &[]).unwrap_err().to_string().contains("unreadable"));
    }

    /// `state` whole and `split` (a split state of the current format) rewritten as an older
    /// version stored them: each state converted by `old`, under format bytes `whole`/`split`.
    fn older_bytes<S: Serialize>(
        state: &SessionState,
        split: &[u8],
        old: impl Fn(&SessionState) -> S,
        (whole_byte, split_byte): (u8, u8),
    ) -> (Vec<u8>, Vec<u8>) {
        let whole = postcard::to_extend(&old(state), vec![whole_byte]).unwrap();
        let Split { state: inline, rows_from, row_offsets } =
            postcard::from_bytes::<Split>(&split[1..]).unwrap();
        let split = postcard::to_extend(
            &SplitRef { state: &old(&inline), rows_from, row_offsets: &row_offsets },
            vec![split_byte],
        )
        .unwrap();
        (whole, split)
    }

    #[test]
    fn states_of_the_version_before_the_recover_fix_read_without_it() {
        // An stpe-recover session with a window, a fix, answers before the hold and every other
        // field set.
        let busy = busy_state();
        let FilterState::Stpe(window) = busy.filter.clone() else { unreachable!() };
        let fix =
            Fix { centre: [691_020.0, 5_334_040.0], pos: [1.0 / 3.0, 2.5], dist: 0.1, agreed_since: 0.1 };
        let s = recover_session(busy, window, fix, 205.1, 3);
        let (enc, rows) = split_with_rows(&s);
        assert_eq!(enc.state[0], SPLIT_V4);
        assert_eq!(decode(&enc.state, &rows).unwrap(), s, "the current split format keeps the fix");
        assert_eq!(decode(&encode(&s).unwrap(), &[]).unwrap(), s, "and so does the whole one");
        let (whole, split) = v2_bytes(&s, &enc.state);
        let mut without = s.clone();
        if let FilterState::StpeRecover(r) = &mut without.filter {
            (r.fix, r.unheld) = (None, VecDeque::new());
        }
        assert_eq!(decode(&whole, &[]).unwrap(), without);
        assert_eq!(decode(&split, &rows).unwrap(), without);
        // The other refiners' states read unchanged.
        let stpe = busy_state();
        let (enc, _) = split_with_rows(&stpe);
        let (whole, split) = v2_bytes(&stpe, &enc.state);
        assert_eq!(decode(&whole, &[]).unwrap(), stpe);
        assert_eq!(decode(&split, &rows).unwrap(), stpe);
        assert!(decode(&whole[..whole.len() / 2], &[]).unwrap_err().to_string().contains("unreadable"));
    }

    /// `state` as versions before `recent_answers` stored it: whole (format 1) and split
    /// (format 2, from `split`, a split state of the current format).
    fn v1_bytes(state: &SessionState, split: &[u8]) -> (Vec<u8>, Vec<u8>) {
        let v1 = |s: &SessionState| SessionStateV1 {
            seed: s.seed,
            last_seq: s.last_seq,
            track: s.track.clone(),
            filter: filter_of(&s.filter, recover_v2),
        };
        older_bytes(state, split, v1, (POSTCARD_V1, SPLIT_V1))
    }

    #[test]
    fn states_of_the_version_before_recent_answers_read_without_them() {
        let s = busy_state();
        assert!(!s.recent_answers.is_empty());
        let mut live = s.clone();
        let enc = encode_split(&mut live, Some(30), &[49]).unwrap();
        let rows: Vec<(u64, Vec<u8>)> =
            (30..50u64).map(|j| (j, postcard::to_allocvec(&window_query(j)).unwrap())).collect();
        assert_eq!(decode(&enc.state, &rows).unwrap(), s, "the current split format keeps them");
        let (whole, split) = v1_bytes(&s, &enc.state);
        let without = SessionState { recent_answers: Default::default(), ..s.clone() };
        assert_eq!(decode(&whole, &[]).unwrap(), without);
        assert_eq!(decode(&split, &rows).unwrap(), without);
        // Rewritten in the current format, they read back the same.
        assert_eq!(decode(&encode(&without).unwrap(), &[]).unwrap(), without);
        // The old formats are refused when damaged, as the new ones are.
        assert!(decode(&whole[..whole.len() / 2], &[]).unwrap_err().to_string().contains("unreadable"));
    }

    #[test]
    fn states_round_trip_bit_for_bit_and_smaller_than_json() {
        let s = busy_state();
        let bytes = encode(&s).unwrap();
        assert_eq!(bytes[0], POSTCARD_V4);
        assert_eq!(decode(&bytes, &[]).unwrap(), s);
        let json = serde_json::to_vec(&s).unwrap();
        eprintln!("state at L = 50, 30 components each: postcard {} B, JSON {} B", bytes.len(), json.len());
        // 8 bytes per f64 instead of ~17 characters and the field names.
        assert!(bytes.len() * 10 < json.len() * 7, "{} vs {}", bytes.len(), json.len());
    }

    #[test]
    fn json_states_of_earlier_versions_still_read() {
        let s = busy_state();
        let json = serde_json::to_vec(&s).unwrap();
        assert_eq!(decode(&json, &[]).unwrap(), s);
        // Rewritten compactly, it reads back the same.
        assert_eq!(decode(&encode(&decode(&json, &[]).unwrap()).unwrap(), &[]).unwrap(), s);
    }

    #[test]
    fn damaged_states_are_refused_not_misread() {
        let bytes = encode(&busy_state()).unwrap();
        for bad in [&b""[..], &b"\x09abc"[..], &bytes[..bytes.len() / 2], &b"{not json"[..]] {
            let e = decode(bad, &[]).unwrap_err();
            assert!(e.to_string().contains("unreadable"), "{e}");
        }
    }

    /// A session's rows as a SQL store keeps them: the window entry each query wrote, by seq.
    #[derive(Default)]
    struct Rows(BTreeMap<u64, Vec<u8>>);

    impl Rows {
        fn from(&self, from: Option<u64>) -> Vec<(u64, Vec<u8>)> {
            from.map(|f| self.0.range(f..).map(|(s, e)| (*s, e.clone())).collect()).unwrap_or_default()
        }
    }

    /// Drives a window through `steps` queries (trimming by count and distance, with a cut like
    /// stpe-recover's now and then) and stores each state split, as the SQL stores do; every
    /// stored state must read back equal to the live one.
    fn drive(mut state: SessionState, first_seq: u64, steps: u64, batch: u64) -> (Rows, usize) {
        let mut rows = Rows::default();
        let mut from = None;
        let mut max_state = 0;
        let mut seq = first_seq;
        let mut stored = encode(&state).unwrap();
        while seq < first_seq + steps {
            let news: Vec<u64> = (seq..(seq + batch).min(first_seq + steps)).collect();
            // What the store hands the update: the state and the rows from `window_from_seq`.
            let mut live = decode(&stored, &rows.from(from)).unwrap();
            assert_eq!(live, state, "state read back at seq {seq}");
            for &j in &news {
                let st = live.filter.stpe_window_mut().unwrap();
                st.window.push_back(window_query(j));
                trim_window(&mut st.window, j, j as f64 * 5.000_000_000_1, 50, 250.0);
                if j % 37 == 0 {
                    // A cut: keep the last 60 m only.
                    let d = j as f64 * 5.000_000_000_1;
                    st.window.retain(|q| d - q.dist <= 60.0);
                }
            }
            let enc = encode_split(&mut live, from, &news).unwrap();
            assert_eq!(enc.state[0], SPLIT_V4);
            for (s, e) in enc.entries {
                assert!(news.contains(&s));
                rows.0.insert(s, e);
            }
            max_state = max_state.max(enc.state.len());
            stored = enc.state;
            from = enc.window_from_seq;
            state = live;
            seq += batch;
        }
        assert_eq!(decode(&stored, &rows.from(from)).unwrap(), state);
        (rows, max_state)
    }

    #[test]
    fn split_states_continue_bit_for_bit_and_stay_small() {
        let fresh = SessionState::new(Refiner::Stpe, 7);
        for batch in [1, 3, 16] {
            let (rows, max_state) = drive(fresh.clone(), 100, 200, batch);
            // One query per update: each writes its entry. In larger batches a cut can drop a
            // batch's first queries before they are stored: those write none.
            let written = rows.0.len();
            assert!(
                written == 200 || (batch > 1 && (180..200).contains(&written)),
                "{written} (batch {batch})"
            );
            // The state no longer grows with the window: the track, scalars and ≤ 50 offsets.
            assert!(max_state < 200, "split state of {max_state} B (batch {batch})");
        }
        let mut recover = SessionState::new(Refiner::StpeRecover, 7);
        recover.track.pos = [1.5, -2.5];
        drive(recover, 0, 120, 2);
    }

    #[test]
    fn whole_states_migrate_keeping_their_window_inline_until_it_leaves() {
        // A session stored whole (or as JSON) by an earlier version, with 50 window queries.
        let (rows, max_state) = drive(busy_state(), 50, 120, 1);
        assert_eq!(rows.0.keys().next(), Some(&50), "old window queries are not rewritten as rows");
        assert!(max_state > 50_000, "the first split state still holds the old window inline");
        // With the old window gone, the state is small again (checked inside `drive` by equality).
    }

    #[test]
    fn a_missing_or_misplaced_window_row_is_refused_not_misread() {
        let (rows, _) = drive(SessionState::new(Refiner::Stpe, 1), 0, 30, 1);
        let mut state = decode(&encode(&SessionState::new(Refiner::Stpe, 1)).unwrap(), &[]).unwrap();
        state.filter.stpe_window_mut().unwrap().window.extend((0..30).map(window_query));
        let enc = encode_split(&mut state, Some(0), &[29]).unwrap();
        let all = rows.from(Some(0));
        assert_eq!(decode(&enc.state, &all).unwrap(), state);
        let mut missing = all.clone();
        missing.remove(12);
        assert!(decode(&enc.state, &missing).unwrap_err().to_string().contains("query 12 is missing"));
        let mut swapped = all.clone();
        swapped[3].1 = swapped[4].1.clone();
        assert!(decode(&enc.state, &swapped).unwrap_err().to_string().contains("out of place"));
        assert!(decode(&enc.state, &[]).unwrap_err().to_string().contains("unreadable"));
    }

    #[test]
    fn states_without_a_window_are_stored_whole() {
        for refiner in [Refiner::None, Refiner::Pf] {
            let mut s = SessionState::new(refiner, 3);
            let enc = encode_split(&mut s, None, &[0]).unwrap();
            assert_eq!((enc.state[0], enc.window_from_seq, enc.entries.len()), (POSTCARD_V4, None, 0));
            assert_eq!(decode(&enc.state, &[]).unwrap(), s);
        }
    }
}
