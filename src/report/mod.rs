//! `fpmem report`: the paper's POPGym results from training run directories.
//!
//! - [`runs`]: find and load run directories (`config.toml`, `evals.jsonl`) into [`Run`]s.
//! - [`table`]: the MMER table (the paper's Table 4) as markdown and CSV.
//! - [`curves`]: learning curves as a PNG.
//!
//! ```no_run
//! use fpmem::report::{load_runs, mmer_table, plot_curves};
//! use std::path::{Path, PathBuf};
//! let runs = load_runs(&[PathBuf::from("runs")])?;
//! let table = mmer_table(&runs, Some(500_000))?;
//! println!("{}", table.to_markdown());
//! plot_curves(&runs, Path::new("curves.png"))?;
//! # Ok::<(), fpmem::Error>(())
//! ```

pub mod curves;
pub mod runs;
pub mod table;

pub use curves::{CurveOptions, CurvesInfo, TextMode, plot_curves, plot_curves_with};
pub use runs::{Run, find_run_dirs, load_runs};
pub use table::{Cell, Row, Table, mmer_table};

use crate::train::write_atomic;
use crate::{Error, Result};
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temporary file in the same directory, then a rename.
pub fn write_atomic_bytes(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let tmp = dir.join(format!(
        ".tmp-{}-{}",
        std::process::id(),
        path.file_name().and_then(|s| s.to_str()).unwrap_or("file")
    ));
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// The markdown table.
    pub table_md: PathBuf,
    /// The CSV table.
    pub table_csv: PathBuf,
    /// The learning curves.
    pub curves_png: PathBuf,
    /// The table.
    pub table: Table,
    /// What the plot holds (and whether it has text).
    pub curves: CurvesInfo,
}

/// Builds the MMER table and learning curves of `runs` (checkpoints at steps ≤ `max_step`) and
/// writes `out/table.md`, `out/table.csv` and `out/curves.png`, creating `out`.
///
/// # Errors
/// See [`mmer_table`] and [`plot_curves_with`]; [`Error::Io`] when `out` cannot be written.
pub fn write_report(runs: &[Run], out: &Path, max_step: Option<u64>) -> Result<ReportFiles> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let table = mmer_table(runs, max_step)?;
    let table_md = out.join("table.md");
    let table_csv = out.join("table.csv");
    let curves_png = out.join("curves.png");
    write_atomic(&table_md, &table.to_markdown())?;
    write_atomic(&table_csv, &table.to_csv())?;
    let opts = CurveOptions {
        max_step,
        ..CurveOptions::default()
    };
    let curves = plot_curves_with(runs, &curves_png, &opts)?;
    Ok(ReportFiles {
        table_md,
        table_csv,
        curves_png,
        table,
        curves,
    })
}
