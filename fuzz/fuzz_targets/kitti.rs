#![no_main]
use libfuzzer_sys::fuzz_target;
mod common;

// The first byte picks where the .bin ends and the .label begins (in 16-byte records).
fuzz_target!(|data: &[u8]| {
    let Some((&k, rest)) = data.split_first() else { return };
    let split = (k as usize * 16).min(rest.len());
    let (bin, label) = rest.split_at(split);
    common::check(l2rsi_core::lidar::parse_kitti(bin, label, &Default::default()));
});
