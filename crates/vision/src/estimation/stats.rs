//! Special functions for the gates: log-gamma, exact binomial tails in log space, the regularised
//! incomplete gamma function and χ² quantiles. Std-only, double precision.

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, n = 9; relative error ~1e-15), with the reflection
/// formula below 0.5.
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, &c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// `ln C(n, k)`.
pub fn ln_choose(n: u64, k: u64) -> f64 {
    ln_gamma(n as f64 + 1.0) - ln_gamma(k as f64 + 1.0) - ln_gamma((n - k) as f64 + 1.0)
}

/// `ln P(X = k)` for `X ~ Binomial(n, p)`, with the `p ∈ {0, 1}` edge cases exact.
pub fn ln_binomial_pmf(n: u64, k: u64, p: f64) -> f64 {
    if k > n {
        return f64::NEG_INFINITY;
    }
    if p <= 0.0 {
        return if k == 0 { 0.0 } else { f64::NEG_INFINITY };
    }
    if p >= 1.0 {
        return if k == n { 0.0 } else { f64::NEG_INFINITY };
    }
    ln_choose(n, k) + k as f64 * p.ln() + (n - k) as f64 * (-p).ln_1p()
}

/// `ln Σ exp(tᵢ)` over the pmf terms `k ∈ range`, summed from the largest term outward so it
/// stops once the remaining terms cannot change the sum (they decay geometrically away from the
/// mode). Exact for `n` up to 10⁵ and beyond; O(number of significant terms).
fn ln_sum_pmf(n: u64, p: f64, lo: u64, hi: u64) -> f64 {
    if lo > hi {
        return f64::NEG_INFINITY;
    }
    // The pmf is unimodal with mode ⌊(n+1)p⌋; within [lo, hi] the largest term is the clamped mode.
    let mode = (((n + 1) as f64 * p).floor() as u64).clamp(lo, hi);
    let peak = ln_binomial_pmf(n, mode, p);
    if peak == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    let mut sum = 1.0; // relative to exp(peak)
    // Terms below 1e-18 of the peak no longer change a double sum.
    let negligible = -41.5;
    let mut k = mode;
    while k > lo {
        k -= 1;
        let d = ln_binomial_pmf(n, k, p) - peak;
        sum += d.exp();
        if d < negligible {
            break;
        }
    }
    let mut k = mode;
    while k < hi {
        k += 1;
        let d = ln_binomial_pmf(n, k, p) - peak;
        sum += d.exp();
        if d < negligible {
            break;
        }
    }
    peak + sum.ln()
}

/// `ln P(X ≥ m)` for `X ~ Binomial(n, p)`.
pub fn ln_binomial_upper_tail(n: u64, m: u64, p: f64) -> f64 {
    if m == 0 {
        return 0.0;
    }
    ln_sum_pmf(n, p, m, n)
}

/// `ln P(X ≤ m)` for `X ~ Binomial(n, p)`.
pub fn ln_binomial_lower_tail(n: u64, m: u64, p: f64) -> f64 {
    if m >= n {
        return 0.0;
    }
    ln_sum_pmf(n, p, 0, m)
}

/// Regularised lower incomplete gamma `P(a, x) = γ(a, x) / Γ(a)` (series for `x < a + 1`,
/// Lentz continued fraction otherwise, as in Numerical Recipes §6.2).
pub fn regularized_gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let ln_prefix = a * x.ln() - x - ln_gamma(a);
    if x < a + 1.0 {
        let (mut ap, mut term) = (a, 1.0 / a);
        let mut sum = term;
        for _ in 0..1000 {
            ap += 1.0;
            term *= x / ap;
            sum += term;
            if term.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        (sum.ln() + ln_prefix).exp().min(1.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..1000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - (ln_prefix + h.ln()).exp()).max(0.0)
    }
}

/// χ² cumulative distribution with `dof` degrees of freedom.
pub fn chi_squared_cdf(x: f64, dof: u32) -> f64 {
    regularized_gamma_p(0.5 * dof as f64, 0.5 * x)
}

/// χ² quantile: the `x` with `chi_squared_cdf(x, dof) = p`, `p ∈ (0, 1)`, `dof ≥ 1`.
/// Wilson–Hilferty start, then safeguarded Newton on the CDF (bisection fallback), to ~1e-12.
pub fn chi_squared_quantile(p: f64, dof: u32) -> f64 {
    let k = dof.max(1) as f64;
    let p = p.clamp(1e-15, 1.0 - 1e-15);
    // Wilson–Hilferty: (X/k)^(1/3) ≈ N(1 − 2/(9k), 2/(9k)).
    let z = standard_normal_quantile(p);
    let v = 2.0 / (9.0 * k);
    let mut x = (k * (1.0 - v + z * v.sqrt()).powi(3)).max(1e-8);
    let (mut lo, mut hi) = (0.0, f64::INFINITY);
    for _ in 0..100 {
        let f = chi_squared_cdf(x, dof) - p;
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        // Density of χ²(k) at x.
        let ln_pdf = (0.5 * k - 1.0) * x.ln()
            - 0.5 * x
            - 0.5 * k * std::f64::consts::LN_2
            - ln_gamma(0.5 * k);
        let mut next = x - f / ln_pdf.exp();
        if !next.is_finite() || next <= lo || next >= hi {
            next = if hi.is_finite() { 0.5 * (lo + hi) } else { 2.0 * x.max(1.0) };
        }
        if (next - x).abs() <= 1e-13 * x.max(1.0) {
            return next;
        }
        x = next;
    }
    x
}

/// Standard normal quantile (Acklam's rational approximation, relative error ~1e-9; only used
/// as a starting point).
pub fn standard_normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p_low = 0.02425;
    if p < p_low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - p_low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -standard_normal_quantile(1.0 - p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_gamma_known_values() {
        assert!((ln_gamma(1.0)).abs() < 1e-14);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-13);
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-13);
        // ln(100!) = 363.73937555556347
        assert!((ln_gamma(101.0) - 363.739_375_555_563_47).abs() < 1e-9);
    }

    #[test]
    fn binomial_tail_known_answers() {
        let t = |m| ln_binomial_upper_tail(24, m, 0.05).exp();
        assert!((t(4) - 0.0298).abs() < 5e-4, "{}", t(4));
        assert!((t(5) - 0.0060).abs() < 1e-4, "{}", t(5));
        assert!((t(6) - 0.00096).abs() < 2e-5, "{}", t(6));
        // Upper + lower tails partition the distribution.
        for m in 1..24 {
            let s = ln_binomial_upper_tail(24, m, 0.3).exp()
                + ln_binomial_lower_tail(24, m - 1, 0.3).exp();
            assert!((s - 1.0).abs() < 1e-12, "m={m}: {s}");
        }
    }

    #[test]
    fn binomial_tail_is_stable_for_large_n() {
        // n = 10⁵, p0 = 1e-3: mean 100, sd ≈ 10. P(X ≥ 100) ≈ 0.51; far tail is tiny but finite.
        let near = ln_binomial_upper_tail(100_000, 100, 1e-3).exp();
        assert!((near - 0.513).abs() < 0.01, "{near}");
        let far = ln_binomial_upper_tail(100_000, 400, 1e-3);
        assert!(far.is_finite() && far < -200.0, "{far}");
        assert_eq!(ln_binomial_upper_tail(100_000, 0, 1e-3), 0.0);
    }

    #[test]
    fn chi_squared_quantiles_known_answers() {
        assert!((chi_squared_quantile(0.95, 2) - 5.991_464_547).abs() < 1e-6);
        assert!((chi_squared_quantile(0.99, 2) - 9.210_340_372).abs() < 1e-6);
        assert!((chi_squared_quantile(0.99, 6) - 16.811_893_829).abs() < 1e-6);
        assert!((chi_squared_quantile(0.95, 1) - 3.841_458_821).abs() < 1e-6);
        assert!((chi_squared_quantile(0.5, 3) - 2.365_973_884).abs() < 1e-6);
        for dof in 1..10 {
            for &p in &[0.01, 0.3, 0.9, 0.999] {
                let x = chi_squared_quantile(p, dof);
                assert!((chi_squared_cdf(x, dof) - p).abs() < 1e-10);
            }
        }
    }
}
