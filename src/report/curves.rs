//! Learning curves as a PNG: one panel per environment, x = learning step, y = checkpoint IQM,
//! one line per method = mean over seeds, a shaded band of ± one std across seeds.
//!
//! Pure Rust: `plotters` draws into an RGB buffer, the `png` crate encodes it, and the file is
//! written atomically. Text (title, axis labels, tick labels, legend) is drawn with a TrueType
//! font found on disk at run time ([`system_font`]); when none is found the plot is drawn
//! without any text and [`CurvesInfo::font`] is `None`.

use super::runs::{Run, env_rank, method_display, method_rank};
use crate::eval::mean_std;
use crate::{Error, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// How text is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TextMode {
    /// Use a system font if one is found ([`system_font`]), else draw without text.
    #[default]
    Auto,
    /// Draw without text.
    Off,
}

/// Layout of the figure.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveOptions {
    /// Width of one panel in pixels.
    pub panel_width: u32,
    /// Height of one panel in pixels.
    pub panel_height: u32,
    /// Panels per row at most.
    pub max_columns: u32,
    /// Height of the title strip above the panels.
    pub title_height: u32,
    /// Only plot checkpoints at steps ≤ this (`None`: all).
    pub max_step: Option<u64>,
    /// Text drawing.
    pub text: TextMode,
}

impl Default for CurveOptions {
    /// 640 × 420 panels, at most 3 per row, a 40-pixel title strip, all steps, text if a
    /// font is found.
    fn default() -> Self {
        CurveOptions {
            panel_width: 640,
            panel_height: 420,
            max_columns: 3,
            title_height: 40,
            max_step: None,
            text: TextMode::Auto,
        }
    }
}

impl CurveOptions {
    /// The image size for `panels` panels: `columns · panel_width` ×
    /// `title_height + rows · panel_height`, with `columns = min(panels, max_columns)`.
    pub fn image_size(&self, panels: usize) -> (u32, u32) {
        let panels = panels.max(1) as u32;
        let cols = panels.min(self.max_columns.max(1));
        let rows = panels.div_ceil(cols);
        (
            cols * self.panel_width,
            self.title_height + rows * self.panel_height,
        )
    }
}

/// What [`plot_curves`] drew.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvesInfo {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Panels (environments).
    pub panels: usize,
    /// The font file text was drawn with; `None` when the plot has no text.
    pub font: Option<PathBuf>,
}

/// The registered font family name.
const FAMILY: &str = "fpmem-report-sans";

/// Finds a TrueType/OpenType font on this machine and registers it with plotters (once per
/// process). Looks at `$FPMEM_FONT`, then common sans-serif paths (DejaVu, Liberation, Noto,
/// Arial), then any `.ttf`/`.otf` under the usual font directories, then the DejaVu Sans that
/// matplotlib bundles in a Python installation (`/usr`, `/usr/local`, `/opt/conda`,
/// `$CONDA_PREFIX`, `$VIRTUAL_ENV`, `~/.local`). `None` when nothing loads.
pub fn system_font() -> Option<&'static Path> {
    static FONT: OnceLock<Option<PathBuf>> = OnceLock::new();
    FONT.get_or_init(|| {
        font_candidates()
            .into_iter()
            .find(|p| register(p).is_some())
    })
    .as_deref()
}

fn register(path: &Path) -> Option<()> {
    let bytes = std::fs::read(path).ok()?;
    // plotters keeps fonts for the life of the process; it needs `'static` bytes.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font(FAMILY, FontStyle::Normal, bytes).ok()
}

fn font_candidates() -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Some(p) = std::env::var_os("FPMEM_FONT") {
        out.push(PathBuf::from(p));
    }
    for p in [
        "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu/DejaVuSans.ttf",
        "/usr/share/fonts/TTF/DejaVuSans.ttf",
        "/usr/share/fonts/dejavu-sans-fonts/DejaVuSans.ttf",
        "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
        "/usr/share/fonts/liberation-sans/LiberationSans-Regular.ttf",
        "/usr/share/fonts/truetype/noto/NotoSans-Regular.ttf",
        "/usr/share/fonts/noto/NotoSans-Regular.ttf",
        "/System/Library/Fonts/Supplemental/Arial.ttf",
        "/Library/Fonts/Arial.ttf",
        "C:\\Windows\\Fonts\\arial.ttf",
    ] {
        let p = PathBuf::from(p);
        if p.is_file() {
            out.push(p);
        }
    }
    let home = std::env::var_os("HOME").map(PathBuf::from);
    let mut roots = vec![
        PathBuf::from("/usr/share/fonts"),
        PathBuf::from("/usr/local/share/fonts"),
    ];
    if let Some(home) = &home {
        roots.push(home.join(".local/share/fonts"));
        roots.push(home.join(".fonts"));
    }
    let mut found = Vec::new();
    for root in roots {
        scan_fonts(&root, 0, &mut found);
    }
    // Plain sans-serif faces first, then the rest; by path within each group.
    found.sort_by_key(|p| {
        let name = p
            .file_name()
            .map(|n| n.to_string_lossy().to_lowercase())
            .unwrap_or_default();
        let plain = name.contains("sans")
            && !["bold", "italic", "oblique", "mono", "condensed", "light"]
                .iter()
                .any(|w| name.contains(w));
        (!plain, p.clone())
    });
    out.extend(found);
    // Last: the DejaVu Sans that matplotlib bundles, for machines with Python but no system
    // fonts (headless GPU servers often are).
    let mut prefixes = vec![
        PathBuf::from("/usr"),
        PathBuf::from("/usr/local"),
        PathBuf::from("/opt/conda"),
    ];
    for var in ["CONDA_PREFIX", "VIRTUAL_ENV"] {
        if let Some(p) = std::env::var_os(var) {
            prefixes.push(PathBuf::from(p));
        }
    }
    if let Some(home) = &home {
        prefixes.push(home.join(".local"));
    }
    out.extend(matplotlib_fonts(&prefixes));
    out
}

/// `PREFIX/lib/python3*/{site,dist}-packages/matplotlib/mpl-data/fonts/ttf/DejaVuSans.ttf`
/// for each prefix, where the file exists.
fn matplotlib_fonts(prefixes: &[PathBuf]) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for prefix in prefixes {
        let Ok(entries) = std::fs::read_dir(prefix.join("lib")) else {
            continue;
        };
        let mut pythons: Vec<PathBuf> = entries
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with("python3"))
            .map(|e| e.path())
            .collect();
        pythons.sort();
        for py in pythons {
            for packages in ["site-packages", "dist-packages"] {
                let font = py
                    .join(packages)
                    .join("matplotlib/mpl-data/fonts/ttf/DejaVuSans.ttf");
                if font.is_file() {
                    out.push(font);
                }
            }
        }
    }
    out
}

fn scan_fonts(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
    if depth > 6 {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let Ok(ft) = entry.file_type() else { continue };
        if ft.is_dir() {
            scan_fonts(&path, depth + 1, out);
        } else {
            let ext = path
                .extension()
                .map(|e| e.to_string_lossy().to_lowercase())
                .unwrap_or_default();
            if ext == "ttf" || ext == "otf" {
                out.push(path);
            }
        }
    }
}

/// One method's curve on one environment: per checkpoint step, mean and std over the seeds
/// that have an evaluation at that step.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// The method as the paper spells it.
    pub method: String,
    /// `(step, mean, std, seeds)` in step order.
    pub points: Vec<(u64, f64, f64, usize)>,
}

/// The curves of every environment: `(environment label, curves in column order)`, in the
/// paper's row order. Seeds whose checkpoints differ are averaged per step over the seeds that
/// have that step.
///
/// # Errors
/// Only when a metric cannot be computed (a NaN checkpoint score).
pub fn curves(runs: &[Run], max_step: Option<u64>) -> Result<Vec<(String, Vec<Curve>)>> {
    /// (rank in the paper's order, name).
    type Key = (usize, String);
    /// The method's display name and its checkpoint IQMs by step over seeds.
    type Steps = (String, BTreeMap<u64, Vec<f64>>);
    let mut by_env: BTreeMap<Key, BTreeMap<Key, Steps>> = BTreeMap::new();
    for run in runs {
        let methods = by_env
            .entry((env_rank(&run.config.env), run.env_label()))
            .or_default();
        let (_, steps) = methods
            .entry((method_rank(&run.config), run.method()))
            .or_insert_with(|| {
                (
                    method_display(run.config.agent, run.config.memory),
                    BTreeMap::new(),
                )
            });
        for e in &run.evals {
            if max_step.is_none_or(|m| e.step <= m) {
                steps.entry(e.step).or_default().push(e.iqm);
            }
        }
    }
    let mut out = Vec::new();
    for ((_, env), methods) in by_env {
        let mut curves = Vec::new();
        for (_, (method, steps)) in methods {
            let mut points = Vec::with_capacity(steps.len());
            for (step, values) in steps {
                let m = mean_std(&values)?;
                points.push((step, m.mean, m.std, m.n));
            }
            curves.push(Curve { method, points });
        }
        out.push((env, curves));
    }
    Ok(out)
}

/// [`plot_curves_with`] with [`CurveOptions::default`].
pub fn plot_curves(runs: &[Run], out_png: &Path) -> Result<CurvesInfo> {
    plot_curves_with(runs, out_png, &CurveOptions::default())
}

/// Draws the learning curves of `runs` into the PNG file `out_png` (written atomically). The
/// image is [`CurveOptions::image_size`] pixels for one panel per environment.
///
/// # Errors
/// [`Error::BadInput`] when `runs` is empty; [`Error::Io`] (on `out_png`) when drawing,
/// encoding or writing fails.
pub fn plot_curves_with(runs: &[Run], out_png: &Path, opts: &CurveOptions) -> Result<CurvesInfo> {
    if runs.is_empty() {
        return Err(Error::BadInput("no runs to plot".into()));
    }
    let data = curves(runs, opts.max_step)?;
    // Colours by column so that a method has the same colour in every panel.
    let mut methods: Vec<(usize, String, String)> = runs
        .iter()
        .map(|r| {
            (
                method_rank(&r.config),
                r.method(),
                method_display(r.config.agent, r.config.memory),
            )
        })
        .collect();
    methods.sort();
    methods.dedup();
    let order: Vec<String> = methods.into_iter().map(|m| m.2).collect();
    let panels: Vec<Panel> = data
        .into_iter()
        .map(|(env, curves)| Panel {
            caption: env,
            series: curves
                .into_iter()
                .map(|c| Series {
                    label: c.method,
                    points: c.points.iter().map(|p| (p.0 as f64, p.1, p.2)).collect(),
                })
                .collect(),
        })
        .collect();
    let axes = Axes {
        title: "Zero-shot learning curves: checkpoint IQM, mean ± std over seeds",
        x_desc: "learning step",
        y_desc: "checkpoint IQM",
        x_fmt: &step_label,
        x_from_zero: true,
    };
    render(&panels, &order, &axes, opts, out_png)
}

/// One line of a panel: its legend label (which also picks its colour) and `(x, mean, std)`
/// points in x order.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Series {
    pub label: String,
    pub points: Vec<(f64, f64, f64)>,
}

/// One panel: a caption and its lines.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Panel {
    pub caption: String,
    pub series: Vec<Series>,
}

/// Title and axis texts of a figure.
pub(crate) struct Axes<'a> {
    pub title: &'a str,
    pub x_desc: &'a str,
    pub y_desc: &'a str,
    pub x_fmt: &'a dyn Fn(f64) -> String,
    /// The x axis starts at 0 (learning steps) rather than at the smallest x.
    pub x_from_zero: bool,
}

/// Draws `panels` (colours by the position of a series label in `order`) into `out_png`.
pub(crate) fn render(
    panels: &[Panel],
    order: &[String],
    axes: &Axes<'_>,
    opts: &CurveOptions,
    out_png: &Path,
) -> Result<CurvesInfo> {
    if opts.panel_width < 50 || opts.panel_height < 50 {
        return Err(Error::InvalidConfig(
            "curve panels must be at least 50 × 50 pixels".into(),
        ));
    }
    let colour_of = |label: &str| {
        let i = order.iter().position(|m| m == label).unwrap_or_default();
        PALETTE[i % PALETTE.len()]
    };
    let font = match opts.text {
        TextMode::Auto => system_font(),
        TextMode::Off => None,
    };
    let (width, height) = opts.image_size(panels.len());
    let mut buf = vec![0u8; width as usize * height as usize * 3];
    let draw_err = |e: String| {
        Error::io(
            out_png,
            std::io::Error::other(format!("drawing the curves: {e}")),
        )
    };
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
        let (title, body) = root.split_vertically(opts.title_height);
        if font.is_some() {
            // 22 px, smaller where the title is wider than the image (one narrow panel).
            let fits = |size: u32| {
                let style = TextStyle::from((FAMILY, size).into_font());
                title
                    .estimate_text_size(axes.title, &style)
                    .is_ok_and(|(w, _)| w + 16 <= width)
            };
            let size = (10..=22).rev().find(|&s| fits(s)).unwrap_or(10);
            let style = TextStyle::from((FAMILY, size).into_font())
                .pos(Pos::new(HPos::Center, VPos::Center));
            title
                .draw_text(
                    axes.title,
                    &style,
                    (width as i32 / 2, opts.title_height as i32 / 2),
                )
                .map_err(|e| draw_err(e.to_string()))?;
        }
        let cols = (panels.len().max(1) as u32).min(opts.max_columns.max(1));
        let rows = (panels.len().max(1) as u32).div_ceil(cols);
        let areas = body.split_evenly((rows as usize, cols as usize));
        for (panel, area) in panels.iter().zip(areas.iter()) {
            draw_panel(area, panel, axes, font.is_some(), &colour_of).map_err(draw_err)?;
        }
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, width, height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc
            .write_header()
            .map_err(|e| draw_err(format!("PNG encoding: {e}")))?;
        w.write_image_data(&buf)
            .map_err(|e| draw_err(format!("PNG encoding: {e}")))?;
        w.finish()
            .map_err(|e| draw_err(format!("PNG encoding: {e}")))?;
    }
    super::write_atomic_bytes(out_png, &png_bytes)?;
    Ok(CurvesInfo {
        width,
        height,
        panels: panels.len(),
        font: font.map(Path::to_path_buf),
    })
}

/// Ten distinguishable colours (the usual categorical palette).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

pub(crate) fn step_label(x: f64) -> String {
    if x.abs() >= 1e6 {
        format!("{}M", x / 1e6)
    } else if x.abs() >= 1e3 {
        format!("{}k", x / 1e3)
    } else {
        format!("{x}")
    }
}

fn draw_panel(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    panel: &Panel,
    axes: &Axes<'_>,
    text: bool,
    colour_of: &dyn Fn(&str) -> RGBColor,
) -> std::result::Result<(), String> {
    let e = |e: DrawingAreaErrorKind<_>| e.to_string();
    let pts = panel.series.iter().flat_map(|c| c.points.iter());
    let x_hi = pts.clone().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let x_lo = if axes.x_from_zero {
        0.0
    } else {
        pts.clone().map(|p| p.0).fold(f64::INFINITY, f64::min)
    };
    let (x_lo, x_hi) = if !(x_lo.is_finite() && x_hi.is_finite()) {
        (0.0, 1.0)
    } else if x_hi > x_lo {
        let pad = if axes.x_from_zero {
            0.0
        } else {
            0.05 * (x_hi - x_lo)
        };
        (x_lo - pad, x_hi + pad)
    } else {
        (x_lo - 0.5, x_hi + 0.5)
    };
    let (mut y_lo, mut y_hi) = pts.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
        (lo.min(p.1 - p.2), hi.max(p.1 + p.2))
    });
    if !(y_lo.is_finite() && y_hi.is_finite()) {
        (y_lo, y_hi) = (0.0, 1.0);
    }
    let pad = if y_hi > y_lo {
        0.05 * (y_hi - y_lo)
    } else {
        0.5
    };
    let (y_lo, y_hi) = (y_lo - pad, y_hi + pad);

    let mut builder = ChartBuilder::on(area);
    builder.margin(12);
    if text {
        builder
            .caption(&panel.caption, (FAMILY, 18).into_font())
            .x_label_area_size(40)
            .y_label_area_size(60);
    } else {
        builder.x_label_area_size(12).y_label_area_size(12);
    }
    let mut chart = builder
        .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
        .map_err(e)?;
    if text {
        chart
            .configure_mesh()
            .x_desc(axes.x_desc)
            .y_desc(axes.y_desc)
            .x_label_formatter(&|x| (axes.x_fmt)(*x))
            .label_style((FAMILY, 13).into_font())
            .axis_desc_style((FAMILY, 15).into_font())
            .light_line_style(RGBColor(238, 238, 238))
            .max_light_lines(4)
            .draw()
            .map_err(e)?;
    } else {
        // No font: a frame and a light grid instead of the labelled mesh.
        let grid = RGBColor(225, 225, 225);
        for i in 1..5 {
            let x = x_lo + (x_hi - x_lo) * i as f64 / 5.0;
            let y = y_lo + (y_hi - y_lo) * i as f64 / 5.0;
            chart
                .draw_series([
                    PathElement::new(vec![(x, y_lo), (x, y_hi)], grid),
                    PathElement::new(vec![(x_lo, y), (x_hi, y)], grid),
                ])
                .map_err(e)?;
        }
        let frame = vec![
            (x_lo, y_lo),
            (x_hi, y_lo),
            (x_hi, y_hi),
            (x_lo, y_hi),
            (x_lo, y_lo),
        ];
        chart
            .draw_series(std::iter::once(PathElement::new(frame, BLACK)))
            .map_err(e)?;
    }
    for c in &panel.series {
        let colour = colour_of(&c.label);
        if c.points.len() > 1 {
            let mut band: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.1 + p.2)).collect();
            band.extend(c.points.iter().rev().map(|p| (p.0, p.1 - p.2)));
            chart
                .draw_series(std::iter::once(Polygon::new(
                    band,
                    colour.mix(0.18).filled(),
                )))
                .map_err(e)?;
        }
        let line: Vec<(f64, f64)> = c.points.iter().map(|p| (p.0, p.1)).collect();
        let series = chart
            .draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
            .map_err(e)?;
        if text {
            series.label(c.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
            });
        }
        // Markers, so that single checkpoints show too.
        chart
            .draw_series(line.iter().map(|&p| Circle::new(p, 2, colour.filled())))
            .map_err(e)?;
    }
    if text && !panel.series.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(180, 180, 180))
            .label_font((FAMILY, 13).into_font())
            .draw()
            .map_err(e)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matplotlib_fonts_finds_the_bundled_face_under_a_prefix() {
        let root = std::env::temp_dir().join(format!("fpmem-fonts-{}", std::process::id()));
        let ttf = "matplotlib/mpl-data/fonts/ttf/DejaVuSans.ttf";
        let site = root.join("env/lib/python3.11/site-packages");
        let dist = root.join("env/lib/python3.9/dist-packages");
        for dir in [&site, &dist] {
            std::fs::create_dir_all(dir.join(ttf).parent().unwrap()).unwrap();
            std::fs::write(dir.join(ttf), b"not a real font").unwrap();
        }
        // Not a python3 directory: ignored.
        let other = root.join("env/lib/perl5/site-packages");
        std::fs::create_dir_all(other.join(ttf).parent().unwrap()).unwrap();
        std::fs::write(other.join(ttf), b"x").unwrap();
        let found = matplotlib_fonts(&[root.join("env"), root.join("missing")]);
        std::fs::remove_dir_all(&root).unwrap();
        // python3.11 sorts before python3.9 (by path).
        assert_eq!(found, vec![site.join(ttf), dist.join(ttf)]);
    }
}
