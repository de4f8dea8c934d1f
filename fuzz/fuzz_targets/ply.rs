#![no_main]
use libfuzzer_sys::fuzz_target;
mod common;

fuzz_target!(|data: &[u8]| {
    common::check(l2rsi_core::lidar::parse_ply(data, &Default::default()));
});
