//! The one random source of the simulator: xoshiro256++ (Blackman & Vigna 2018), seeded
//! explicitly through SplitMix64, with its own portable uniform and normal draws. Integer
//! arithmetic only, no platform- or version-dependent sampling code in between: the same
//! (seed, stream) gives the same draws on every machine. It replaced ChaCha8, whose block
//! generator cost five times as many instructions a draw (a realistic flight makes 200,000
//! of them); a simulator needs statistical quality (xoshiro256++ passes BigCrush), not secrecy.

mod ziggurat;

#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
}

/// SplitMix64 (Steele, Lea & Flood 2014): a bijection of its counter, to spread seeds.
fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A draw's strip (its low 8 bits) and signed uniform in [-1, 1) (its top 53).
#[inline(always)]
fn ziggurat_point(bits: u64) -> (usize, f64) {
    let u = (bits >> 11) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0;
    ((bits & 0xff) as usize, u)
}

impl Rng {
    /// Stream 0 of `seed`.
    pub fn new(seed: u64) -> Self {
        Self::stream(seed, 0)
    }

    /// Stream `stream` of `seed`: independent streams for, e.g., the runs of one campaign. The
    /// state's first half comes from the seed's SplitMix64 sequence and the second from the
    /// stream's (each a bijection), so distinct (seed, stream) pairs start from distinct
    /// states; the first 16 outputs are dropped so that states sharing a half decorrelate.
    pub fn stream(seed: u64, stream: u64) -> Self {
        let (mut a, mut b) = (seed, stream ^ 0x6A09_E667_F3BC_C909);
        let mut r = Self {
            s: [
                splitmix64(&mut a),
                splitmix64(&mut a),
                splitmix64(&mut b),
                splitmix64(&mut b),
            ],
        };
        if r.s == [0; 4] {
            r.s[0] = 1;
        }
        for _ in 0..16 {
            r.next_u64();
        }
        r
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let out = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        out
    }

    /// Uniform in [0, 1), 53 bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi) (lo when the range is empty).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal by the ziggurat (Marsaglia & Tsang 2000, in Doornik's 2005 form, 256
    /// strips, tables in [`ziggurat`]): one 64-bit draw gives the strip (its low 8 bits) and a
    /// signed uniform (its top 53); 99 % of draws land inside their strip's rectangle and cost a
    /// multiply and a compare. Only the wedges (1 %: one `exp`) and the tail beyond 3.65 (0.03 %:
    /// two `ln` a try) call the libm. The polar Box–Muller it replaces (a `ln`, a root and a
    /// division per pair, a fifth of the pairs rejected) was a seventh of a realistic flight.
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let bits = self.next_u64();
        let (i, u) = ziggurat_point(bits);
        if u.abs() < ziggurat::RATIO[i] {
            return u * ziggurat::X[i];
        }
        self.normal_outside(i, u)
    }

    /// The 1 % of draws outside their strip's rectangle: the wedge's test, the tail, or a new
    /// try (out of line, so that the common case inlines with no spills).
    #[cold]
    #[inline(never)]
    fn normal_outside(&mut self, mut i: usize, mut u: f64) -> f64 {
        use ziggurat::{F, R, RATIO, X};
        loop {
            if u.abs() < RATIO[i] {
                return u * X[i];
            }
            if i == 0 {
                return self.normal_tail(R, u < 0.0);
            }
            let x = u * X[i];
            if F[i + 1] + self.uniform() * (F[i] - F[i + 1]) < (-0.5 * x * x).exp() {
                return x;
            }
            (i, u) = ziggurat_point(self.next_u64());
        }
    }

    /// The normal beyond `r` (Marsaglia 1964), signed.
    fn normal_tail(&mut self, r: f64, negative: bool) -> f64 {
        loop {
            // 1 − U is in (0, 1]: no ln(0).
            let x = (1.0 - self.uniform()).ln() / r;
            let y = (1.0 - self.uniform()).ln();
            if -2.0 * y >= x * x {
                return if negative { x - r } else { r - x };
            }
        }
    }

    /// One of `n` choices, uniformly.
    pub fn index(&mut self, n: usize) -> usize {
        ((self.uniform() * n as f64) as usize).min(n.saturating_sub(1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_draws_have_unit_variance() {
        let mut r = Rng::new(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        // Standard errors: 1/√n = 0.0022 for the mean, √(2/n) = 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.015, "{var}");
        // Successive draws are uncorrelated (standard error 1/√(n/2) = 0.0032).
        let pairs = xs.chunks(2).map(|p| p[0] * p[1]).sum::<f64>() / (n / 2) as f64;
        assert!(pairs.abs() < 0.015, "{pairs}");
    }

    /// Φ by Abramowitz & Stegun 7.1.26 (error below 1.5e-7, far under the bounds below).
    fn phi(x: f64) -> f64 {
        let z = x.abs() / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.3275911 * z);
        let poly = t
            * (0.254829592
                + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))));
        let erf = 1.0 - poly * (-z * z).exp();
        0.5 * (1.0 + erf.copysign(x))
    }

    #[test]
    fn normal_draws_follow_the_normal_cdf_into_the_tails() {
        let mut r = Rng::new(11);
        let n = 1_000_000;
        let mut xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        xs.sort_by(f64::total_cmp);
        // Pearson's χ² over 0.1-wide bins on [−4, 4] and the two tails beyond (82 bins, 81
        // degrees of freedom: mean 81, standard deviation 12.7; its 0.01 % point is about 135).
        // Accepting every wedge draw, or a wrong strip table, gives several hundred.
        let edges: Vec<f64> = (-40..=40).map(|k| k as f64 * 0.1).collect();
        let mut chi2 = 0.0;
        let mut prev = (0.0, 0usize);
        for x in edges.iter().copied().chain([f64::INFINITY]) {
            let (p, c) = if x.is_infinite() {
                (1.0, n)
            } else {
                (phi(x), xs.partition_point(|v| *v < x))
            };
            let expected = (p - prev.0) * n as f64;
            chi2 += ((c - prev.1) as f64 - expected).powi(2) / expected;
            prev = (p, c);
        }
        assert!(chi2 < 135.0, "χ² = {chi2}");
        // The tail beyond R = 3.654 (the base strip's own sampler): 2·(1 − Φ(R)) n = 258
        // expected, standard deviation 16 (bounds at 5 of them).
        let tail = xs.iter().filter(|v| v.abs() > 3.654152885361009).count();
        assert!((178..=338).contains(&tail), "{tail}");
        // Its shape: beyond 4.0, 2·(1 − Φ(4)) n = 63 expected, standard deviation 8.
        let far = xs.iter().filter(|v| v.abs() > 4.0).count();
        assert!((31..=95).contains(&far), "{far}");
        assert!(xs.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn the_ziggurat_tables_are_the_normal_curve_and_equal_areas() {
        use ziggurat::{F, R, RATIO, X};
        let v = X[0] * (-0.5 * R * R).exp();
        for i in 0..256 {
            assert!((F[i] - (-0.5 * X[i] * X[i]).exp()).abs() < 1e-15);
            assert!((RATIO[i] - X[i + 1] / X[i]).abs() < 1e-15);
            if i >= 1 {
                // Strip i: the rectangle of width X[i] between F[i] and F[i + 1].
                let area = X[i] * (F[i + 1] - F[i]);
                assert!((area / v - 1.0).abs() < 1e-9, "strip {i}: {area} vs {v}");
            }
        }
        assert_eq!(X[256], 0.0);
    }

    #[test]
    fn xoshiro256pp_matches_the_reference_output() {
        // The reference implementation (prng.di.unimi.it/xoshiro256plusplus.c) from the state
        // {1, 2, 3, 4}: its first outputs.
        let mut r = Rng { s: [1, 2, 3, 4] };
        let first: Vec<u64> = (0..4).map(|_| r.next_u64()).collect();
        assert_eq!(
            first,
            [41943041, 58720359, 3588806011781223, 3591011842654386]
        );
    }

    #[test]
    fn neighbouring_streams_are_uncorrelated() {
        // Runs i and i + 1 of a campaign: the correlation of their normal draws (standard error
        // 1/√n = 0.0032), and of their first draws across many stream pairs.
        let (mut a, mut b) = (Rng::stream(424242, 7), Rng::stream(424242, 8));
        let n = 100_000;
        let c = (0..n).map(|_| a.normal() * b.normal()).sum::<f64>() / n as f64;
        assert!(c.abs() < 0.016, "{c}");
        let m = 20_000;
        let c0 = (0..m)
            .map(|i| Rng::stream(1, i).normal() * Rng::stream(1, i + 1).normal())
            .sum::<f64>()
            / m as f64;
        // Standard error 1/√m = 0.0071.
        assert!(c0.abs() < 0.036, "{c0}");
    }

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(1, 5).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::stream(1, 5).next_u64(), Rng::stream(1, 6).next_u64());
    }
}
