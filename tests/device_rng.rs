//! The device random numbers the agents draw on the backend itself (the task vectors z and the
//! mixing coin of `fp::fb` / `fp::hilp`, the actor's smoothing noise of `fp::nets`): moments,
//! independence of neighbouring elements and of successive draws, and reseeding. On ndarray
//! always; with `--features wgpu` also on Burn's CubeCL random kernels (the ones CUDA runs),
//! over WGPU/llvmpipe.

mod common;

use burn::tensor::backend::Backend;
use burn::tensor::{Distribution, Tensor};
use common::{corr, mean, var};

fn values<B: Backend>(t: Tensor<B, 2>) -> Vec<f64> {
    t.into_data()
        .to_vec::<f32>()
        .unwrap()
        .into_iter()
        .map(f64::from)
        .collect()
}

/// `n × d` standard normals and `n` uniforms, as the FB update draws them each step.
fn check_rng<B: Backend>(device: &B::Device) {
    let (n, d) = (512usize, 50usize);
    let count = (n * d) as f64;
    // 5 standard errors for each statistic.
    let se = 5.0 / count.sqrt();
    B::seed(device, 11);
    let z = values(Tensor::<B, 2>::random(
        [n, d],
        Distribution::Normal(0.0, 1.0),
        device,
    ));
    let z2 = values(Tensor::<B, 2>::random(
        [n, d],
        Distribution::Normal(0.0, 1.0),
        device,
    ));
    assert!(mean(&z).abs() < se, "mean {}", mean(&z));
    assert!(
        (var(&z) - 1.0).abs() < 5.0 * (2.0 / count).sqrt(),
        "var {}",
        var(&z)
    );
    // Fourth moment of a normal is 3: catches a uniform or a clipped sampler.
    let kurt = z.iter().map(|v| v.powi(4)).sum::<f64>() / count;
    // (Its standard error: √((E x⁸ − 9) / count) = √(96 / count).)
    assert!(
        (kurt - 3.0).abs() < 5.0 * (96.0 / count).sqrt(),
        "fourth moment {kurt}"
    );
    // Neighbours in memory (along d), across rows (along n) and between two successive draws.
    let along_d: (Vec<f64>, Vec<f64>) = (0..n * d - 1)
        .filter(|i| (i + 1) % d != 0)
        .map(|i| (z[i], z[i + 1]))
        .unzip();
    let along_n: (Vec<f64>, Vec<f64>) = (0..(n - 1) * d).map(|i| (z[i], z[i + d])).unzip();
    let c_d = corr(&along_d.0, &along_d.1);
    let c_n = corr(&along_n.0, &along_n.1);
    let c_draws = corr(&z, &z2);
    println!(
        "mean {:.4} var {:.4} m4 {kurt:.3} corr d {c_d:.4} n {c_n:.4} draws {c_draws:.4} (5 se {se:.4})",
        mean(&z),
        var(&z)
    );
    assert!(c_d.abs() < se * 1.05, "lag-1 correlation along d {c_d}");
    assert!(c_n.abs() < se * 1.05, "lag-1 correlation along n {c_n}");
    assert!(
        c_draws.abs() < se,
        "correlation of successive draws {c_draws}"
    );
    // No two rows equal (a per-row seed reuse would repeat them).
    let rows: std::collections::HashSet<Vec<u32>> = z
        .chunks(d)
        .map(|r| r.iter().map(|v| (*v as f32).to_bits()).collect())
        .collect();
    assert_eq!(rows.len(), n, "repeated rows");
    // Squares of neighbours uncorrelated too (dependence a linear correlation misses).
    let sq = |v: &[f64]| v.iter().map(|x| x * x).collect::<Vec<_>>();
    let c_sq = corr(&sq(&along_d.0), &sq(&along_d.1));
    assert!(
        c_sq.abs() < se * 1.05,
        "correlation of squares along d {c_sq}"
    );
    // Uniforms in [0, 1): mean 1/2, variance 1/12, lag-1 independent across many draws.
    let mut u = Vec::new();
    for _ in 0..64 {
        u.extend(values(Tensor::<B, 2>::random(
            [n, 1],
            Distribution::Default,
            device,
        )));
    }
    assert!(u.iter().all(|v| (0.0..1.0).contains(v)));
    let ucount = u.len() as f64;
    assert!(
        (mean(&u) - 0.5).abs() < 5.0 * (1.0 / 12.0 / ucount).sqrt(),
        "{}",
        mean(&u)
    );
    assert!((var(&u) - 1.0 / 12.0).abs() < 0.005, "{}", var(&u));
    let c_u = corr(&u[..u.len() - 1], &u[1..]);
    assert!(c_u.abs() < 5.0 / ucount.sqrt(), "uniform lag-1 {c_u}");
    // Reseeding repeats the stream.
    B::seed(device, 11);
    let again = values(Tensor::<B, 2>::random(
        [n, d],
        Distribution::Normal(0.0, 1.0),
        device,
    ));
    assert_eq!(again, z, "the same seed gives the same draw");
}

#[test]
fn ndarray_device_rng_has_the_expected_statistics() {
    check_rng::<burn::backend::NdArray>(&Default::default());
}

#[cfg(feature = "wgpu")]
#[test]
fn cubecl_device_rng_has_the_expected_statistics() {
    check_rng::<fpmem::cli::backend::WgpuBackend>(&Default::default());
}
