//! Optional phase timing of a learning step (`fpmem bench update --phases`).
//!
//! While switched on ([`set_enabled`]), every [`mark`] waits for the device to finish its
//! queued work (`Backend::sync`) and records the wall time since the previous mark of this
//! thread under the mark's name; [`take`] returns and clears them. Off (the default), a mark is
//! one relaxed atomic load. The syncs serialise host and device, so the phases' sum exceeds the
//! unprofiled step time by the overlap that the syncs remove; the phases say where the time
//! goes, the unprofiled median says how much there is.
//!
//! With `FPMEM_MARKS=1` in the environment every mark is also printed to stderr as
//! `[fpmem mark] NAME`; together with CubeCL's kernel log on stderr (`cubecl.toml`:
//! `[profiling.logger]` `level = "minimal"`, `stderr = true`) that attributes each launched
//! kernel to a phase of the step (what `scripts/launches.py` counts).

use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::tensor::backend::Backend;

static ON: AtomicBool = AtomicBool::new(false);

/// The last mark's time and the phases recorded since [`start`].
type Marks = (Option<Instant>, Vec<(&'static str, f64)>);

thread_local! {
    static MARKS: RefCell<Marks> = const { RefCell::new((None, Vec::new())) };
}

/// Switches phase timing on or off for the whole process.
pub fn set_enabled(on: bool) {
    ON.store(on, Ordering::Relaxed);
}

/// Whether phase timing is on.
pub fn enabled() -> bool {
    ON.load(Ordering::Relaxed)
}

/// Whether `FPMEM_MARKS=1` asks for the marks on stderr (read once).
fn print_marks() -> bool {
    static PRINT: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PRINT.get_or_init(|| std::env::var("FPMEM_MARKS").is_ok_and(|v| v == "1"))
}

/// Ends the phase `name` (it began at the previous mark, or at [`start`]).
pub fn mark<B: Backend>(device: &B::Device, name: &'static str) {
    if !enabled() {
        return;
    }
    let _ = B::sync(device);
    let now = Instant::now();
    if print_marks() {
        eprintln!("[fpmem mark] {name}");
    }
    MARKS.with(|m| {
        let mut m = m.borrow_mut();
        if let Some(prev) = m.0 {
            m.1.push((name, (now - prev).as_secs_f64() * 1e3));
        }
        m.0 = Some(now);
    });
}

/// Starts timing (syncs the device, clears earlier marks).
pub fn start<B: Backend>(device: &B::Device) {
    if !enabled() {
        return;
    }
    let _ = B::sync(device);
    if print_marks() {
        eprintln!("[fpmem mark] start");
    }
    MARKS.with(|m| *m.borrow_mut() = (Some(Instant::now()), Vec::new()));
}

/// The phases since [`start`]: `(name, milliseconds)` in order.
pub fn take() -> Vec<(&'static str, f64)> {
    MARKS.with(|m| std::mem::take(&mut m.borrow_mut().1))
}
