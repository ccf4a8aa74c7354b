//! PNG figures of an [`ExorlReport`], in the spirit of the paper's Figures 4 and 5:
//!
//! - [`plot_dynamics`]: one panel per domain, x = evaluation dynamics K, y = the selected
//!   all-task score (mean ± std across seeds), one line per method; with TD3-GRU runs a last
//!   panel shows the aggregate normalised to TD3-GRU (IQM across domains).
//! - [`plot_all_task_curves`]: one panel per (domain, K), x = learning step, y = the all-task
//!   score averaged across seeds (± std).

use super::curves::{Axes, CurveOptions, CurvesInfo, Panel, Series, render};
use super::exorl::{DomainResult, ExorlReport, KKey, MethodResult, k_role};
use crate::Result;
use std::path::Path;

/// One line per method of a domain, its points from `points`.
fn method_series(
    d: &DomainResult,
    points: impl Fn(&MethodResult) -> Vec<(f64, f64, f64)>,
) -> Vec<Series> {
    d.methods
        .iter()
        .map(|m| Series {
            label: m.display.clone(),
            points: points(m),
        })
        .collect()
}

fn order(report: &ExorlReport) -> Vec<String> {
    report.methods.iter().map(|m| m.1.clone()).collect()
}

/// Draws score against K (see the module docs) into `out_png`.
///
/// # Errors
/// Drawing, encoding or writing errors; a NaN aggregate.
pub fn plot_dynamics(
    report: &ExorlReport,
    out_png: &Path,
    opts: &CurveOptions,
) -> Result<CurvesInfo> {
    let mut panels: Vec<Panel> = report
        .domains
        .iter()
        .map(|d| Panel {
            caption: d.domain.clone(),
            series: method_series(d, |m| {
                m.all
                    .iter()
                    .map(|(k, s)| (k.0, s.value.mean, s.value.std))
                    .collect()
            }),
        })
        .collect();
    if report.methods.iter().any(|m| m.0 == "td3-gru") {
        let mut series = Vec::new();
        for (key, display) in &report.methods {
            let mut points = Vec::new();
            for &k in &report.dynamics {
                if let Some(v) = report.normalised(key, k)? {
                    points.push((k, v, 0.0));
                }
            }
            series.push(Series {
                label: display.clone(),
                points,
            });
        }
        panels.push(Panel {
            caption: "all domains, ÷ TD3-GRU (IQM)".into(),
            series,
        });
    }
    let fmt = |k: f64| format!("{}", (k * 100.0).round() / 100.0);
    let train: Vec<String> = report
        .train_dynamics
        .iter()
        .map(|k| k.to_string())
        .collect();
    let x_desc = format!(
        "dynamics K (mass and damping scale; trained at {})",
        train.join(", ")
    );
    let title = format!(
        "{}: all-task score at the selected step vs dynamics K",
        report.title
    );
    let axes = Axes {
        title: &title,
        x_desc: &x_desc,
        y_desc: "all-task score",
        x_fmt: &fmt,
        x_from_zero: false,
    };
    render(&panels, &order(report), &axes, opts, out_png)
}

/// Draws the all-task learning curves (see the module docs) into `out_png`.
///
/// # Errors
/// Drawing, encoding or writing errors.
pub fn plot_all_task_curves(
    report: &ExorlReport,
    out_png: &Path,
    opts: &CurveOptions,
) -> Result<CurvesInfo> {
    let mut panels = Vec::new();
    for d in &report.domains {
        for &k in &report.dynamics {
            panels.push(Panel {
                caption: format!(
                    "{}, K = {k} ({})",
                    d.domain,
                    k_role(k, &report.train_dynamics)
                ),
                series: method_series(d, |m| {
                    m.curves
                        .get(&KKey(k))
                        .map(|c| c.iter().map(|p| (p.0 as f64, p.1, p.2)).collect())
                        .unwrap_or_default()
                }),
            });
        }
    }
    let title = format!(
        "{}: all-task score per checkpoint, mean ± std over seeds",
        report.title
    );
    let fmt = |x: f64| super::curves::step_label(x);
    let axes = Axes {
        title: &title,
        x_desc: "learning step",
        y_desc: "all-task score",
        x_fmt: &fmt,
        x_from_zero: true,
    };
    render(&panels, &order(report), &axes, opts, out_png)
}
