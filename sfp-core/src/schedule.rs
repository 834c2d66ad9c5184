//! The shifted time schedule of docs/spec.md §1 and §3.

/// `τ^i_w = clip((i − w)/W, 0, 1)`: flow time of window position `w` after `i` warm-up steps.
#[inline]
pub fn tau(i: u32, w: u32, window: u32) -> f32 {
    ((i as f32 - w as f32) / window as f32).clamp(0.0, 1.0)
}

/// Writes the time vector `τ^i` (one entry per window position).
pub fn tau_vector(i: u32, out: &mut [f32]) {
    let window = out.len() as u32;
    for (w, t) in out.iter_mut().enumerate() {
        *t = tau(i, w as u32, window);
    }
}

/// `t_w(t) = clip(t − w/W, 0, 1)`: the shifted time of position `w` at base time `t`
/// (docs/spec.md §1, used by training).
#[inline]
pub fn shifted_time(t: f32, w: u32, window: u32) -> f32 {
    (t - w as f32 / window as f32).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_identities() {
        let window = 16;
        for i in 1..=window {
            for w in 1..window {
                assert_eq!(tau(i, w, window), tau(i - 1, w - 1, window));
            }
        }
        // Steady state is [(W-1)/W, …, 1/W, 0]; τ^W = [1, (W-1)/W, …, 1/W] so that after a
        // shift positions 0 … W-2 sit at τ^{W-1} again; τ^0 is all zeros.
        for w in 0..window {
            assert_eq!(tau(window - 1, w, window), (window - 1 - w) as f32 / window as f32);
            assert_eq!(tau(window, w, window), (window - w) as f32 / window as f32);
            assert_eq!(tau(0, w, window), 0.0);
        }
        for w in 0..window - 1 {
            assert_eq!(tau(window, w + 1, window), tau(window - 1, w, window));
        }
    }
}
