//! The `--backend` switch of the commands that run tensor code.

use clap::ValueEnum;

/// A Burn backend the binary can run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BackendKind {
    /// CPU, `burn::backend::NdArray` (always available).
    Ndarray,
    /// NVIDIA GPU: Burn's CubeCL backend on CUDA without op fusion, where the GRU recurrence
    /// runs as fpmem's fused kernels (`memory::gru_fused`; `FPMEM_GRU_KERNEL=generic` for the
    /// generic loop); binaries built with `--features cuda`.
    Cuda,
    /// NVIDIA GPU: `burn::backend::Cuda` as Burn ships it (with op fusion; the generic GRU
    /// loop, fused by Burn instead); binaries built with `--features cuda`.
    CudaFusion,
    /// Any Vulkan/Metal/DX12 device, including Mesa's CPU rasteriser llvmpipe: Burn's CubeCL
    /// backend on WGPU without op fusion, with the fused GRU kernels; binaries built with
    /// `--features wgpu`.
    Wgpu,
}

impl BackendKind {
    /// The tolerance of `fpmem selftest`'s equivalence checks on this backend: 1e-5 on the
    /// CPU, 1e-4 on GPUs (the memory-model issue's acceptance).
    pub fn tolerance(self) -> f32 {
        match self {
            BackendKind::Ndarray => 1e-5,
            BackendKind::Cuda | BackendKind::CudaFusion | BackendKind::Wgpu => 1e-4,
        }
    }
}

/// The CPU backend.
pub type NdArrayBackend = burn::backend::NdArray;

/// The CUDA backend without op fusion (the fused GRU kernels' backend).
#[cfg(feature = "cuda")]
pub type CudaBackend = burn_cubecl::CubeBackend<cubecl::cuda::CudaRuntime, f32, i32, u8>;

/// Burn's stock CUDA backend (with op fusion).
#[cfg(feature = "cuda")]
pub type CudaFusionBackend = burn::backend::Cuda;

/// The WGPU backend without op fusion.
#[cfg(feature = "wgpu")]
pub type WgpuBackend = burn_cubecl::CubeBackend<cubecl::wgpu::WgpuRuntime, f32, i32, u32>;

/// The error for a backend this binary was built without.
pub fn backend_missing(kind: BackendKind) -> Box<dyn std::error::Error> {
    let feature = match kind {
        BackendKind::Wgpu => "`cargo build --release --features wgpu`",
        _ => "`CUDARC_CUDA_VERSION=13000 cargo build --release --features cuda`",
    };
    format!("this binary was built without the {kind:?} backend; rebuild with {feature}").into()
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
            #[cfg(feature = "cuda")]
            $crate::cli::backend::BackendKind::CudaFusion => {
                type $B = $crate::cli::backend::CudaFusionBackend;
                let $device = $crate::cli::backend::default_device::<$B>();
                $body
            }
            #[cfg(feature = "wgpu")]
            $crate::cli::backend::BackendKind::Wgpu => {
                type $B = $crate::cli::backend::WgpuBackend;
                let $device = $crate::cli::backend::default_device::<$B>();
                $body
            }
            #[allow(unreachable_patterns)]
            other => Err($crate::cli::backend::backend_missing(other)),
        }
    }};
}

/// The default device of backend `B`.
pub fn default_device<B: burn::tensor::backend::Backend>() -> B::Device {
    Default::default()
}
