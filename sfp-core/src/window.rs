//! The shifted action window and the observation history: fixed-size ring buffers over
//! caller-owned memory. Shifting moves an index; no row is ever copied.

/// Read access to a ring of equal-length rows in logical order (row 0 = oldest / next action).
#[derive(Clone, Copy, Debug)]
pub struct RingView<'s> {
    rows: &'s [f32],
    dim: usize,
    head: usize,
}

impl<'s> RingView<'s> {
    /// A contiguous buffer seen as rows of `dim` values, in order.
    pub fn contiguous(rows: &'s [f32], dim: usize) -> Self {
        Self { rows, dim, head: 0 }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len() / self.dim
    }

    /// Whether the ring has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Values per row.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Logical row `i`.
    pub fn row(&self, i: usize) -> &'s [f32] {
        let physical = (self.head + i) % self.len();
        &self.rows[physical * self.dim..(physical + 1) * self.dim]
    }
}

/// A ring of `len` rows of `dim` values over a borrowed buffer.
#[derive(Debug)]
pub struct Ring<'s> {
    rows: &'s mut [f32],
    dim: usize,
    head: usize,
}

impl<'s> Ring<'s> {
    /// Uses `rows` (length a multiple of `dim`) as the ring's storage.
    pub fn new(rows: &'s mut [f32], dim: usize) -> Self {
        debug_assert!(dim > 0 && rows.len() % dim == 0 && !rows.is_empty());
        Self { rows, dim, head: 0 }
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.rows.len() / self.dim
    }

    /// Whether the ring has no rows.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Read-only view in logical order.
    pub fn view(&self) -> RingView<'_> {
        RingView { rows: self.rows, dim: self.dim, head: self.head }
    }

    /// Logical row `i`, mutable.
    pub fn row_mut(&mut self, i: usize) -> &mut [f32] {
        let physical = (self.head + i) % self.len();
        &mut self.rows[physical * self.dim..(physical + 1) * self.dim]
    }

    /// Drops row 0 and makes room at the end: `rows[0 … n-2] ← rows[1 … n-1]`, by moving
    /// the head. The new last row holds stale values until written.
    pub fn advance(&mut self) {
        self.head = (self.head + 1) % self.len();
    }

    /// [`Ring::advance`], then writes `row` as the new last row.
    pub fn push(&mut self, row: &[f32]) {
        self.advance();
        let last = self.len() - 1;
        self.row_mut(last).copy_from_slice(row);
    }

    /// Copies the rows out in logical order into `out` (`len · dim` values).
    pub fn copy_ordered(&self, out: &mut [f32]) {
        let view = self.view();
        for (i, chunk) in out.chunks_exact_mut(self.dim).enumerate() {
            chunk.copy_from_slice(view.row(i));
        }
    }

    /// Every value the ring holds, in storage order (whatever the head).
    pub fn values(&self) -> &[f32] {
        self.rows
    }

    /// The raw storage in logical order from row 0, for filling before the first use (it
    /// resets the head).
    pub fn storage_mut(&mut self) -> &mut [f32] {
        self.head = 0;
        self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_moves_the_head_not_the_data() {
        let mut storage = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0];
        let mut ring = Ring::new(&mut storage, 2);
        ring.push(&[3.0, 3.0]);
        let v = ring.view();
        assert_eq!([v.row(0)[0], v.row(1)[0], v.row(2)[0]], [1.0, 2.0, 3.0]);
        let mut out = [0.0; 6];
        ring.copy_ordered(&mut out);
        assert_eq!(out, [1.0, 1.0, 2.0, 2.0, 3.0, 3.0]);
        // Physically, only the old row 0 was overwritten.
        assert_eq!(storage, [3.0, 3.0, 1.0, 1.0, 2.0, 2.0]);
    }

    #[test]
    fn wraps_around_many_times() {
        let mut storage = [0.0; 3];
        let mut ring = Ring::new(&mut storage, 1);
        for k in 0..10 {
            ring.push(&[k as f32]);
        }
        let v = ring.view();
        assert_eq!([v.row(0)[0], v.row(1)[0], v.row(2)[0]], [7.0, 8.0, 9.0]);
    }
}
