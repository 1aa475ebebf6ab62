//! SVG plots of servo experiments: a [`Figure`] of stacked [`Panel`]s that share one
//! x axis (time), each with several named [`Line`]s, axis labels with units, ticks on
//! 1–2–5 steps and a legend. Plain SVG 1.1 written directly (no dependency); any browser
//! or Inkscape opens it.
//!
//! ```
//! use ocellus_engine::servo::plot::{Figure, Line, Panel};
//! let t: Vec<f64> = (0..100).map(|i| i as f64 * 0.02).collect();
//! let fig = Figure {
//!     title: "step response".into(),
//!     x_label: "time".into(),
//!     x_unit: "s".into(),
//!     panels: vec![Panel {
//!         title: String::new(),
//!         y_label: "x".into(),
//!         y_unit: "mm".into(),
//!         lines: vec![Line::new("tip", t.iter().map(|&s| (s, 1.0 - (-s).exp())).collect())],
//!     }],
//! };
//! let svg = fig.to_svg();
//! assert!(svg.starts_with("<?xml") && svg.contains("tip"));
//! ```
//!
//! Points with a non-finite coordinate are gaps: the line is broken there, so a lost
//! measurement shows as a hole rather than a straight bridge.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Figure width, px.
pub const WIDTH_PX: f64 = 960.0;
/// Height of one panel's plotting area, px.
pub const PANEL_HEIGHT_PX: f64 = 220.0;

const MARGIN_LEFT: f64 = 80.0;
const MARGIN_RIGHT: f64 = 20.0;
const TITLE_H: f64 = 36.0;
const PANEL_GAP: f64 = 44.0;
const X_AXIS_H: f64 = 48.0;

/// Line colours, in order (the Tableau 10 palette: distinct, colour-blind friendly).
const PALETTE: [&str; 10] = [
    "#4e79a7", "#f28e2b", "#e15759", "#76b7b2", "#59a14f", "#edc948", "#b07aa1", "#ff9da7",
    "#9c755f", "#bab0ac",
];

/// One named line: `(x, y)` points in x order.
#[derive(Debug, Clone, PartialEq)]
pub struct Line {
    /// Legend name.
    pub name: String,
    /// The points.
    pub points: Vec<(f64, f64)>,
}

impl Line {
    /// A line named `name`.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Line {
            name: name.into(),
            points,
        }
    }
}

/// One plotting area with its own y axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Shown above the panel (may be empty).
    pub title: String,
    /// Y axis label, e.g. `"x"`.
    pub y_label: String,
    /// Y unit, e.g. `"mm"` (shown as `x [mm]`).
    pub y_unit: String,
    /// The lines.
    pub lines: Vec<Line>,
}

/// Stacked panels sharing the x axis.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Figure title.
    pub title: String,
    /// X axis label, e.g. `"time"`.
    pub x_label: String,
    /// X unit, e.g. `"s"`.
    pub x_unit: String,
    /// The panels, top to bottom.
    pub panels: Vec<Panel>,
}

/// Writing a plot failed.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct PlotError {
    /// The file.
    pub path: PathBuf,
    /// Why.
    pub reason: String,
}

/// A closed axis range with its tick step.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
    step: f64,
}

impl Axis {
    /// A range covering `[min, max]` with ~`ticks` ticks on a 1–2–5 step; an empty or
    /// degenerate range is widened around its value.
    fn nice(min: f64, max: f64, ticks: f64) -> Axis {
        let (mut min, mut max) = if min.is_finite() && max.is_finite() && min <= max {
            (min, max)
        } else {
            (0.0, 1.0)
        };
        if max - min < 1e-12 * (1.0 + min.abs().max(max.abs())) {
            let pad = if min == 0.0 { 1.0 } else { 0.1 * min.abs() };
            min -= pad;
            max += pad;
        }
        let raw = (max - min) / ticks;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .into_iter()
            .map(|m| m * mag)
            .find(|s| *s >= raw)
            .unwrap_or(10.0 * mag);
        Axis {
            lo: (min / step).floor() * step,
            hi: (max / step).ceil() * step,
            step,
        }
    }

    fn ticks(&self) -> impl Iterator<Item = f64> + '_ {
        let n = ((self.hi - self.lo) / self.step).round() as i64;
        (0..=n).map(move |k| self.lo + k as f64 * self.step)
    }

    fn label(&self, v: f64) -> String {
        let decimals = (-self.step.log10().floor()).max(0.0) as usize;
        let v = if v.abs() < self.step * 1e-9 { 0.0 } else { v };
        format!("{v:.decimals$}")
    }
}

fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            c => out.push(c),
        }
    }
    out
}

fn axis_title(label: &str, unit: &str) -> String {
    if unit.is_empty() {
        escape(label)
    } else {
        format!("{} [{}]", escape(label), escape(unit))
    }
}

fn finite(p: &(f64, f64)) -> bool {
    p.0.is_finite() && p.1.is_finite()
}

fn range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    })
}

impl Figure {
    /// The figure as an SVG document.
    pub fn to_svg(&self) -> String {
        let n = self.panels.len().max(1) as f64;
        let height = TITLE_H + n * PANEL_HEIGHT_PX + (n - 1.0) * PANEL_GAP + X_AXIS_H;
        let plot_w = WIDTH_PX - MARGIN_LEFT - MARGIN_RIGHT;
        let (xmin, xmax) = range(
            self.panels
                .iter()
                .flat_map(|p| &p.lines)
                .flat_map(|l| &l.points)
                .filter(|p| finite(p))
                .map(|p| p.0),
        );
        let xa = Axis::nice(xmin, xmax, 10.0);
        let sx = |x: f64| MARGIN_LEFT + (x - xa.lo) / (xa.hi - xa.lo) * plot_w;
        let mut s = String::new();
        // Writing into a String cannot fail; the results are ignored.
        let _ = write!(
            s,
            "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<svg xmlns=\"http://www.w3.org/2000/svg\" \
             width=\"{WIDTH_PX}\" height=\"{height}\" viewBox=\"0 0 {WIDTH_PX} {height}\" \
             font-family=\"sans-serif\" font-size=\"12\">\n\
             <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
             <text x=\"{}\" y=\"22\" text-anchor=\"middle\" font-size=\"16\">{}</text>\n",
            WIDTH_PX / 2.0,
            escape(&self.title)
        );
        for (k, panel) in self.panels.iter().enumerate() {
            let top = TITLE_H + k as f64 * (PANEL_HEIGHT_PX + PANEL_GAP);
            let bottom = top + PANEL_HEIGHT_PX;
            let (ymin, ymax) = range(
                panel
                    .lines
                    .iter()
                    .flat_map(|l| &l.points)
                    .filter(|p| finite(p))
                    .map(|p| p.1),
            );
            let ya = Axis::nice(ymin, ymax, 5.0);
            let sy = |y: f64| bottom - (y - ya.lo) / (ya.hi - ya.lo) * PANEL_HEIGHT_PX;
            if !panel.title.is_empty() {
                let _ = writeln!(
                    s,
                    "<text x=\"{MARGIN_LEFT}\" y=\"{}\" font-size=\"13\">{}</text>",
                    top - 6.0,
                    escape(&panel.title)
                );
            }
            // Grid and ticks.
            for y in ya.ticks() {
                let py = sy(y);
                let _ = writeln!(
                    s,
                    "<line x1=\"{MARGIN_LEFT}\" y1=\"{py:.1}\" x2=\"{:.1}\" y2=\"{py:.1}\" \
                     stroke=\"#e0e0e0\"/><text x=\"{}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                    MARGIN_LEFT + plot_w,
                    MARGIN_LEFT - 6.0,
                    py + 4.0,
                    ya.label(y)
                );
            }
            for x in xa.ticks() {
                let px = sx(x);
                let _ = writeln!(
                    s,
                    "<line x1=\"{px:.1}\" y1=\"{top}\" x2=\"{px:.1}\" y2=\"{bottom}\" stroke=\"#e0e0e0\"/>"
                );
                let _ = writeln!(
                    s,
                    "<text x=\"{px:.1}\" y=\"{}\" text-anchor=\"middle\">{}</text>",
                    bottom + 16.0,
                    xa.label(x)
                );
            }
            let _ = writeln!(
                s,
                "<rect x=\"{MARGIN_LEFT}\" y=\"{top}\" width=\"{plot_w}\" height=\"{PANEL_HEIGHT_PX}\" \
                 fill=\"none\" stroke=\"#404040\"/>"
            );
            let mid = top + PANEL_HEIGHT_PX / 2.0;
            let _ = writeln!(
                s,
                "<text x=\"18\" y=\"{mid}\" text-anchor=\"middle\" transform=\"rotate(-90 18 {mid})\">{}</text>",
                axis_title(&panel.y_label, &panel.y_unit)
            );
            // Lines: one polyline per run of finite points.
            for (i, line) in panel.lines.iter().enumerate() {
                let colour = PALETTE[i % PALETTE.len()];
                let mut run = String::new();
                let flush = |run: &mut String, s: &mut String| {
                    if !run.is_empty() {
                        let _ = writeln!(
                            s,
                            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\" points=\"{}\"/>",
                            run.trim_end()
                        );
                        run.clear();
                    }
                };
                for p in &line.points {
                    if finite(p) {
                        let _ = write!(run, "{:.2},{:.2} ", sx(p.0), sy(p.1));
                    } else {
                        flush(&mut run, &mut s);
                    }
                }
                flush(&mut run, &mut s);
                // Legend entry, top right, one row per line.
                let ly = top + 16.0 + 16.0 * i as f64;
                let lx = MARGIN_LEFT + plot_w - 170.0;
                let _ = writeln!(
                    s,
                    "<line x1=\"{lx}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{colour}\" \
                     stroke-width=\"3\"/><text x=\"{}\" y=\"{}\">{}</text>",
                    lx + 22.0,
                    lx + 28.0,
                    ly + 4.0,
                    escape(&line.name)
                );
            }
        }
        let last_bottom = TITLE_H + n * PANEL_HEIGHT_PX + (n - 1.0) * PANEL_GAP;
        let _ = writeln!(
            s,
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{}</text>\n</svg>",
            MARGIN_LEFT + plot_w / 2.0,
            last_bottom + 38.0,
            axis_title(&self.x_label, &self.x_unit)
        );
        s
    }

    /// Writes the SVG to `path`.
    pub fn save(&self, path: &Path) -> Result<(), PlotError> {
        std::fs::write(path, self.to_svg()).map_err(|e| PlotError {
            path: path.to_owned(),
            reason: e.to_string(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure() -> Figure {
        Figure {
            title: "a <test> & more".into(),
            x_label: "time".into(),
            x_unit: "s".into(),
            panels: vec![
                Panel {
                    title: "position".into(),
                    y_label: "x".into(),
                    y_unit: "mm".into(),
                    lines: vec![
                        Line::new("target", vec![(0.0, 0.0), (1.0, 10.0), (2.0, 5.0)]),
                        Line::new(
                            "tip",
                            vec![(0.0, 1.0), (1.0, f64::NAN), (1.5, 2.0), (2.0, 3.0)],
                        ),
                    ],
                },
                Panel {
                    title: String::new(),
                    y_label: "error".into(),
                    y_unit: "mm".into(),
                    lines: vec![Line::new("|e|", vec![(0.0, 0.5), (2.0, 0.5)])],
                },
            ],
        }
    }

    #[test]
    fn nice_axes_cover_the_data_on_1_2_5_steps() {
        let a = Axis::nice(0.13, 9.7, 5.0);
        assert_eq!((a.lo, a.hi, a.step), (0.0, 10.0, 2.0));
        let a = Axis::nice(-0.0031, 0.0042, 5.0);
        assert!(a.lo <= -0.0031 && a.hi >= 0.0042);
        assert!((a.step - 0.002).abs() < 1e-15, "{a:?}");
        assert_eq!(a.label(0.004), "0.004");
        // Degenerate and empty ranges still give a usable axis.
        let a = Axis::nice(0.5, 0.5, 5.0);
        assert!(a.lo < 0.5 && a.hi > 0.5);
        let a = Axis::nice(f64::INFINITY, f64::NEG_INFINITY, 5.0);
        assert!(a.lo < a.hi);
    }

    #[test]
    fn svg_has_every_line_escaped_labels_and_gaps_break_lines() {
        let svg = figure().to_svg();
        assert!(svg.contains("a &lt;test&gt; &amp; more"));
        assert!(svg.contains("x [mm]") && svg.contains("time [s]") && svg.contains("error [mm]"));
        for name in ["target", "tip", "|e|"] {
            assert!(svg.contains(&format!(">{name}</text>")), "{name}");
        }
        // target: 1 polyline; tip: broken by the NaN into 2; |e|: 1.
        assert_eq!(svg.matches("<polyline").count(), 4);
        assert!(!svg.contains("NaN"));
        assert!(svg.trim_end().ends_with("</svg>"));
    }

    #[test]
    fn save_reports_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let ok = dir.path().join("p.svg");
        figure().save(&ok).unwrap();
        assert!(std::fs::read_to_string(&ok).unwrap().contains("<svg"));
        let bad = dir.path().join("missing/p.svg");
        let e = figure().save(&bad).unwrap_err().to_string();
        assert!(e.contains("missing/p.svg"), "{e}");
    }
}
