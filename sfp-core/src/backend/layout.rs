//! Weight layouts the f32 kernels read, and the packing between them.
//!
//! A blob stores every weight in PyTorch's order ([`WeightLayout::Torch`]), which every
//! backend reads. A host model can be repacked once ([`crate::Model::packed`]) into the order
//! a SIMD backend streams: for the f32 convolutions and Linears, whose `[rows, n]` weight
//! (`rows` output channels, `n = cin·k` or `in` values each) is read 8 rows at a time,
//! [`WeightLayout::Blocked8`] stores each full block of 8 rows column by column, so one
//! vector load gives one tap of 8 channels and no transpose is needed.

// The layout itself is a fact of the tensors (`tensor.rs`, where `Error::WeightLayout`
// finds it); this file packs between its values.
pub use crate::tensor::WeightLayout;

/// Rows per block of [`WeightLayout::Blocked8`].
pub const BLOCK_ROWS: usize = 8;

/// Index of element `(r, m)` of a `[rows, n]` matrix stored [`WeightLayout::Blocked8`].
#[inline]
pub fn blocked8_index(rows: usize, n: usize, r: usize, m: usize) -> usize {
    if r < rows - rows % BLOCK_ROWS {
        (r - r % BLOCK_ROWS) * n + m * BLOCK_ROWS + r % BLOCK_ROWS
    } else {
        r * n + m
    }
}

/// Writes the `[rows, n]` row-major matrix `torch` into `out` in [`WeightLayout::Blocked8`]
/// (both `rows · n` long; extra elements of either are left alone).
pub fn pack_blocked8(torch: &[f32], rows: usize, n: usize, out: &mut [f32]) {
    for r in 0..rows {
        for m in 0..n {
            if let (Some(&v), Some(o)) = (torch.get(r * n + m), out.get_mut(blocked8_index(rows, n, r, m))) {
                *o = v;
            }
        }
    }
}

/// Writes a transposed convolution's `[cin, cout, k]` weight `torch` into `out` as the
/// [`WeightLayout::Blocked8`] form of the `[cout, cin·k]` matrix `(o, i·k + j) ↦ w[i, o, j]`.
pub fn pack_transposed_blocked8(torch: &[f32], (cin, cout, k): (usize, usize, usize), out: &mut [f32]) {
    for i in 0..cin {
        for o in 0..cout {
            for j in 0..k {
                let at = blocked8_index(cout, cin * k, o, i * k + j);
                if let (Some(&v), Some(o)) = (torch.get((i * cout + o) * k + j), out.get_mut(at)) {
                    *o = v;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    #[test]
    fn blocked8_is_a_permutation_within_each_block() {
        for (rows, n) in [(1, 1), (8, 3), (13, 5), (16, 1), (27, 9), (64, 96)] {
            let torch: Vec<f32> = (0..rows * n).map(|i| i as f32).collect();
            let mut packed = vec![f32::NAN; rows * n];
            pack_blocked8(&torch, rows, n, &mut packed);
            let mut seen = packed.clone();
            seen.sort_by(f32::total_cmp);
            assert_eq!(seen, torch, "{rows}×{n}: every element exactly once");
            for r in 0..rows {
                for m in 0..n {
                    let i = blocked8_index(rows, n, r, m);
                    assert_eq!(packed[i], torch[r * n + m]);
                    // Row r stays inside its block's range (or its own row for the rest).
                    let block = r - r % BLOCK_ROWS;
                    if r < rows - rows % BLOCK_ROWS {
                        assert!((block * n..(block + BLOCK_ROWS) * n).contains(&i));
                    } else {
                        assert!((r * n..(r + 1) * n).contains(&i));
                    }
                }
            }
        }
    }
}
