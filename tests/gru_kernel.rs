//! The fused GRU kernels (`fpmem::memory::gru_fused`) against the generic GRU, on Burn's WGPU
//! backend. Without a GPU this runs on Mesa's llvmpipe (Vulkan on the CPU), so CI checks the
//! kernels' arithmetic on every push; `fpmem selftest --backend cuda` runs the same check on
//! CUDA. Built only with `--features wgpu`.
#![cfg(feature = "wgpu")]

use burn::backend::Autodiff;
use burn::tensor::backend::Backend;
use fpmem::cli::backend::WgpuBackend;
use fpmem::memory::conformance::{self, CheckShape};
use fpmem::memory::{MemoryConfig, gru_fused};

type Ad = Autodiff<WgpuBackend>;

/// One test, because the fused/generic switch is process-wide.
#[test]
fn fused_gru_equals_generic_on_wgpu() {
    let device = Default::default();
    assert!(gru_fused::available::<Ad>());
    assert!(gru_fused::available::<WgpuBackend>());
    // Both fused paths: the persistent kernels (on llvmpipe a single-cube grid, which the
    // two narrow cases fit; the wide one takes the per-step kernels) and the per-step kernels,
    // these with Burn's products and with fpmem's tile kernel (`FPMEM_GRU_TILE`; f32 FMAs on
    // llvmpipe, which has no tensor cores).
    for (persistent, tile) in [(true, false), (false, false), (false, true)] {
        gru_fused::set_persistent(persistent);
        gru_fused::set_tile(tile);
        let launches = gru_fused::persistent_launches();
        let (tile_fwd, tile_bwd) = gru_fused::tile_passes();
        Ad::seed(&device, 3);
        let reports = conformance::check_fused_gru::<Ad>(&device, 1e-5).unwrap();
        for r in &reports {
            println!("persistent {persistent}, tile {tile}: {r}");
        }
        assert_eq!(
            reports.len(),
            12,
            "three GRU cases × repeat, outputs, state, gradients"
        );
        assert!(reports.iter().all(|r| r.passed), "{reports:#?}");
        let ran = gru_fused::persistent_launches() - launches;
        if persistent {
            // 1-layer and 2-layer narrow cases: 3 layers, each a forward and a backward pass,
            // and every case runs its fused pass twice.
            assert_eq!(ran, 12, "persistent kernels launched");
        } else {
            assert_eq!(ran, 0, "persistent kernels launched while off");
        }
        // The one-launch tile steps (forward and backward) ran exactly when on: every layer
        // the persistent kernels do not take goes through them.
        let (fwd, bwd) = gru_fused::tile_passes();
        let (fwd, bwd) = (fwd - tile_fwd, bwd - tile_bwd);
        if tile {
            assert!(fwd >= 4 && bwd >= 4, "tile passes {fwd} / {bwd}");
        } else {
            assert_eq!((fwd, bwd), (0, 0), "tile passes while off");
        }
    }
    gru_fused::set_persistent(true);
    gru_fused::set_tile(false);
    // The fused path is the one the memory model takes (switch on), and the rest of the
    // conformance checks hold through it: step (generic cell) ≡ sequence (fused loop).
    gru_fused::set_enabled(true);
    let model = MemoryConfig::Gru(
        fpmem::memory::GruMemoryConfig::new()
            .with_d_input(5)
            .with_d_hidden(7)
            .with_n_layers(2),
    )
    .init::<WgpuBackend>(&device)
    .unwrap();
    let forward = conformance::run_forward_checks::<WgpuBackend>(
        "gru",
        &model,
        CheckShape::TINY,
        1e-5,
        &device,
    )
    .unwrap();
    for r in &forward {
        println!("{r}");
    }
    assert!(forward.iter().all(|r| r.passed), "{forward:#?}");
}
