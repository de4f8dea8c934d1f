//! How a session's refinement state is stored: one format byte, then the state in `postcard`
//! (every `f64` kept bit for bit, so a session continues exactly after a restart or on another
//! replica). States written before the format byte existed are JSON objects (they start with
//! `{`): they are read as such and rewritten compactly by the session's next query, so stored
//! sessions migrate without a pause.
//!
//! A full STPE window (L = 50 queries of 30 components each) is 61 KB here against 102 KB of
//! JSON (the test below prints both).

use super::AppError;
use l2rsi_core::refine::SessionState;

/// Format byte of a `postcard` state.
const POSTCARD_V1: u8 = 1;

/// The bytes stored for `state`.
pub fn encode(state: &SessionState) -> Result<Vec<u8>, AppError> {
    let out = vec![POSTCARD_V1];
    postcard::to_extend(state, out)
        .map_err(|e| AppError::internal(format!("cannot encode a session state: {e}")))
}

/// The state stored as `bytes`, in either format.
pub fn decode(bytes: &[u8]) -> Result<SessionState, AppError> {
    let unreadable =
        |e: &dyn std::fmt::Display| AppError::internal(format!("stored session state is unreadable: {e}"));
    match bytes.first() {
        Some(&POSTCARD_V1) => postcard::from_bytes(&bytes[1..]).map_err(|e| unreadable(&e)),
        Some(b'{') => serde_json::from_slice(bytes).map_err(|e| unreadable(&e)),
        Some(other) => Err(unreadable(&format!("unknown format byte {other}"))),
        None => Err(unreadable(&"empty")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use l2rsi_core::refine::{FilterState, Refiner};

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
            for j in 0..50u64 {
                st.window.push_back(l2rsi_core::refine::stpe::WindowQuery {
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
                });
            }
        }
        s
    }

    #[test]
    fn states_round_trip_bit_for_bit_and_smaller_than_json() {
        let s = busy_state();
        let bytes = encode(&s).unwrap();
        assert_eq!(bytes[0], POSTCARD_V1);
        assert_eq!(decode(&bytes).unwrap(), s);
        let json = serde_json::to_vec(&s).unwrap();
        eprintln!("state at L = 50, 30 components each: postcard {} B, JSON {} B", bytes.len(), json.len());
        // 8 bytes per f64 instead of ~17 characters and the field names.
        assert!(bytes.len() * 10 < json.len() * 7, "{} vs {}", bytes.len(), json.len());
    }

    #[test]
    fn json_states_of_earlier_versions_still_read() {
        let s = busy_state();
        let json = serde_json::to_vec(&s).unwrap();
        assert_eq!(decode(&json).unwrap(), s);
        // Rewritten compactly, it reads back the same.
        assert_eq!(decode(&encode(&decode(&json).unwrap()).unwrap()).unwrap(), s);
    }

    #[test]
    fn damaged_states_are_refused_not_misread() {
        let bytes = encode(&busy_state()).unwrap();
        for bad in [&b""[..], &b"\x07abc"[..], &bytes[..bytes.len() / 2], &b"{not json"[..]] {
            let e = decode(bad).unwrap_err();
            assert!(e.to_string().contains("unreadable"), "{e}");
        }
    }
}
