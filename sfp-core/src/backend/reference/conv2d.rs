//! The observation encoder's kernels: 2-D convolution (PyTorch semantics, `[cout, cin, kh, kw]`
//! weights) and robomimic's spatial softmax.

use crate::quant::Activation;
use crate::tensor::Conv2dShape;

/// `Conv2d`: `out[o, y, x] = bias[o] + Σ_i Σ_u Σ_v weight[o, i, u, v] · x[i, y·s + u − p, x·s + v − p]`,
/// zero outside the input. `x` is `[cin, height, width]`, `out` `[cout, out_height, out_width]`.
pub fn conv2d(s: &Conv2dShape, x: &[f32], weight: &[f32], bias: &[f32], out: &mut [f32]) {
    let (oh, ow) = s.out_size();
    let (h, w, k) = (s.height, s.width, s.kernel);
    debug_assert_eq!(x.len(), s.cin * h * w);
    debug_assert_eq!(weight.len(), s.cout * s.cin * k * k);
    debug_assert_eq!(out.len(), s.cout * oh * ow);
    // The output positions along one axis whose tap `j` lands inside an input of `n`.
    let inside = |j: usize, n: usize, out_n: usize| {
        let lo = s.padding.saturating_sub(j).div_ceil(s.stride);
        let hi = (n + s.padding).saturating_sub(j).div_ceil(s.stride).min(out_n);
        (lo, hi)
    };
    for ((plane, &b), w_o) in out.chunks_exact_mut(oh * ow).zip(bias).zip(weight.chunks_exact(s.cin * k * k)) {
        plane.fill(b);
        for (x_i, w_oi) in x.chunks_exact(h * w).zip(w_o.chunks_exact(k * k)) {
            for (u, w_row) in w_oi.chunks_exact(k).enumerate() {
                let (y_lo, y_hi) = inside(u, h, oh);
                for (v, &wv) in w_row.iter().enumerate() {
                    let (x_lo, x_hi) = inside(v, w, ow);
                    for y in y_lo..y_hi {
                        let src = &x_i[(y * s.stride + u - s.padding) * w..][..w];
                        let dst = &mut plane[y * ow..][..ow];
                        let taps = src[x_lo * s.stride + v - s.padding..].iter().step_by(s.stride);
                        for (o, &xv) in dst[x_lo..x_hi].iter_mut().zip(taps) {
                            *o += wv * xv;
                        }
                    }
                }
            }
        }
    }
}

/// Integer `Conv2d` accumulators, output-stationary: `emit(o, p, Σ_i Σ_u Σ_v w[o, i, u, v] ·
/// x[i, y·s + u − pad, x·s + v − pad])` for output position `p = y·out_width + x`, taps outside
/// the input skipped (zero padding), summed exactly in `i64`. `x` is `[cin, height, width]`,
/// `weight` `[cout, cin, k, k]` (PyTorch's layout).
pub fn conv2d_acc<A: Activation>(s: &Conv2dShape, x: &[A], weight: &[i8], mut emit: impl FnMut(usize, usize, i64)) {
    let (oh, ow) = s.out_size();
    let (h, w, k) = (s.height, s.width, s.kernel);
    for (o, w_o) in weight.chunks_exact(s.cin * k * k).enumerate().take(s.cout) {
        for y in 0..oh {
            for xo in 0..ow {
                let mut acc = 0i64;
                for (x_i, w_oi) in x.chunks_exact(h * w).zip(w_o.chunks_exact(k * k)) {
                    for (u, w_row) in w_oi.chunks_exact(k).enumerate() {
                        let row = (y * s.stride + u).wrapping_sub(s.padding);
                        if row >= h {
                            continue;
                        }
                        for (v, &wv) in w_row.iter().enumerate() {
                            let col = (xo * s.stride + v).wrapping_sub(s.padding);
                            if col < w {
                                acc += wv as i64 * x_i[row * w + col].widen() as i64;
                            }
                        }
                    }
                }
                emit(o, y * ow + xo, acc);
            }
        }
    }
}

/// The receptive fields of output positions `p0 .. p0 + n` of `s` as channel-major columns:
/// `cols[t·n + j]` is tap `t = (i·k + u)·k + v` (input channel `i`, kernel row `u`, column `v`,
/// the 2-D weight's order) of position `p0 + j`, zero where it falls in the padding. What
/// the default `Kernels::conv2d_acc` hands a 1-D kernel of kernel size 1.
pub fn gather_columns<A: Activation>(s: &Conv2dShape, x: &[A], p0: usize, n: usize, cols: &mut [A]) {
    let (_, ow) = s.out_size();
    let (h, w, k) = (s.height, s.width, s.kernel);
    let (y0, x0) = (p0 / ow.max(1), p0 % ow.max(1));
    for (t, row) in cols.chunks_exact_mut(n).enumerate().take(s.cin * k * k) {
        let (i, u, v) = (t / (k * k), (t / k) % k, t % k);
        let plane = &x[i * h * w..][..h * w];
        // Walk the positions row by row: one bounds test per input row, then a strided copy
        // (no division per element).
        let (mut y, mut xo, mut j) = (y0, x0, 0);
        while j < n {
            let run = (ow - xo).min(n - j);
            let dst = &mut row[j..j + run];
            let r = (y * s.stride + u).wrapping_sub(s.padding);
            if r >= h {
                dst.fill(A::default());
            } else {
                let src = &plane[r * w..][..w];
                for (m, c) in dst.iter_mut().enumerate() {
                    let col = ((xo + m) * s.stride + v).wrapping_sub(s.padding);
                    *c = if col < w { src[col] } else { A::default() };
                }
            }
            (j, xo, y) = (j + run, 0, y + 1);
        }
    }
}

/// The grid coordinate of position `i` of `n` (`linspace(-1, 1, n)`, as robomimic's grid).
#[inline]
pub fn grid(i: usize, n: usize) -> f32 {
    if n <= 1 {
        -1.0
    } else {
        -1.0 + 2.0 * i as f32 / (n - 1) as f32
    }
}

/// robomimic's `SpatialSoftmax` (temperature 1, no noise): for each `[height, width]` map of
/// `maps`, the softmax over its positions and the expected `(x, y)` under it, into
/// `out[2m], out[2m + 1]`. The softmax subtracts each map's maximum first (as PyTorch does).
pub fn spatial_softmax(maps: &[f32], height: usize, width: usize, out: &mut [f32]) {
    spatial_softmax_of(maps, height, width, |v| v, out)
}

/// [`spatial_softmax`] of the maps `value(m)` for each stored element `m` of `maps` (a
/// quantised format's dequantisation).
pub fn spatial_softmax_of<T: Copy>(maps: &[T], height: usize, width: usize, value: impl Fn(T) -> f32, out: &mut [f32]) {
    let n = height * width;
    for (map, xy) in maps.chunks_exact(n.max(1)).zip(out.chunks_exact_mut(2)) {
        let max = map.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(value(v)));
        let (mut sum, mut ex, mut ey) = (0.0f32, 0.0f32, 0.0f32);
        for (r, row) in map.chunks_exact(width).enumerate() {
            let gy = grid(r, height);
            for (c, &v) in row.iter().enumerate() {
                let e = libm::expf(value(v) - max);
                sum += e;
                ex += e * grid(c, width);
                ey += e * gy;
            }
        }
        xy[0] = ex / sum;
        xy[1] = ey / sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 1×1 kernel with stride 1 is a per-pixel Linear over channels.
    #[test]
    fn a_pointwise_convolution_mixes_channels_per_pixel() {
        let s = Conv2dShape { cin: 2, cout: 1, kernel: 1, stride: 1, padding: 0, height: 2, width: 3 };
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0];
        let mut out = [0.0; 6];
        conv2d(&s, &x, &[0.5, -1.0], &[1.0], &mut out);
        let want: [f32; 6] = core::array::from_fn(|p| 1.0 + 0.5 * x[p] - x[6 + p]);
        assert_eq!(out, want);
    }

    /// A 3×3 all-ones kernel with padding 1 and stride 2 sums each pixel's neighbourhood,
    /// zero outside the image.
    #[test]
    fn a_strided_box_filter_sums_neighbourhoods_inside_the_image() {
        let s = Conv2dShape { cin: 1, cout: 1, kernel: 3, stride: 2, padding: 1, height: 4, width: 5 };
        let x: [f32; 20] = core::array::from_fn(|i| i as f32);
        let mut out = [0.0; 6];
        assert_eq!(s.out_size(), (2, 3));
        conv2d(&s, &x, &[1.0; 9], &[0.0], &mut out);
        let at =
            |r: isize, c: isize| if (0..4).contains(&r) && (0..5).contains(&c) { x[(r * 5 + c) as usize] } else { 0.0 };
        for (y, row) in out.chunks_exact(3).enumerate() {
            for (xo, &v) in row.iter().enumerate() {
                let (cy, cx) = (2 * y as isize, 2 * xo as isize);
                let want: f32 =
                    (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (dy, dx))).map(|(dy, dx)| at(cy + dy, cx + dx)).sum();
                assert_eq!(v, want, "({y}, {xo})");
            }
        }
    }

    /// A map with one dominant position puts its keypoint there; a flat map at the centre.
    #[test]
    fn the_spatial_softmax_finds_the_peak_and_centres_a_flat_map() {
        let (h, w) = (3, 5);
        let mut maps = [0.0f32; 30];
        maps[2 * w + 4] = 50.0; // map 0: bottom right
        let mut out = [0.0; 4];
        spatial_softmax(&maps, h, w, &mut out);
        assert!((out[0] - 1.0).abs() < 1e-6 && (out[1] - 1.0).abs() < 1e-6, "{out:?}");
        assert!(out[2].abs() < 1e-6 && out[3].abs() < 1e-6, "{out:?}");
    }
}
