//! `fpmem bench update --host-profile PATH`: where the host's time goes while learning steps
//! are enqueued.
//!
//! On CUDA a paper-scale learning step is bound by the host (BENCHMARKS.md): the calling thread
//! builds Burn's operations and autodiff graph, CubeCL's device thread (named `DS…`) turns
//! them into launches. The GPU machine has no `perf`, so this samples the process itself
//! (`pprof`, `SIGPROF` at ≈ 1 kHz of CPU time, so each thread is sampled in proportion to the
//! CPU it uses — a thread spinning on a full or empty queue shows up as spinning) and writes a
//! plain-text summary per thread: samples in all, then the functions with the most samples
//! **inclusive** (the function or anything it called) and **self** (the innermost frame).
//! Built only with the `host-profile` feature.

use std::path::Path;

/// Runs `work` under the sampling profiler and writes the summary to `path` (atomically).
///
/// # Errors
/// The profiler could not start, `work` failed, or `path` could not be written.
#[cfg(feature = "host-profile")]
pub(crate) fn profile(
    path: &Path,
    work: impl FnOnce() -> crate::Result<()>,
) -> Result<(), Box<dyn std::error::Error>> {
    use std::collections::HashMap;
    let guard = pprof::ProfilerGuardBuilder::default()
        .frequency(997)
        .blocklist(&["libgcc", "vdso"])
        .build()?;
    work()?;
    let report = guard.report().build()?;
    drop(guard);
    // Per thread: samples, inclusive and self counts per function.
    struct Thread {
        samples: isize,
        inclusive: HashMap<String, isize>,
        leaf: HashMap<String, isize>,
    }
    let mut threads: HashMap<String, Thread> = HashMap::new();
    for (frames, &count) in &report.data {
        let t = threads
            .entry(thread_group(&frames.thread_name))
            .or_insert_with(|| Thread {
                samples: 0,
                inclusive: HashMap::new(),
                leaf: HashMap::new(),
            });
        t.samples += count;
        let names: Vec<String> = frames
            .frames
            .iter()
            .flatten()
            .map(|s| short_name(&s.name()))
            .filter(|n| !is_profiler_frame(n))
            .collect();
        if let Some(first) = names.first() {
            *t.leaf.entry(first.clone()).or_default() += count;
        }
        let mut seen = std::collections::HashSet::new();
        for n in names {
            if seen.insert(n.clone()) {
                *t.inclusive.entry(n).or_default() += count;
            }
        }
    }
    let mut text = String::new();
    let mut order: Vec<_> = threads.into_iter().collect();
    order.sort_by_key(|(_, t)| -t.samples);
    for (name, t) in order {
        text += &format!("== thread {name}: {} samples\n", t.samples);
        for (title, map, top) in [("inclusive", &t.inclusive, 60), ("self", &t.leaf, 40)] {
            text += &format!("-- {title}\n");
            let mut v: Vec<_> = map.iter().collect();
            v.sort_by_key(|(_, c)| -**c);
            for (f, c) in v.into_iter().take(top) {
                text += &format!(
                    "{:>7} {:>5.1}%  {f}\n",
                    c,
                    100.0 * *c as f64 / t.samples.max(1) as f64
                );
            }
        }
        text += "\n";
    }
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text)?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Without the `host-profile` feature: an error that says so.
#[cfg(not(feature = "host-profile"))]
pub(crate) fn profile(
    _path: &Path,
    _work: impl FnOnce() -> crate::Result<()>,
) -> Result<(), Box<dyn std::error::Error>> {
    Err("this fpmem was built without the `host-profile` feature (cargo build --features host-profile)".into())
}

/// Threads named alike (`DS…` device runners, numbered workers) counted together.
#[cfg_attr(not(feature = "host-profile"), allow(dead_code))]
fn thread_group(name: &str) -> String {
    name.trim_end_matches(|c: char| c.is_ascii_digit() || c == '-')
        .to_string()
}

/// A demangled symbol without its trailing hash (`::h0123456789abcdef`), at most 200 chars.
#[cfg_attr(not(feature = "host-profile"), allow(dead_code))]
fn short_name(name: &str) -> String {
    let base = match name.rfind("::h") {
        Some(i) if name.len() - i == 19 && name[i + 3..].chars().all(|c| c.is_ascii_hexdigit()) => {
            &name[..i]
        }
        _ => name,
    };
    base.chars().take(200).collect()
}

#[cfg_attr(not(feature = "host-profile"), allow(dead_code))]
fn is_profiler_frame(name: &str) -> bool {
    name.starts_with("pprof::")
        || name.starts_with("backtrace::")
        || name.contains("perf_signal_handler")
        || name == "Unknown"
}

#[cfg(test)]
mod tests {
    use super::{short_name, thread_group};

    #[test]
    fn names_lose_their_hash_and_threads_their_numbers() {
        assert_eq!(
            short_name("burn_autodiff::ops::tensor::float_add::h0123456789abcdef"),
            "burn_autodiff::ops::tensor::float_add"
        );
        assert_eq!(short_name("main"), "main");
        assert_eq!(short_name("a::hb"), "a::hb");
        assert_eq!(thread_group("DSU-3-0"), "DSU");
        assert_eq!(thread_group("fpmem"), "fpmem");
    }
}
