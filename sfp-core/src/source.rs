//! Where a network's tensors come from: [`TensorSource`] (the blob reader borrows them from
//! flash, the exporter from a checkpoint), the value checks of loading a blob
//! ([`LoadChecks`]) and the sequential reader of a checked data section ([`Sequential`]).

use crate::tensor::{DType, Element, Shape, TensorPath, DATA_ALIGN, MISH_TABLE_FLOOR};
use crate::Error;

/// Supplies the weights of a network in program order; implemented by the blob reader
/// (borrowing from flash) and by the exporter (borrowing from a checkpoint).
pub trait TensorSource<'a> {
    /// Returns the tensor at `path`, which must have `shape` and element type `T`.
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], Error>;

    /// Where the next tensor starts in its data section, in bytes, for sources that know (a
    /// blob's table, [`Sequential`]); the loader records each segment's start from it.
    fn next_offset(&self) -> Option<usize> {
        None
    }
}

impl<'a, S: TensorSource<'a> + ?Sized> TensorSource<'a> for &mut S {
    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], Error> {
        (**self).take(path, shape)
    }

    fn next_offset(&self) -> Option<usize> {
        (**self).next_offset()
    }
}

/// Passes tensors through from `S` with the value checks of loading a blob: no f32 tensor may
/// hold a NaN or an infinity ([`Error::NonFiniteTensor`], naming it), every
/// fixed-point requantisation pair must be in range and every non-zero Mish table entry at
/// least [`MISH_TABLE_FLOOR`] in magnitude ([`Error::QuantParam`]). Every
/// model's tensors pass through it once, when it is loaded; the formats' binders only check
/// shapes, so binding again at every evaluation costs nothing more.
pub struct LoadChecks<S>(pub S);

impl<'a, S: TensorSource<'a>> TensorSource<'a> for LoadChecks<S> {
    fn next_offset(&self) -> Option<usize> {
        self.0.next_offset()
    }

    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], Error> {
        let values = self.0.take::<T>(path, shape)?;
        match T::DTYPE {
            DType::F32 => {
                let floats: &[f32] = bytemuck::cast_slice(values);
                if let Some(index) = floats.iter().position(|v| !v.is_finite()) {
                    return Err(Error::NonFiniteTensor { path, index: index as u32 });
                }
                // Mish on the table's range is 0 only at 0 and above 10^-6 in magnitude
                // elsewhere; the Helium kernels' bit-exactness relies on no entry lying
                // between 0 and 2^-60 (they flush subnormals: `helium_elementwise`).
                if path == TensorPath::MishTable && floats.iter().any(|v| *v != 0.0 && v.abs() < MISH_TABLE_FLOOR) {
                    return Err(Error::QuantParam { path });
                }
            }
            DType::I32 if path.is_requant() => {
                let pairs: &[i32] = bytemuck::cast_slice(values);
                let (m, s) = (0..=crate::quant::MAX_MULTIPLIER, 1..=crate::quant::MAX_SHIFT);
                if !pairs.chunks_exact(2).all(|p| m.contains(&p[0]) && s.contains(&p[1])) {
                    return Err(Error::QuantParam { path });
                }
            }
            _ => {}
        }
        Ok(values)
    }
}

/// The tensors of a checked blob's data section, taken in order: each starts at the next
/// 16-byte boundary after the one before, as the writer lays them out and the loader verified
/// (`Blob::parse` refuses any other layout). So a tensor's place follows from the shapes alone:
/// binding a layer at evaluation time needs no table.
#[derive(Clone, Copy, Debug)]
pub struct Sequential<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Sequential<'a> {
    /// Tensors from `at` bytes into `data` (a data section).
    pub fn new(data: &'a [u8], at: usize) -> Self {
        Self { data, at }
    }

    /// Where the next tensor starts.
    pub fn position(&self) -> usize {
        self.at.next_multiple_of(DATA_ALIGN)
    }
}

impl<'a> TensorSource<'a> for Sequential<'a> {
    fn next_offset(&self) -> Option<usize> {
        Some(self.position())
    }

    fn take<T: Element>(&mut self, path: TensorPath, shape: Shape) -> Result<&'a [T], Error> {
        let start = self.position();
        let len = shape.numel().checked_mul(core::mem::size_of::<T>()).ok_or(Error::TensorBounds { path })?;
        let end = start.checked_add(len).ok_or(Error::TensorBounds { path })?;
        let bytes = self.data.get(start..end).ok_or(Error::TensorBounds { path })?;
        self.at = end;
        bytemuck::try_cast_slice(bytes).map_err(|_| Error::Misaligned)
    }
}
