//! A conservative chroma prefilter: finds the stretches of a YUYV row in which no pixel pair
//! can belong to any class, 8 pairs (32 bytes) at a time, so that the tracker's per-pixel
//! lookups run only where a class may be.
//!
//! A pair belongs to a class only if `u_table[U] & v_table[V] != 0`. The prefilter folds the
//! class bits to 8 (bit c → bit c mod 8) and splits each 256-entry table into two 16-entry
//! nibble tables, `lo[b & 15]` and `hi[b >> 4]`, each the OR of the folded masks over the
//! other nibble. `lo[b & 15] & hi[b >> 4]` is then a superset of the folded `table[b]`, and
//! 16-entry tables are what one byte shuffle looks up for 32 bytes at once (AVX2). A chunk
//! the prefilter clears holds no class pixel, so skipping it changes nothing; a chunk it
//! passes is classified exactly as before. Tracking output is identical with and without it
//! (tested), only faster.

use crate::table::ColorTable;

/// Bytes per chunk the prefilter decides at once (8 YUYV pairs).
pub const CHUNK: usize = 32;

/// The prefilter of one colour table.
#[derive(Debug, Clone)]
pub struct Prefilter {
    u_lo: [u8; 16],
    u_hi: [u8; 16],
    v_lo: [u8; 16],
    v_hi: [u8; 16],
    simd: bool,
}

fn fold(mask: u32) -> u8 {
    (mask | mask >> 8 | mask >> 16 | mask >> 24) as u8
}

fn nibble_tables(table: &[u32; 256]) -> ([u8; 16], [u8; 16]) {
    let (mut lo, mut hi) = ([0u8; 16], [0u8; 16]);
    for (b, &m) in table.iter().enumerate() {
        let f = fold(m);
        lo[b & 15] |= f;
        hi[b >> 4] |= f;
    }
    (lo, hi)
}

impl Prefilter {
    /// The prefilter of `table`; it is used only where the CPU has AVX2 (elsewhere the plain
    /// lookups are as fast as the scalar form of the test).
    pub fn new(table: &ColorTable) -> Self {
        let (u_lo, u_hi) = nibble_tables(&table.u);
        let (v_lo, v_hi) = nibble_tables(&table.v);
        Self {
            u_lo,
            u_hi,
            v_lo,
            v_hi,
            simd: simd_available(),
        }
    }

    /// The prefilter of `table` where this CPU runs it, else `None`.
    pub fn usable(table: &ColorTable) -> Option<Self> {
        Some(Self::new(table)).filter(Self::active)
    }

    /// Whether the fast path is available on this CPU.
    pub fn active(&self) -> bool {
        self.simd
    }

    /// Whether the pair with chroma `u`, `v` may belong to a class (the definition the SIMD
    /// form computes).
    pub fn pair_may_match(&self, u: u8, v: u8) -> bool {
        let mu = self.u_lo[usize::from(u & 15)] & self.u_hi[usize::from(u >> 4)];
        let mv = self.v_lo[usize::from(v & 15)] & self.v_hi[usize::from(v >> 4)];
        mu & mv != 0
    }

    /// Scalar form of [`Self::chunk_may_match`].
    pub fn chunk_may_match_scalar(&self, chunk: &[u8]) -> bool {
        chunk
            .chunks_exact(4)
            .any(|px| self.pair_may_match(px[1], px[3]))
    }

    /// Whether any of the 8 pairs in `chunk` (exactly [`CHUNK`] bytes) may belong to a class.
    pub fn chunk_may_match(&self, chunk: &[u8]) -> bool {
        assert_eq!(chunk.len(), CHUNK, "a prefilter chunk is {CHUNK} bytes");
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: `simd` is set only when the CPU reports AVX2; the slice is CHUNK bytes.
            return unsafe { self.chunk_avx2(chunk.as_ptr()) };
        }
        self.chunk_may_match_scalar(chunk)
    }

    /// The first pair index at or after `pair` whose 8-pair chunk may hold a class pixel,
    /// skipping whole chunks the prefilter clears; `line` is one row of `pairs` YUYV pairs.
    /// A final chunk of fewer than 8 pairs is never skipped.
    pub fn skip(&self, line: &[u8], pair: usize, pairs: usize) -> usize {
        assert!(line.len() >= pairs * 4, "a row of {pairs} pairs");
        #[cfg(target_arch = "x86_64")]
        if self.simd {
            // SAFETY: AVX2 is present (`simd`), and every chunk read lies within `line`.
            return unsafe { self.skip_avx2(line, pair, pairs) };
        }
        pair
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn skip_avx2(&self, line: &[u8], mut pair: usize, pairs: usize) -> usize {
        while pair + 8 <= pairs {
            // SAFETY: the chunk [pair*4, pair*4 + 32) lies within `line` (checked by `skip`).
            if unsafe { self.chunk_avx2(line.as_ptr().add(pair * 4)) } {
                break;
            }
            pair += 8;
        }
        pair
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn chunk_avx2(&self, p: *const u8) -> bool {
        use std::arch::x86_64::*;
        // SAFETY (whole body): the caller guarantees CHUNK readable bytes at `p`; the tables
        // are 16-byte arrays read unaligned.
        unsafe {
            let x = _mm256_loadu_si256(p.cast());
            let nib = _mm256_set1_epi8(0x0f);
            let lo = _mm256_and_si256(x, nib);
            let hi = _mm256_and_si256(_mm256_srli_epi16(x, 4), nib);
            let table =
                |t: &[u8; 16]| _mm256_broadcastsi128_si256(_mm_loadu_si128(t.as_ptr().cast()));
            let mu = _mm256_and_si256(
                _mm256_shuffle_epi8(table(&self.u_lo), lo),
                _mm256_shuffle_epi8(table(&self.u_hi), hi),
            );
            let mv = _mm256_and_si256(
                _mm256_shuffle_epi8(table(&self.v_lo), lo),
                _mm256_shuffle_epi8(table(&self.v_hi), hi),
            );
            // each pair is Y0 U Y1 V: move its V mask (byte 3) under its U mask (byte 1);
            // pairs never straddle the 128-bit lanes the shift works within
            let both = _mm256_and_si256(mu, _mm256_srli_si256(mv, 2));
            let sel = _mm256_and_si256(both, _mm256_set1_epi32(0x0000_ff00));
            _mm256_testz_si256(sel, sel) == 0
        }
    }
}

fn simd_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        if std::env::var_os("DUALCAM_TRACKER_NO_SIMD").is_some() {
            return false;
        }
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(seed: u64) -> ColorTable {
        // random boxes for 10 classes (more than 8, so the folding is exercised)
        let mut s = seed;
        let mut next = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let mut t = ColorTable {
            classes: Vec::new(),
            y: [0; 256],
            u: [0; 256],
            v: [0; 256],
        };
        for c in 0..10 {
            for arr in [&mut t.y, &mut t.u, &mut t.v] {
                let a = (next() % 256) as usize;
                let b = (a + (next() % 60) as usize).min(255);
                for m in &mut arr[a..=b] {
                    *m |= 1 << c;
                }
            }
        }
        t
    }

    #[test]
    fn the_nibble_test_is_a_superset_of_the_table() {
        for seed in 1..20 {
            let t = table(seed * 7919);
            let p = Prefilter::new(&t);
            for u in 0..=255u8 {
                for v in 0..=255u8 {
                    if t.u[usize::from(u)] & t.v[usize::from(v)] != 0 {
                        assert!(p.pair_may_match(u, v), "seed {seed}: U {u} V {v} missed");
                    }
                }
            }
        }
    }

    #[test]
    fn simd_and_scalar_chunks_agree() {
        let t = table(42);
        let p = Prefilter::new(&t);
        if !p.active() {
            eprintln!("skipped: no AVX2 here");
            return;
        }
        let mut s = 0x9e37_79b9_7f4a_7c15u64;
        let mut buf = [0u8; CHUNK];
        let (mut yes, mut no) = (0, 0);
        for i in 0..200_000 {
            for b in &mut buf {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                *b = s as u8;
            }
            // sparse chunks: mostly one live pair, so single lanes are tested
            if i % 2 == 0 {
                let keep = (s as usize >> 8) % 8;
                for (k, px) in buf.chunks_exact_mut(4).enumerate() {
                    if k != keep {
                        px[1] = 0;
                        px[3] = 0;
                    }
                }
            }
            let want = p.chunk_may_match_scalar(&buf);
            assert_eq!(p.chunk_may_match(&buf), want, "chunk {buf:?}");
            if want {
                yes += 1;
            } else {
                no += 1;
            }
        }
        assert!(
            yes > 1000 && no > 1000,
            "both outcomes exercised: {yes} / {no}"
        );
    }
}
