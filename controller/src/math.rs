//! Scalar helpers whose naive formulas lose precision where the controller needs them.

use std::f64::consts::{PI, TAU};

/// Below this `|s|` the sinc functions use their Taylor series (the direct derivative formula
/// `(s cos s - sin s) / s^2` cancels catastrophically near 0).
const SINC_SERIES_BELOW: f64 = 0.1;

/// Unnormalised `sinc(s) = sin(s) / s`, `sinc(0) = 1`.
pub fn sinc(s: f64) -> f64 {
    if s.abs() < SINC_SERIES_BELOW {
        let s2 = s * s;
        // 1 - s^2/3! + s^4/5! - s^6/7! + s^8/9!; the next term is below 3e-18 here.
        1.0 - s2 / 6.0 * (1.0 - s2 / 20.0 * (1.0 - s2 / 42.0 * (1.0 - s2 / 72.0)))
    } else {
        s.sin() / s
    }
}

/// `d sinc(s) / ds = (s cos s - sin s) / s^2`.
pub fn dsinc(s: f64) -> f64 {
    if s.abs() < SINC_SERIES_BELOW {
        let s2 = s * s;
        // sum_k (-1)^k 2k s^(2k-1) / (2k+1)!  =  -s/3 + s^3/30 - s^5/840 + s^7/45360 - ...
        -s / 3.0 * (1.0 - s2 / 10.0 * (1.0 - s2 / 28.0 * (1.0 - s2 / 54.0 * (1.0 - s2 / 88.0))))
    } else {
        (s * s.cos() - s.sin()) / (s * s)
    }
}

/// Below this `W` the closed form of the CLF integral is replaced by its series.
const LOG_SERIES_BELOW: f64 = 1e-2;

/// `ln(W + 1) + 1/(W + 1) - 1 = int_0^{ln(W+1)} (1 - e^-s) ds`, the kinematic part of eq:V
/// divided by `mu`. The closed form cancels all its digits near `W ~ 1e-8`, so small `W` uses
/// `sum_{n>=2} (-1)^n (n-1)/n W^n`.
pub fn clf_integral(w: f64) -> f64 {
    if w < LOG_SERIES_BELOW {
        // Horner form of W^2/2 - 2W^3/3 + 3W^4/4 - ... - 8W^9/9 + 9W^10/10; next term < 1e-20.
        let mut acc = 0.0;
        for n in (2..=10).rev() {
            let n = n as f64;
            let sign = if (n as i64) % 2 == 0 { 1.0 } else { -1.0 };
            acc = acc * w + sign * (n - 1.0) / n;
        }
        acc * w * w
    } else {
        (w + 1.0).ln() + 1.0 / (w + 1.0) - 1.0
    }
}

/// Wraps an angle to `(-pi, pi]`.
pub fn wrap_to_pi(a: f64) -> f64 {
    PI - (PI - a).rem_euclid(TAU)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sinc_series_and_formula_agree_at_the_switch() {
        for s in [SINC_SERIES_BELOW * (1.0 - 1e-12), -SINC_SERIES_BELOW * (1.0 - 1e-12)] {
            assert!((sinc(s) - s.sin() / s).abs() < 1e-15);
            let direct = (s * s.cos() - s.sin()) / (s * s);
            assert!((dsinc(s) - direct).abs() < 1e-12, "{} vs {}", dsinc(s), direct);
        }
        assert_eq!(sinc(0.0), 1.0);
        assert_eq!(dsinc(0.0), 0.0);
    }

    #[test]
    fn dsinc_is_the_derivative_of_sinc() {
        for i in -300..=300 {
            let s = i as f64 * 0.021;
            let h = 1e-6;
            let fd = (sinc(s + h) - sinc(s - h)) / (2.0 * h);
            assert!((dsinc(s) - fd).abs() < 1e-8, "s = {s}");
        }
    }

    #[test]
    fn clf_integral_is_accurate_near_zero_and_continuous() {
        // Exact value for tiny W is W^2/2 to first order.
        let w = 1e-8;
        assert!((clf_integral(w) / (w * w / 2.0) - 1.0).abs() < 1e-7);
        let below = clf_integral(LOG_SERIES_BELOW * (1.0 - 1e-12));
        let above = clf_integral(LOG_SERIES_BELOW);
        // The closed form keeps about 11 digits at the switch; the series is exact there.
        assert!((below - above).abs() < 1e-11 * above);
        assert_eq!(clf_integral(0.0), 0.0);
    }

    #[test]
    fn wrap_maps_into_the_half_open_interval() {
        assert_eq!(wrap_to_pi(PI), PI);
        assert_eq!(wrap_to_pi(-PI), PI);
        assert!((wrap_to_pi(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap_to_pi(-0.5) + 0.5).abs() < 1e-15);
    }
}
