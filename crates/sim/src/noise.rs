//! Deterministic hashing and value noise: every seeded draw in the simulator is a pure function
//! of `(seed, salt, id)` so results do not depend on iteration order or on threads.

/// SplitMix64 finaliser.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a seed, a salt naming the purpose, and an id.
#[inline]
pub fn hash3(seed: u64, salt: u64, id: u64) -> u64 {
    mix64(mix64(seed ^ salt.wrapping_mul(0xD6E8_FEB8_6659_FD93)) ^ id)
}

/// Uniform in `[0, 1)` from a hash.
#[inline]
pub fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A seeded RNG for one entity (ChaCha8, cheap to create).
pub fn rng_for(seed: u64, salt: u64, id: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    rand_chacha::ChaCha8Rng::seed_from_u64(hash3(seed, salt, id))
}

/// The lattice value of [`value_noise`] at integer point `(ix, iy)`, in `[-1, 1)`.
#[inline]
pub fn lattice(seed: u64, ix: i64, iy: i64) -> f64 {
    let h = mix64(
        seed ^ (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
    );
    unit(h) * 2.0 - 1.0
}

/// Smooth value noise in `[-1, 1]` with features of about one lattice unit.
#[inline]
pub fn value_noise(seed: u64, x: f64, y: f64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = lattice(seed, ix, iy);
    let b = lattice(seed, ix + 1, iy);
    let c = lattice(seed, ix, iy + 1);
    let d = lattice(seed, ix + 1, iy + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Two octaves of value noise (finer detail at half amplitude), still roughly in `[-1, 1]`.
#[inline]
pub fn fractal_noise(seed: u64, x: f64, y: f64) -> f64 {
    (value_noise(seed, x, y) + 0.5 * value_noise(seed ^ 0x5151, 2.03 * x + 17.1, 2.03 * y - 9.3)) / 1.5
}
