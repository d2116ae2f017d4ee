//! The pure functions of the channel: seeded draws, log-distance path loss, bit and packet
//! error, delay distributions. Each takes numbers and returns numbers, so each is tested against
//! values worked out by hand.

use murmur_protocol::hash::{splitmix64, unit_interval};
use std::f64::consts::TAU;

/// What a draw is for: each gets its own independent stream for the same link and tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    Loss = 1,
    ShadowA = 2,
    ShadowB = 3,
    PacketError = 4,
    JitterA = 5,
    JitterB = 6,
    /// The sensing model's noise ([`crate::sensing`]): two draws per 2-D quantity.
    SensePositionA = 7,
    SensePositionB = 8,
    SenseVelocityA = 9,
    SenseVelocityB = 10,
}

/// A uniform draw in [0, 1), a pure function of (seed, tick, sender, receiver, stream): a run
/// can be replayed, and every runtime that asks about the same link gets the same answer.
pub fn unit(seed: u64, tick: u32, sender: u32, receiver: u32, stream: Stream) -> f64 {
    let mut z = splitmix64(seed ^ (stream as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93));
    z = splitmix64(z ^ (u64::from(sender) << 32 | u64::from(receiver)));
    z = splitmix64(z ^ u64::from(tick));
    unit_interval(z)
}

/// A standard normal value from two uniforms (Box–Muller).
pub fn standard_normal(u1: f64, u2: f64) -> f64 {
    // 1 − u1 is in (0, 1]: the logarithm stays finite.
    (-2.0 * (1.0 - u1).ln()).sqrt() * (TAU * u2).cos()
}

/// Log-distance path loss, dB: `L0 + 10·n·log10(d / 1 m)`, with distances under the 1 m
/// reference taken as 1 m (the model is not meant for the near field).
pub fn path_loss_db(l0_db: f64, exponent: f64, distance_m: f64) -> f64 {
    l0_db + 10.0 * exponent * distance_m.max(1.0).log10()
}

/// Complementary error function, fractional error below 1.2e-7 everywhere (the Chebyshev
/// fit of Numerical Recipes' `erfcc`): std has none.
pub fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// Bit error rate at a signal-to-noise ratio in dB, as Gazebo's RFComms computes it for QPSK:
/// `erfc(√SNR)` with SNR linear, capped at 1/2 (a coin toss per bit).
pub fn bit_error_rate(snr_db: f64) -> f64 {
    let snr = 10f64.powf(snr_db / 10.0);
    erfc(snr.sqrt()).min(0.5)
}

/// Probability that a packet of `bits` has at least one bit error: `1 − (1 − BER)^bits`.
pub fn packet_error_rate(ber: f64, bits: u32) -> f64 {
    1.0 - (f64::from(bits) * (-ber).ln_1p()).exp()
}

/// How the delay beyond the base varies from exchange to exchange.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Jitter {
    /// Always the base delay.
    #[default]
    None,
    /// Uniform in [0, jitter_ms].
    Uniform,
    /// Half-normal with scale jitter_ms (|N(0, jitter_ms²)|: it only ever adds).
    Normal,
    /// Exponential with mean jitter_ms (queueing behind other traffic).
    Exponential,
}

/// One delay, ms, from its distribution and two uniform draws.
pub fn delay_ms(base_ms: f64, jitter: Jitter, jitter_ms: f64, u1: f64, u2: f64) -> f64 {
    base_ms
        + jitter_ms
            * match jitter {
                Jitter::None => 0.0,
                Jitter::Uniform => u1,
                Jitter::Normal => standard_normal(u1, u2).abs(),
                // Inverse CDF; 1 − u1 is in (0, 1].
                Jitter::Exponential => -(1.0 - u1).ln(),
            }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::LN_2;

    /// The delay that a fraction `q` of exchanges stay under, ms (the distributions' quantiles,
    /// for documentation and tests; the normal's is approximate).
    fn delay_quantile_ms(base_ms: f64, jitter: Jitter, jitter_ms: f64, q: f64) -> f64 {
        base_ms
            + jitter_ms
                * match jitter {
                    Jitter::None => 0.0,
                    Jitter::Uniform => q,
                    Jitter::Normal => half_normal_quantile(q),
                    Jitter::Exponential => -(1.0 - q).ln(),
                }
    }

    /// Quantile of |N(0, 1)| by bisection on its CDF `1 − erfc(x / √2)`.
    fn half_normal_quantile(q: f64) -> f64 {
        let (mut lo, mut hi) = (0.0, 40.0);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if 1.0 - erfc(mid / std::f64::consts::SQRT_2) < q {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        0.5 * (lo + hi)
    }

    #[test]
    fn draws_are_reproducible_independent_and_uniform() {
        let a = unit(7, 3, 1, 2, Stream::Loss);
        assert_eq!(a, unit(7, 3, 1, 2, Stream::Loss));
        assert_ne!(a, unit(7, 3, 2, 1, Stream::Loss), "direction matters");
        assert_ne!(a, unit(7, 3, 1, 2, Stream::PacketError));
        assert_ne!(a, unit(8, 3, 1, 2, Stream::Loss));
        let n = 40_000;
        let xs: Vec<f64> = (0..n)
            .map(|k| unit(1, k / 40, k % 40, 99, Stream::Loss))
            .collect();
        assert!(xs.iter().all(|x| (0.0..1.0).contains(x)));
        let mean = xs.iter().sum::<f64>() / f64::from(n);
        let below = xs.iter().filter(|&&x| x < 0.3).count() as f64 / f64::from(n);
        assert!((mean - 0.5).abs() < 0.01, "mean {mean}");
        assert!((below - 0.3).abs() < 0.01, "P(u < 0.3) = {below}");
    }

    #[test]
    fn path_loss_by_hand() {
        // 40 + 25·log10(10) = 65; 40 + 25·log10(100) = 90; under 1 m it is L0.
        assert!((path_loss_db(40.0, 2.5, 10.0) - 65.0).abs() < 1e-12);
        assert!((path_loss_db(40.0, 2.5, 100.0) - 90.0).abs() < 1e-12);
        assert_eq!(path_loss_db(40.0, 2.5, 0.3), 40.0);
        // Doubling the distance costs 10·n·log10 2 = 7.53 dB at n = 2.5.
        let d = path_loss_db(40.0, 2.5, 8.0) - path_loss_db(40.0, 2.5, 4.0);
        assert!((d - 25.0 * 2f64.log10()).abs() < 1e-12);
    }

    #[test]
    fn erfc_matches_tabulated_values() {
        for (x, want) in [
            (0.0, 1.0),
            (0.5, 0.479_500_122),
            (1.0, 0.157_299_207),
            (2.0, 0.004_677_735),
            (3.0, 2.209_049_7e-5),
            (-1.0, 1.842_700_793),
        ] {
            let got = erfc(x);
            assert!(
                ((got - want) / want).abs() < 2e-7,
                "erfc({x}) = {got}, want {want}"
            );
        }
    }

    #[test]
    fn packet_error_from_snr_by_hand() {
        // SNR 0 dB: BER = erfc(1) = 0.1573; one bit fails with that probability.
        assert!((bit_error_rate(0.0) - 0.157_299_207).abs() < 1e-7);
        assert!((packet_error_rate(bit_error_rate(0.0), 1) - 0.157_299_207).abs() < 1e-7);
        // Very low SNR: capped at 1/2 per bit.
        assert_eq!(bit_error_rate(-40.0), 0.5);
        // 1248 bits at BER 1e-4: 1 − 0.9999^1248 = 0.11737.
        assert!((packet_error_rate(1e-4, 1248) - 0.117_37).abs() < 1e-4);
        assert_eq!(packet_error_rate(0.0, 1248), 0.0);
        // A strong link (30 dB) loses nothing measurable; 5 dB loses most of a 1248-bit packet.
        assert!(packet_error_rate(bit_error_rate(30.0), 1248) < 1e-12);
        assert!(packet_error_rate(bit_error_rate(5.0), 1248) > 0.9);
    }

    #[test]
    fn delay_distributions_have_their_means_and_quantiles() {
        assert_eq!(delay_ms(2.0, Jitter::None, 5.0, 0.7, 0.2), 2.0);
        assert_eq!(delay_ms(2.0, Jitter::Uniform, 10.0, 0.25, 0.0), 4.5);
        // Exponential inverse CDF: the median is base + ln 2 · mean exactly.
        assert!(
            (delay_ms(1.0, Jitter::Exponential, 4.0, 0.5, 0.0) - (1.0 + 4.0 * LN_2)).abs() < 1e-12
        );
        assert!(
            (delay_quantile_ms(1.0, Jitter::Exponential, 4.0, 0.5) - (1.0 + 4.0 * LN_2)).abs()
                < 1e-12
        );
        // 0.6745 is the half-normal's median, 1.96 its 95 % point.
        assert!((delay_quantile_ms(0.0, Jitter::Normal, 1.0, 0.5) - 0.674_49).abs() < 1e-4);
        assert!((delay_quantile_ms(0.0, Jitter::Normal, 1.0, 0.95) - 1.959_96).abs() < 1e-4);
        // Empirical means over seeded draws: uniform j/2, half-normal j·√(2/π), exponential j.
        let n = 50_000u32;
        let mean = |jit: Jitter| {
            (0..n)
                .map(|k| {
                    let (u1, u2) = (
                        unit(5, k, 0, 1, Stream::JitterA),
                        unit(5, k, 0, 1, Stream::JitterB),
                    );
                    delay_ms(0.0, jit, 3.0, u1, u2)
                })
                .sum::<f64>()
                / f64::from(n)
        };
        assert!((mean(Jitter::Uniform) - 1.5).abs() < 0.03);
        assert!((mean(Jitter::Normal) - 3.0 * (2.0 / std::f64::consts::PI).sqrt()).abs() < 0.03);
        assert!((mean(Jitter::Exponential) - 3.0).abs() < 0.05);
    }
}
