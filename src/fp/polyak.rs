//! Polyak averaging of target networks: `target ← (1 − τ)·target + τ·online` for every float
//! parameter (`algorithms.md` §1: τ = 0.01 every update for F̄, B̄, ψ̄).
//!
//! The online module lives on an autodiff backend, the target on its inner backend (obtained
//! once with `online.valid()`). Both have the same structure, so visiting both in traversal
//! order pairs their parameters.

use burn::module::{AutodiffModule, Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;
use burn::tensor::backend::{AutodiffBackend, Backend};

struct CollectInner<B: AutodiffBackend>(Vec<Tensor<B::InnerBackend, 1>>);

impl<B: AutodiffBackend> ModuleVisitor<B> for CollectInner<B> {
    fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<B, D>>) {
        let t = p.val().inner();
        let n = t.shape().num_elements();
        self.0.push(t.reshape([n]));
    }
}

struct Blend<B: Backend> {
    src: std::vec::IntoIter<Tensor<B, 1>>,
    tau: f64,
    mismatch: bool,
}

impl<B: Backend> ModuleMapper<B> for Blend<B> {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
        let Some(src) = self.src.next() else {
            self.mismatch = true;
            return p;
        };
        let tau = self.tau;
        p.map(|t| {
            let dims = t.dims();
            if src.dims()[0] != t.shape().num_elements() {
                return t;
            }
            t.mul_scalar(1.0 - tau) + src.reshape(dims).mul_scalar(tau)
        })
    }
}

/// Returns `target` moved towards `online` by `tau` (`tau = 1` copies `online`).
///
/// # Panics
/// Never; if the two modules' structures differ (a programming error) the extra parameters
/// are left unchanged and a debug assertion fires.
pub fn polyak<B: AutodiffBackend, M: AutodiffModule<B>>(
    target: M::InnerModule,
    online: &M,
    tau: f64,
) -> M::InnerModule {
    let mut c = CollectInner::<B>(Vec::new());
    online.visit(&mut c);
    let mut blend = Blend {
        src: c.0.into_iter(),
        tau,
        mismatch: false,
    };
    let out = target.map(&mut blend);
    debug_assert!(
        !blend.mismatch && blend.src.len() == 0,
        "module structures differ"
    );
    out
}
