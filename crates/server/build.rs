//! Rebuilds the crate when what it embeds changes: `include_dir!` embeds `web/` (the dashboard)
//! and `sqlx::migrate!` embeds `migrations/`, and cargo sees neither a new nor a changed file
//! there on its own.
fn main() {
    println!("cargo:rerun-if-changed=../../web");
    println!("cargo:rerun-if-changed=../../migrations");
}
