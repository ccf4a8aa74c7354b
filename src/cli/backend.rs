//! The `--backend` switch of the commands that run tensor code.

use clap::ValueEnum;

/// A Burn backend the binary can run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendKind {
    /// CPU, `burn::backend::NdArray` (always available).
    Ndarray,
    /// NVIDIA GPU, `burn::backend::Cuda` (binaries built with `--features cuda`).
    Cuda,
}

/// The CPU backend.
pub type NdArrayBackend = burn::backend::NdArray;

/// The CUDA backend.
#[cfg(feature = "cuda")]
pub type CudaBackend = burn::backend::Cuda;

/// The error for `--backend cuda` in a binary built without CUDA.
pub fn cuda_missing() -> Box<dyn std::error::Error> {
    "this binary was built without CUDA support; rebuild with \
     `CUDARC_CUDA_VERSION=13000 cargo build --release --features cuda`"
        .into()
}

/// Calls `$body` with the type alias `$B` bound to the chosen backend (not autodiff) and
/// `$device` to its default device.
#[macro_export]
macro_rules! with_backend {
    ($kind:expr, |$B:ident, $device:ident| $body:expr) => {{
        match $kind {
            $crate::cli::backend::BackendKind::Ndarray => {
                type $B = $crate::cli::backend::NdArrayBackend;
                let $device = $crate::cli::backend::default_device::<$B>();
                $body
            }
            #[cfg(feature = "cuda")]
            $crate::cli::backend::BackendKind::Cuda => {
                type $B = $crate::cli::backend::CudaBackend;
                let $device = $crate::cli::backend::default_device::<$B>();
                $body
            }
            #[cfg(not(feature = "cuda"))]
            $crate::cli::backend::BackendKind::Cuda => Err($crate::cli::backend::cuda_missing()),
        }
    }};
}

/// The default device of backend `B`.
pub fn default_device<B: burn::tensor::backend::Backend>() -> B::Device {
    Default::default()
}
