//! Sums over the rows of a tall matrix, and adding a bias to every row, arranged so that the
//! sum runs in two parallel stages.
//!
//! On Burn's CubeCL backends a `sum_dim(0)` of an `[R, C]` matrix runs one unit per output
//! column (per vector of four), each walking all `R` rows in turn. Where `R` is the
//! `L · N` = 16,384 tokens of a sequence batch that is a few hundred units walking 16,384 rows:
//! on an H200 (2026-12-14, Nsight Compute) the bias gradients of the GRU's input projection and
//! hidden-side product, `[16384, 1536]` each, took **2.07 ms per sum**, four of them 8.3 ms of a
//! 38 ms FB-GRU learning step. [`sum_rows`] splits the rows into `S` blocks (`S` the largest power
//! of two dividing `R` and at most `√R`: 128 blocks of 128 rows at `R` = 16,384), sums within
//! the blocks (`R / S · C` outputs in parallel), then across them. [`add_to_rows`] is `x + b`
//! broadcast over the rows, written as a broadcast over `[S, R / S, C]`, so that the gradient
//! of `b`, which Burn's autodiff forms by summing the broadcast dimensions one after the other,
//! takes the same two stages.
//!
//! The result is the same sum up to the order of the additions (f32 rounding). On ndarray the
//! reshapes are free and the work is unchanged. [`linear`] applies a Burn `Linear` this way.
//!
//! ```
//! use burn::backend::NdArray;
//! use burn::tensor::Tensor;
//!
//! let dev = Default::default();
//! let x = Tensor::<NdArray, 2>::ones([256, 3], &dev);
//! let s = fpmem::rows::sum_rows(x.clone()); // [3], every entry 256
//! assert_eq!(s.into_data().to_vec::<f32>().unwrap(), vec![256.0; 3]);
//! let b = Tensor::<NdArray, 1>::from_floats([1.0, 2.0, 3.0], &dev);
//! let y = fpmem::rows::add_to_rows(x, b); // [256, 3], rows [2, 3, 4]
//! assert_eq!(y.dims(), [256, 3]);
//! ```

use burn::tensor::Tensor;
use burn::tensor::backend::Backend;

/// The number of row blocks for `rows` rows: the largest power of two that divides `rows` and
/// is at most `√rows` (1 where `rows` is odd or below 4).
pub fn row_blocks(rows: usize) -> usize {
    let mut s = 1;
    while rows.is_multiple_of(2 * s) && (2 * s) * (2 * s) <= rows {
        s *= 2;
    }
    s
}

/// `Σ_r x[r, c]`: `x: [R, C]` → `[C]`, in two stages (module doc).
pub fn sum_rows<B: Backend>(x: Tensor<B, 2>) -> Tensor<B, 1> {
    let [r, c] = x.dims();
    let s = row_blocks(r);
    if s == 1 {
        return x.sum_dim(0).reshape([c]);
    }
    x.reshape([s, r / s, c]).sum_dim(1).sum_dim(0).reshape([c])
}

/// `x + b` on every row: `x: [R, C]`, `b: [C]` → `[R, C]`, with `b`'s gradient summed in two
/// stages (module doc).
pub fn add_to_rows<B: Backend>(x: Tensor<B, 2>, b: Tensor<B, 1>) -> Tensor<B, 2> {
    let [r, c] = x.dims();
    let s = row_blocks(r);
    if s == 1 {
        return x + b.unsqueeze_dim(0);
    }
    (x.reshape([s, r / s, c]) + b.reshape([1, 1, c])).reshape([r, c])
}

/// `layer(x)` for a Burn `Linear` on `x: [..., in]` → `[..., out]`: the product through
/// [`crate::matmul::matmul`] (so the kernel `FPMEM_MATMUL` selects, or full f32 with TF32 off,
/// applies to it) over the flattened rows, and the bias through [`add_to_rows`]. Same function
/// as `layer.forward(x)` (up to the order of f32 additions), same parameters and record.
pub fn linear<B: Backend, const D: usize>(
    layer: &burn::nn::Linear<B>,
    x: Tensor<B, D>,
) -> Tensor<B, D> {
    let dims = x.dims();
    let d_in = dims[D - 1];
    let rows = dims[..D - 1].iter().product::<usize>();
    let w = layer.weight.val();
    let d_out = w.dims()[1];
    let y = crate::matmul::matmul(x.reshape([rows, d_in]), w);
    let y = match &layer.bias {
        Some(b) => add_to_rows(y, b.val()),
        None => y,
    };
    let mut out = dims;
    out[D - 1] = d_out;
    y.reshape(out)
}

#[cfg(test)]
mod tests {
    use super::{add_to_rows, linear, row_blocks, sum_rows};
    use burn::backend::{Autodiff, NdArray};
    use burn::tensor::{Distribution, Tensor};

    type B = NdArray;

    #[test]
    fn linear_equals_the_layers_forward() {
        let dev = Default::default();
        let layer = burn::nn::LinearConfig::new(7, 5).init::<B>(&dev);
        let x = Tensor::<B, 3>::random([4, 6, 7], Distribution::Normal(0.0, 1.0), &dev);
        let d = (linear(&layer, x.clone()) - layer.forward(x))
            .abs()
            .max()
            .into_scalar();
        assert!(d < 1e-5, "differs by {d}");
    }

    #[test]
    fn row_blocks_are_powers_of_two_near_the_square_root() {
        assert_eq!(row_blocks(16_384), 128);
        assert_eq!(row_blocks(512), 16);
        assert_eq!(row_blocks(48), 4);
        assert_eq!(row_blocks(17), 1);
        assert_eq!(row_blocks(2), 1);
        assert_eq!(row_blocks(0), 1);
    }

    #[test]
    fn sums_and_bias_gradients_equal_the_one_stage_ones() {
        let dev = Default::default();
        for rows in [1, 6, 64, 96, 1000] {
            let x = Tensor::<B, 2>::random([rows, 5], Distribution::Normal(0.0, 1.0), &dev);
            let one = x.clone().sum_dim(0).reshape([5]);
            let two = sum_rows(x.clone());
            let d = (one - two).abs().max().into_scalar();
            assert!(d < 1e-4, "sum over {rows} rows differs by {d}");

            let b = Tensor::<Autodiff<B>, 1>::random([5], Distribution::Normal(0.0, 1.0), &dev)
                .require_grad();
            let xa = Tensor::<Autodiff<B>, 2>::from_data(x.clone().into_data(), &dev);
            let w =
                Tensor::<Autodiff<B>, 2>::random([rows, 5], Distribution::Normal(0.0, 1.0), &dev);
            let y = add_to_rows(xa.clone(), b.clone());
            let want = xa + b.clone().unsqueeze_dim(0);
            let dy = (y.clone() - want).abs().max().into_scalar();
            assert_eq!(dy, 0.0, "values");
            let grads = (y * w.clone()).sum().backward();
            let g = b.grad(&grads).unwrap();
            let expected = w.inner().sum_dim(0).reshape([5]);
            let dg = (g - expected).abs().max().into_scalar();
            assert!(dg < 1e-4, "bias gradient over {rows} rows differs by {dg}");
        }
    }
}
