#![no_main]
use l2rsi_core::lidar::lzf;
use libfuzzer_sys::fuzz_target;

// Decompression of arbitrary streams never panics; compression round-trips.
fuzz_target!(|data: &[u8]| {
    let Some((head, rest)) = data.split_first_chunk::<2>() else { return };
    let expected = u16::from_le_bytes(*head) as usize;
    if let Ok(out) = lzf::decompress(rest, expected) {
        assert_eq!(out.len(), expected);
    }
    let c = lzf::compress(rest);
    assert_eq!(lzf::decompress(&c, rest.len()).expect("own stream decodes"), rest);
});
