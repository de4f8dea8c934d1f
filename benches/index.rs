#![allow(clippy::unwrap_used, clippy::expect_used)] // a test or benchmark fails loudly on purpose
fn main() {}
