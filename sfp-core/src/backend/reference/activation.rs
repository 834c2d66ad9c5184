//! Mish, `x · tanh(softplus(x))`, evaluated as PyTorch's CPU kernel does.

/// Mish of one value. `libm` keeps it bit-identical on the host and on the MCU.
#[inline]
pub fn mish(x: f32) -> f32 {
    x * libm::tanhf(libm::log1pf(libm::expf(x)))
}

/// Applies [`mish`] to every element.
pub fn mish_in_place(values: &mut [f32]) {
    for v in values {
        *v = mish(*v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_definition_and_limits() {
        // softplus(0) = ln 2, so mish(0) = 0 and mish(1) = tanh(ln(1 + e)).
        assert_eq!(mish(0.0), 0.0);
        let expected = libm::tanh(libm::log1p(core::f64::consts::E)) as f32;
        assert!((mish(1.0) - expected).abs() < 1e-6);
        // Large inputs pass through, very negative ones vanish; no NaN from overflow.
        assert_eq!(mish(100.0), 100.0);
        assert!(mish(-100.0).abs() < 1e-30);
        assert!(mish(f32::MAX).is_finite());
    }
}
