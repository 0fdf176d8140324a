//! The one matrix product of the plain-buffer networks (`fused`, `flow_train`, `ensemble`):
//! strided views over `f32` buffers, multiplied by `gemm` (the kernel burn's CPU backend uses)
//! on the calling thread. Callers spread work over threads themselves (by examples or
//! ensemble members), which keeps each product whole and needs no synchronization inside it.

/// A strided `rows x cols` view of a buffer.
pub(crate) struct Operand<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

impl<'a> Operand<'a> {
    pub(crate) fn new(
        data: &'a [f32],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Self {
        assert!(rows > 0 && cols > 0, "empty matmul operand");
        let last = (rows - 1) * row_stride + (cols - 1) * col_stride;
        assert!(last < data.len(), "matmul operand out of bounds");
        Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride,
        }
    }

    /// Row-major `[rows, cols]`.
    pub(crate) fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::new(data, rows, cols, cols, 1)
    }

    /// The transpose of row-major `[cols, rows]`.
    pub(crate) fn transposed(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self::new(data, rows, cols, 1, rows)
    }
}

/// `dst = lhs rhs` (`accumulate`: `dst += lhs rhs`), `dst` row-major with `dst_stride` between
/// rows.
pub(crate) fn matmul(
    dst: &mut [f32],
    dst_stride: usize,
    lhs: Operand,
    rhs: Operand,
    accumulate: bool,
) {
    let (m, k, n) = (lhs.rows, lhs.cols, rhs.cols);
    assert_eq!(rhs.rows, k, "matmul inner dimensions");
    assert!(
        (m - 1) * dst_stride + n <= dst.len(),
        "matmul output out of bounds"
    );
    // SAFETY: `Operand::new` and the assert above keep every index of the three views inside
    // its slice, and `dst` is borrowed mutably, so it aliases neither operand.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_stride as isize,
            accumulate,
            lhs.data.as_ptr(),
            lhs.col_stride as isize,
            lhs.row_stride as isize,
            rhs.data.as_ptr(),
            rhs.col_stride as isize,
            rhs.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}
