//! PNG figures of closed-loop runs (plotters, bitmap backend).
//!
//! * [`tracking_figure`]: outputs and reference on top, inputs below, like the paper's Fig. 2/3.
//! * [`xy_path_figure`]: the car's planar path `y[0]` vs `y[1]` against the reference path.
//! * [`panels_figure`]: generic stacked time-series panels with shaded intervals and vertical
//!   marks (e.g. explore/track phases and refits of a daemon run).
//! * [`tick_figure`]: a node's run tick by tick (`knr demo` without a recording) on
//!   [`panels_figure`].
//!
//! Non-finite samples are never drawn: a series is split into runs of consecutive finite points
//! and the axis ranges are computed from finite values only (padded 5 %, or +-1 around a single
//! value), so a diverged trace does not wreck the axes.
//!
//! With plotters' `ab_glyph` feature there are no system fonts; DejaVu Sans (from the `dejavu`
//! crate) is registered once as `"sans-serif"` before anything is drawn.

use crate::sim::Trace;
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use plotters::style::full_palette::{
    AMBER_800, BLUEGREY_600, BROWN_700, CYAN_700, DEEPORANGE_500, GREEN_700, GREY_600, INDIGO_300,
    LIGHTGREEN_500, ORANGE_500, PINK_500, PURPLE_500, TEAL_700,
};
use std::path::Path;
use std::sync::OnceLock;

/// Errors of figure rendering.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Drawing or writing the file failed (or the data cannot be drawn).
    #[error("{path}: {reason}")]
    Draw {
        /// Output path.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

/// A labelled trace (e.g. `("NR", &trace)`, `("KNR", &trace)`).
pub struct Labeled<'a> {
    /// Legend label.
    pub label: &'a str,
    /// The recorded run.
    pub trace: &'a Trace,
}

/// One panel of [`panels_figure`]: a y label and the series drawn in it.
pub struct Panel<'a> {
    /// Y axis description.
    pub y_label: &'a str,
    /// Series drawn in this panel.
    pub series: Vec<Series<'a>>,
}

/// One time series: `v[i]` at time `t[i]` (extra elements of the longer slice are ignored).
pub struct Series<'a> {
    /// Legend label (empty: no legend entry).
    pub label: String,
    /// Sample times (s).
    pub t: &'a [f64],
    /// Values.
    pub v: Vec<f64>,
    /// Dashed line (references); dashed series get dark colours, the first one black.
    pub dashed: bool,
}

/// A shaded time interval `[t0, t1]`, drawn in every panel; one colour and legend entry per
/// distinct label.
pub struct Shade {
    /// Start time (s).
    pub t0: f64,
    /// End time (s).
    pub t1: f64,
    /// Label, e.g. `"explore"`.
    pub label: String,
}

/// Colours of solid lines, in order of use.
const SOLID: [RGBColor; 10] = [
    BLUE, RED, GREEN_700, PURPLE_500, ORANGE_500, CYAN_700, PINK_500, BROWN_700, TEAL_700,
    AMBER_800,
];
/// Colours of dashed lines (references), in order of use.
const DASHED: [RGBColor; 4] = [BLACK, GREY_600, BLUEGREY_600, BROWN_700];
/// Colours of shaded intervals (drawn translucent), one per distinct label.
const SHADES: [RGBColor; 5] = [
    DEEPORANGE_500,
    LIGHTGREEN_500,
    INDIGO_300,
    AMBER_800,
    CYAN_700,
];
/// Colour of vertical marks.
const MARK: RGBColor = GREY_600;
/// Colours of further sets of vertical marks ([`MarkSet`]), after [`MARK`].
const MARK_SETS: [RGBColor; 4] = [MARK, RED, PURPLE_500, ORANGE_500];
const FONT: &str = "sans-serif";
const WIDTH: u32 = 1200;

/// One line to draw, with its colour already chosen.
struct Line<'a> {
    label: String,
    t: &'a [f64],
    v: Vec<f64>,
    dashed: bool,
    color: RGBColor,
}

struct PanelSpec<'a> {
    y_label: String,
    lines: Vec<Line<'a>>,
}

/// Register DejaVu Sans as `"sans-serif"` (once per process).
fn ensure_font() -> Result<(), String> {
    static FONT_OK: OnceLock<Result<(), String>> = OnceLock::new();
    FONT_OK
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
                .map_err(|_| "cannot load the DejaVu Sans font".to_string())?;
            plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold())
                .map_err(|_| "cannot load the DejaVu Sans Bold font".to_string())
        })
        .clone()
}

fn draw_err(path: &Path, reason: impl std::fmt::Display) -> PlotError {
    PlotError::Draw {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// Min and max of the finite values (`None` if there are none).
fn finite_bounds(values: impl IntoIterator<Item = f64>) -> Option<(f64, f64)> {
    // Clamp so that `hi - lo` and the padding stay finite.
    const BIG: f64 = 1e300;
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .map(|v| v.clamp(-BIG, BIG))
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

/// Axis range from finite bounds: padded by `pad` of the span, `+-1` around a single value,
/// `[-1, 1]` without data.
fn axis_range(bounds: Option<(f64, f64)>, pad: f64) -> (f64, f64) {
    match bounds {
        None => (-1.0, 1.0),
        Some((lo, hi)) => {
            let span = hi - lo;
            // Degenerate: equal, or a span too small to be resolved around the value (the
            // bounds are clamped finite, so `span` is finite).
            if span <= 1e-12 * lo.abs().max(hi.abs()) {
                let c = 0.5 * (lo + hi);
                (c - 1.0, c + 1.0)
            } else {
                (lo - pad * span, hi + pad * span)
            }
        }
    }
}

/// Runs of consecutive points whose coordinates are both finite.
fn finite_runs(points: impl IntoIterator<Item = (f64, f64)>) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut cur = Vec::new();
    for (a, b) in points {
        if a.is_finite() && b.is_finite() {
            cur.push((a, b));
        } else if !cur.is_empty() {
            runs.push(std::mem::take(&mut cur));
        }
    }
    if !cur.is_empty() {
        runs.push(cur);
    }
    runs
}

/// Tick label for an axis spanning `span`: values within `1e-9 * span` of zero are "0", plain
/// notation for moderate magnitudes, scientific otherwise.
fn tick_label(v: f64, span: f64) -> String {
    let a = v.abs();
    if a <= 1e-9 * span.abs() || a == 0.0 {
        "0".to_string()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.2e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" {
            "0".to_string()
        } else {
            s.to_string()
        }
    }
}

fn title_font() -> FontDesc<'static> {
    FontDesc::new(FontFamily::Name(FONT), 30.0, FontStyle::Bold)
}

type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Draw one line (split at non-finite samples) with one legend entry.
fn draw_line<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    points: impl IntoIterator<Item = (f64, f64)>,
    label: &str,
    color: RGBColor,
    dashed: bool,
) -> Result<(), String> {
    let style = color.stroke_width(2);
    let mut runs = finite_runs(points);
    if runs.is_empty() {
        // Keep the legend entry of a series that has no finite sample.
        runs.push(Vec::new());
    }
    for (i, run) in runs.into_iter().enumerate() {
        let anno = if dashed {
            chart
                .draw_series(DashedLineSeries::new(run, 10, 6, style))
                .map_err(|e| e.to_string())?
        } else if run.len() < 2 {
            chart
                .draw_series(LineSeries::new(run, style))
                .map_err(|e| e.to_string())?
        } else {
            // one path per segment: plotters joins a thick polyline with miters, which spike
            // far out of the axes where a noisy signal reverses sharply (exploration inputs)
            chart
                .draw_series(
                    run.windows(2)
                        .map(|w| PathElement::new(vec![w[0], w[1]], style)),
                )
                .map_err(|e| e.to_string())?
        };
        if i == 0 && !label.is_empty() {
            anno.label(label).legend(move |(x, y)| {
                if dashed {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 7, 4, style).into_dyn()
                } else {
                    PathElement::new(vec![(x, y), (x + 24, y)], style).into_dyn()
                }
            });
        }
    }
    Ok(())
}

fn draw_legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.6))
        .label_font((FONT, 18))
        .margin(8)
        .draw()
        .map_err(|e| e.to_string())
}

fn configure_mesh<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    x_desc: &str,
    y_desc: &str,
) -> Result<(), String> {
    let (xr, yr) = (chart.x_range(), chart.y_range());
    let (xs, ys) = (xr.end - xr.start, yr.end - yr.start);
    let fx = move |v: &f64| tick_label(*v, xs);
    let fy = move |v: &f64| tick_label(*v, ys);
    chart
        .configure_mesh()
        .bold_line_style(RGBColor(215, 215, 215))
        .light_line_style(RGBColor(240, 240, 240))
        .axis_style(BLACK.mix(0.8))
        .label_style((FONT, 16))
        .axis_desc_style((FONT, 20))
        .x_label_formatter(&fx)
        .y_label_formatter(&fy)
        .x_desc(x_desc)
        .y_desc(y_desc)
        .draw()
        .map_err(|e| e.to_string())
}

/// The time and value ranges of a panel: `((t0, t1), (y0, y1))`.
type Area = ((f64, f64), (f64, f64));

/// Shades (below the lines, clipped to the time range), one legend entry per distinct label;
/// whether any legend entry was made.
fn draw_shades<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    shades: &[Shade],
    ((t0, t1), (y0, y1)): Area,
    shade_color: &dyn Fn(&str) -> RGBColor,
) -> Result<bool, String> {
    let mut labelled: Vec<&str> = Vec::new();
    for s in shades {
        if !(s.t0.is_finite() && s.t1.is_finite()) {
            continue;
        }
        let (a, b) = (s.t0.min(s.t1).max(t0), s.t0.max(s.t1).min(t1));
        if a >= b {
            continue;
        }
        let color = shade_color(&s.label);
        let fill = color.mix(0.18).filled();
        let anno = chart
            .draw_series(std::iter::once(Rectangle::new([(a, y0), (b, y1)], fill)))
            .map_err(|e| e.to_string())?;
        if !s.label.is_empty() && !labelled.contains(&s.label.as_str()) {
            labelled.push(&s.label);
            anno.label(s.label.as_str()).legend(move |(x, y)| {
                Rectangle::new([(x, y - 7), (x + 24, y + 7)], color.mix(0.35).filled())
            });
        }
    }
    Ok(!labelled.is_empty())
}

/// A set of vertical marks of one kind (e.g. model swaps, change detections), one colour and
/// one legend entry per set.
pub struct MarkSet<'a> {
    /// Legend label (empty: no legend entry).
    pub label: &'a str,
    /// Times (s).
    pub times: &'a [f64],
}

/// More marks than this in a panel are drawn as a rug along its bottom edge.
const RUG_ABOVE: usize = 30;

/// Dashed vertical lines at the marks inside the time range, in `color`, with one legend
/// entry `mark_label` (none if empty); whether it was made. Many marks (the recursive
/// learner swaps its model every 0.25 s) become short ticks along the bottom edge, so they
/// do not hide the curves.
fn draw_marks<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    marks: &[f64],
    ((t0, t1), (y0, y1)): Area,
    mark_label: &str,
    color: RGBColor,
) -> Result<bool, String> {
    let mut mark_labelled = false;
    let inside = marks
        .iter()
        .filter(|m| m.is_finite() && (t0..=t1).contains(*m))
        .count();
    let top = if inside > RUG_ABOVE {
        y0 + 0.06 * (y1 - y0)
    } else {
        y1
    };
    for &m in marks {
        if m.is_finite() && (t0..=t1).contains(&m) {
            let anno = chart
                .draw_series(DashedLineSeries::new(
                    vec![(m, y0), (m, top)],
                    6,
                    4,
                    color.stroke_width(2),
                ))
                .map_err(|e| e.to_string())?;
            if !mark_label.is_empty() && !mark_labelled {
                mark_labelled = true;
                anno.label(mark_label).legend(move |(x, y)| {
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, color.stroke_width(2))
                });
            }
        }
    }
    Ok(mark_labelled)
}

/// Render stacked time panels sharing one time axis.
fn render_panels(
    path: &Path,
    title: &str,
    panels: &[PanelSpec],
    shades: &[Shade],
    mark_sets: &[MarkSet],
) -> Result<(), PlotError> {
    ensure_font().map_err(|e| draw_err(path, e))?;
    if panels.is_empty() {
        return Err(draw_err(path, "no panel to draw"));
    }
    let height = (120 + 390 * panels.len() as u32).min(8000);
    // Common time range: from the finite sample times, else from shades and marks.
    let t_bounds = finite_bounds(
        panels
            .iter()
            .flat_map(|p| p.lines.iter())
            .flat_map(|l| l.t.iter().copied().take(l.v.len())),
    )
    .or_else(|| {
        finite_bounds(
            shades
                .iter()
                .flat_map(|s| [s.t0, s.t1])
                .chain(mark_sets.iter().flat_map(|m| m.times.iter().copied())),
        )
    });
    let (t0, t1) = axis_range(t_bounds, 0.0);

    // One colour per distinct shade label, shared by all panels.
    let mut shade_labels: Vec<&str> = Vec::new();
    for s in shades {
        if !shade_labels.contains(&s.label.as_str()) {
            shade_labels.push(&s.label);
        }
    }
    let shade_color = |label: &str| {
        let i = shade_labels.iter().position(|l| *l == label).unwrap_or(0);
        SHADES[i % SHADES.len()]
    };

    let root = BitMapBackend::new(path, (WIDTH, height)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let body = root
        .titled(title, title_font())
        .map_err(|e| draw_err(path, e))?;
    let areas = body.split_evenly((panels.len(), 1));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let y_bounds = finite_bounds(panel.lines.iter().flat_map(|l| {
            l.t.iter()
                .zip(l.v.iter())
                .filter(|(t, _)| t.is_finite())
                .map(|(_, v)| *v)
        }));
        let (y0, y1) = axis_range(y_bounds, 0.05);
        let mut chart = ChartBuilder::on(area)
            .margin(12)
            .margin_right(24)
            .x_label_area_size(50)
            .y_label_area_size(90)
            .build_cartesian_2d(t0..t1, y0..y1)
            .map_err(|e| draw_err(path, e))?;
        configure_mesh(&mut chart, "t [s]", &panel.y_label).map_err(|e| draw_err(path, e))?;

        let area = ((t0, t1), (y0, y1));
        let labelled =
            draw_shades(&mut chart, shades, area, &shade_color).map_err(|e| draw_err(path, e))?;
        let mut mark_labelled = false;
        for (i, set) in mark_sets.iter().enumerate() {
            let color = MARK_SETS[i % MARK_SETS.len()];
            mark_labelled |= draw_marks(&mut chart, set.times, area, set.label, color)
                .map_err(|e| draw_err(path, e))?;
        }
        for l in &panel.lines {
            let pts = l.t.iter().copied().zip(l.v.iter().copied());
            draw_line(&mut chart, pts, &l.label, l.color, l.dashed)
                .map_err(|e| draw_err(path, e))?;
        }
        let has_legend =
            labelled || mark_labelled || panel.lines.iter().any(|l| !l.label.is_empty());
        if has_legend {
            draw_legend(&mut chart).map_err(|e| draw_err(path, e))?;
        }
    }
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}

/// Generic figure: stacked time-series panels (sharing the time axis, labelled "t [s]"), with
/// shaded time intervals (`shades`, in every panel, one colour and legend entry per distinct
/// label) and vertical dashed grey lines at the times in `marks` (e.g. refits).
///
/// Solid series get distinct colours in order of appearance within a panel, dashed series dark
/// ones (the first black). The image is 1200 px wide and `120 + 390 * panels` px high.
pub fn panels_figure(
    path: &Path,
    title: &str,
    panels: &[Panel],
    shades: &[Shade],
    marks: &[f64],
) -> Result<(), PlotError> {
    let specs = panel_specs(panels);
    let set = MarkSet {
        label: "",
        times: marks,
    };
    render_panels(path, title, &specs, shades, &[set])
}

/// [`panels_figure`] with a legend entry `mark_label` for the vertical marks.
pub fn panels_figure_marked(
    path: &Path,
    title: &str,
    panels: &[Panel],
    shades: &[Shade],
    marks: &[f64],
    mark_label: &str,
) -> Result<(), PlotError> {
    let specs = panel_specs(panels);
    let set = MarkSet {
        label: mark_label,
        times: marks,
    };
    render_panels(path, title, &specs, shades, &[set])
}

/// [`panels_figure`] with several sets of vertical marks, each in its own colour (the first
/// grey, then red, purple, orange) with its own legend entry.
pub fn panels_figure_mark_sets(
    path: &Path,
    title: &str,
    panels: &[Panel],
    shades: &[Shade],
    mark_sets: &[MarkSet],
) -> Result<(), PlotError> {
    let specs = panel_specs(panels);
    render_panels(path, title, &specs, shades, mark_sets)
}

/// Component `c` of a row-major signal with `dim` components per sample, one value per sample
/// time (NaN where the data is short).
fn component(data: &[f64], dim: usize, c: usize, samples: usize) -> Vec<f64> {
    (0..samples)
        .map(|s| data.get(s * dim + c).copied().unwrap_or(f64::NAN))
        .collect()
}

fn name_or(names: &[String], i: usize, default: &str) -> String {
    names
        .get(i)
        .cloned()
        .unwrap_or_else(|| format!("{default}{}", i + 1))
}

/// The y axis description of a panel showing `dim` components.
fn axis_name(names: &[String], dim: usize, default: &str) -> String {
    if dim == 0 {
        return default.to_string();
    }
    (0..dim)
        .map(|i| name_or(names, i, default))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Tracking figure like the paper's Fig. 2/3: a 1200x900 PNG with two stacked panels.
///
/// Top: every output `y_i` of every trace against time, plus the reference `r_i` (of the first
/// trace; black dashed, further components in other dark colours). Bottom: every input `u_j`
/// of every trace. One colour per trace (per trace and component when there are several
/// components, labelled e.g. "KNR x1"). Y labels come from `output_names` / `input_names`
/// (missing names become `y1`, `u1`, ...); the x label is "t [s]".
pub fn tracking_figure(
    path: &Path,
    title: &str,
    traces: &[Labeled],
    output_names: &[String],
    input_names: &[String],
) -> Result<(), PlotError> {
    if traces.is_empty() {
        return Err(draw_err(path, "no trace to draw"));
    }
    let k_max = traces.iter().map(|l| l.trace.dims.1).max().unwrap_or(0);
    let m_max = traces.iter().map(|l| l.trace.dims.2).max().unwrap_or(0);

    let mut top = Vec::new();
    let mut bottom = Vec::new();
    for (j, l) in traces.iter().enumerate() {
        let tr = l.trace;
        let (_, k, m) = tr.dims;
        let ns = tr.t.len();
        for i in 0..k {
            top.push(Line {
                label: if k_max > 1 {
                    format!("{} {}", l.label, name_or(output_names, i, "y"))
                } else {
                    l.label.to_string()
                },
                t: &tr.t,
                v: component(&tr.y, k, i, ns),
                dashed: false,
                color: SOLID[(j * k.max(1) + i) % SOLID.len()],
            });
        }
        for i in 0..m {
            bottom.push(Line {
                label: if m_max > 1 {
                    format!("{} {}", l.label, name_or(input_names, i, "u"))
                } else {
                    l.label.to_string()
                },
                t: &tr.t,
                v: component(&tr.u, m, i, ns),
                dashed: false,
                color: SOLID[(j * m.max(1) + i) % SOLID.len()],
            });
        }
    }
    // The reference of the first trace that recorded one.
    if let Some(l) = traces
        .iter()
        .find(|l| l.trace.dims.1 > 0 && !l.trace.r.is_empty())
    {
        let tr = l.trace;
        let k = tr.dims.1;
        for i in 0..k {
            top.push(Line {
                label: if k > 1 {
                    format!("ref {}", name_or(output_names, i, "y"))
                } else {
                    "reference".to_string()
                },
                t: &tr.t,
                v: component(&tr.r, k, i, tr.t.len()),
                dashed: true,
                color: DASHED[i % DASHED.len()],
            });
        }
    }
    let panels = [
        PanelSpec {
            y_label: axis_name(output_names, k_max, "y"),
            lines: top,
        },
        PanelSpec {
            y_label: axis_name(input_names, m_max, "u"),
            lines: bottom,
        },
    ];
    render_panels(path, title, &panels, &[], &[])
}

/// Label, points, dashed, colour.
type XyLine = (String, Vec<(f64, f64)>, bool, RGBColor);

/// The car's x-y path (paper Fig. 8): `y[0]` vs `y[1]` of each trace plus the reference path
/// `r[0]` vs `r[1]` (of the first trace, black dashed); a 1000x900 PNG with axes "x [m]",
/// "y [m]" and a legend. Traces need at least two outputs. Scaling is not equal.
pub fn xy_path_figure(path: &Path, title: &str, traces: &[Labeled]) -> Result<(), PlotError> {
    ensure_font().map_err(|e| draw_err(path, e))?;
    if traces.is_empty() {
        return Err(draw_err(path, "no trace to draw"));
    }
    if let Some(l) = traces.iter().find(|l| l.trace.dims.1 < 2) {
        return Err(draw_err(
            path,
            format!(
                "trace {:?} has {} output(s), x-y path needs 2",
                l.label, l.trace.dims.1
            ),
        ));
    }
    let xy = |data: &[f64], k: usize, ns: usize| -> Vec<(f64, f64)> {
        component(data, k, 0, ns)
            .into_iter()
            .zip(component(data, k, 1, ns))
            .collect()
    };
    let mut lines: Vec<XyLine> = traces
        .iter()
        .enumerate()
        .map(|(j, l)| {
            let tr = l.trace;
            (
                l.label.to_string(),
                xy(&tr.y, tr.dims.1, tr.t.len()),
                false,
                SOLID[j % SOLID.len()],
            )
        })
        .collect();
    let first = traces[0].trace;
    if !first.r.is_empty() {
        lines.push((
            "reference".to_string(),
            xy(&first.r, first.dims.1, first.t.len()),
            true,
            BLACK,
        ));
    }
    let finite_pts = || {
        lines
            .iter()
            .flat_map(|l| l.1.iter())
            .filter(|(a, b)| a.is_finite() && b.is_finite())
    };
    let (x0, x1) = axis_range(finite_bounds(finite_pts().map(|p| p.0)), 0.05);
    let (y0, y1) = axis_range(finite_bounds(finite_pts().map(|p| p.1)), 0.05);

    let root = BitMapBackend::new(path, (1000, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, title_font())
        .margin(16)
        .margin_right(28)
        .x_label_area_size(55)
        .y_label_area_size(90)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| draw_err(path, e))?;
    configure_mesh(&mut chart, "x [m]", "y [m]").map_err(|e| draw_err(path, e))?;
    for (label, pts, dashed, color) in lines {
        draw_line(&mut chart, pts, &label, color, dashed).map_err(|e| draw_err(path, e))?;
    }
    draw_legend(&mut chart).map_err(|e| draw_err(path, e))?;
    root.present().map_err(|e| draw_err(path, e))?;
    Ok(())
}

/// One tick of a node's run for [`tick_figure`] (e.g. a row of `knr controller --trace`).
pub struct Tick<'a> {
    /// Seconds since the node started.
    pub t: f64,
    /// Label of the shaded interval this tick belongs to (`None`: not shaded).
    pub shade: Option<&'a str>,
    /// Outputs y (NaN where unknown).
    pub y: &'a [f64],
    /// References r, one per output (NaN where none).
    pub r: &'a [f64],
    /// Commands u.
    pub u: &'a [f64],
}

/// A run tick by tick: each output (solid) with its reference (dashed, "r: NAME") in the top
/// panel "output / reference", the inputs in the panel "input", every run of consecutive ticks
/// with the same shade label shaded from its first tick to its last, and dashed grey marks at
/// `marks` (e.g. when tracking began). Missing components of a tick are drawn as gaps.
pub fn tick_figure<'a>(
    path: &Path,
    title: &str,
    outputs: &[String],
    inputs: &[String],
    ticks: &[Tick<'a>],
    marks: &[f64],
) -> Result<(), PlotError> {
    let t: Vec<f64> = ticks.iter().map(|k| k.t).collect();
    let column = |f: fn(&Tick<'a>) -> &'a [f64], i: usize| -> Vec<f64> {
        ticks
            .iter()
            .map(|k| f(k).get(i).copied().unwrap_or(f64::NAN))
            .collect()
    };
    let mut out_series = Vec::new();
    for (i, name) in outputs.iter().enumerate() {
        out_series.push(Series {
            label: name.clone(),
            t: &t,
            v: column(|k| k.y, i),
            dashed: false,
        });
        out_series.push(Series {
            label: format!("r: {name}"),
            t: &t,
            v: column(|k| k.r, i),
            dashed: true,
        });
    }
    let in_series: Vec<Series> = inputs
        .iter()
        .enumerate()
        .map(|(j, name)| Series {
            label: name.clone(),
            t: &t,
            v: column(|k| k.u, j),
            dashed: false,
        })
        .collect();
    let panels = [
        Panel {
            y_label: "output / reference",
            series: out_series,
        },
        Panel {
            y_label: "input",
            series: in_series,
        },
    ];
    panels_figure(path, title, &panels, &tick_shades(ticks), marks)
}

/// The runs of consecutive ticks with the same shade label, from first to last tick.
fn tick_shades(ticks: &[Tick]) -> Vec<Shade> {
    let mut shades = Vec::new();
    // chunk_by yields no empty run
    for run in ticks.chunk_by(|a, b| a.shade == b.shade) {
        let (first, last) = (&run[0], &run[run.len() - 1]);
        if let Some(label) = first.shade {
            shades.push(Shade {
                t0: first.t,
                t1: last.t,
                label: label.into(),
            });
        }
    }
    shades
}

fn panel_specs<'a>(panels: &'a [Panel<'a>]) -> Vec<PanelSpec<'a>> {
    panels
        .iter()
        .map(|p| {
            let (mut solid, mut dashed) = (0, 0);
            let lines = p
                .series
                .iter()
                .map(|s| {
                    let color = if s.dashed {
                        dashed += 1;
                        DASHED[(dashed - 1) % DASHED.len()]
                    } else {
                        solid += 1;
                        SOLID[(solid - 1) % SOLID.len()]
                    };
                    Line {
                        label: s.label.clone(),
                        t: s.t,
                        v: s.v.clone(),
                        dashed: s.dashed,
                        color,
                    }
                })
                .collect();
            PanelSpec {
                y_label: p.y_label.to_string(),
                lines,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];

    /// A synthetic run: `k` outputs following `r`, `m` inputs; `bad` puts NaN/Inf in it.
    fn trace(k: usize, m: usize, phase: f64, bad: bool) -> Trace {
        let n = k;
        let ns = 201;
        let mut tr = Trace {
            dims: (n, k, m),
            ..Trace::default()
        };
        for s in 0..ns {
            let t = s as f64 * 0.05;
            tr.t.push(t);
            for i in 0..k {
                let r = (t + i as f64).sin();
                let y = r + (-(t) + phase).exp() * 0.5 * (i as f64 + 1.0);
                tr.x.push(y);
                tr.y.push(y);
                tr.r.push(r);
            }
            for j in 0..m {
                tr.u.push((0.7 * t + j as f64).cos() * (1.0 + phase));
            }
        }
        if bad {
            // Diverges: huge values would wreck the range if non-finite ones were used.
            for s in 150..ns {
                for i in 0..k {
                    tr.y[s * k + i] = if s % 2 == 0 { f64::NAN } else { f64::INFINITY };
                }
                for j in 0..m {
                    tr.u[s * m + j] = f64::NEG_INFINITY;
                }
            }
            tr.y[10 * k] = f64::NAN;
        }
        tr
    }

    fn check_png(path: &Path) {
        let bytes = std::fs::read(path).expect("figure written");
        assert_eq!(bytes[..8], PNG_SIGNATURE, "{} is not a PNG", path.display());
        assert!(
            bytes.len() > 8 * 1024,
            "{} is only {} bytes",
            path.display(),
            bytes.len()
        );
    }

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn tracking_figure_single_output() {
        let dir = tempfile::tempdir().unwrap();
        let (nr, knr) = (trace(1, 1, 0.0, false), trace(1, 1, 0.5, false));
        let p = dir.path().join("tracking.png");
        tracking_figure(
            &p,
            "NR vs KNR tracking",
            &[
                Labeled {
                    label: "NR",
                    trace: &nr,
                },
                Labeled {
                    label: "KNR",
                    trace: &knr,
                },
            ],
            &names(&["theta [rad]"]),
            &names(&["u [N m]"]),
        )
        .unwrap();
        check_png(&p);
    }

    #[test]
    fn tracking_figure_multi_component_with_non_finite() {
        let dir = tempfile::tempdir().unwrap();
        let (nr, knr) = (trace(2, 2, 0.0, false), trace(2, 2, 0.5, true));
        let p = dir.path().join("tracking_multi.png");
        tracking_figure(
            &p,
            "diverged KNR",
            &[
                Labeled {
                    label: "NR",
                    trace: &nr,
                },
                Labeled {
                    label: "KNR",
                    trace: &knr,
                },
            ],
            &names(&["x1", "x2"]),
            // Missing input names fall back to u1, u2.
            &[],
        )
        .unwrap();
        check_png(&p);
    }

    #[test]
    fn tracking_figure_all_non_finite_trace() {
        let dir = tempfile::tempdir().unwrap();
        let mut bad = trace(1, 1, 0.0, false);
        bad.y.iter_mut().for_each(|v| *v = f64::NAN);
        bad.u.iter_mut().for_each(|v| *v = f64::INFINITY);
        bad.r.iter_mut().for_each(|v| *v = 3.0);
        let p = dir.path().join("all_bad.png");
        tracking_figure(
            &p,
            "all NaN",
            &[Labeled {
                label: "KNR",
                trace: &bad,
            }],
            &names(&["x1"]),
            &names(&["u"]),
        )
        .unwrap();
        assert!(std::fs::read(&p).unwrap().starts_with(&PNG_SIGNATURE));
    }

    /// Ticks of a short run: explore, track, a safe spell, track again; `y` is missing before
    /// the first state.
    fn ticks<'a>(y: &'a [f64], r: &'a [f64], u: &'a [f64]) -> Vec<Tick<'a>> {
        let shade = |i: usize| match i {
            0..=9 => Some("explore"),
            14..=16 => Some("safe"),
            _ => None,
        };
        (0..30)
            .map(|i| Tick {
                t: i as f64 * 0.1,
                shade: shade(i),
                y: if i == 0 { &[] } else { y },
                r: if shade(i).is_none() { r } else { &[f64::NAN] },
                u,
            })
            .collect()
    }

    #[test]
    fn tick_figure_and_its_shades() {
        let dir = tempfile::tempdir().unwrap();
        let ticks = ticks(&[0.5], &[1.0], &[0.1, -0.2]);
        let shades = tick_shades(&ticks);
        let got: Vec<(f64, f64, &str)> = shades
            .iter()
            .map(|s| (s.t0, s.t1, s.label.as_str()))
            .collect();
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].2, "explore");
        assert!((got[0].0 - 0.0).abs() < 1e-12 && (got[0].1 - 0.9).abs() < 1e-12);
        assert_eq!(got[1].2, "safe");
        assert!((got[1].0 - 1.4).abs() < 1e-12 && (got[1].1 - 1.6).abs() < 1e-12);
        let p = dir.path().join("ticks.png");
        tick_figure(
            &p,
            "daemon run",
            &names(&["x1"]),
            &names(&["u1", "u2"]),
            &ticks,
            &[1.0],
        )
        .unwrap();
        check_png(&p);
    }

    #[test]
    fn xy_figure() {
        let dir = tempfile::tempdir().unwrap();
        let (nr, knr) = (trace(3, 2, 0.0, false), trace(3, 2, 0.5, true));
        let p = dir.path().join("xy.png");
        xy_path_figure(
            &p,
            "car path",
            &[
                Labeled {
                    label: "NR",
                    trace: &nr,
                },
                Labeled {
                    label: "KNR",
                    trace: &knr,
                },
            ],
        )
        .unwrap();
        check_png(&p);

        let one = trace(1, 1, 0.0, false);
        let err = xy_path_figure(
            &dir.path().join("xy1.png"),
            "bad",
            &[Labeled {
                label: "one",
                trace: &one,
            }],
        )
        .unwrap_err();
        assert!(err.to_string().contains("xy1.png"), "{err}");
    }

    #[test]
    fn panels_with_shades_and_marks() {
        let dir = tempfile::tempdir().unwrap();
        let t: Vec<f64> = (0..500).map(|i| i as f64 * 0.1).collect();
        let y: Vec<f64> = t.iter().map(|t| (0.3 * t).sin()).collect();
        let r: Vec<f64> = t.iter().map(|t| (0.3 * t).sin().signum() * 0.8).collect();
        let mut u: Vec<f64> = t.iter().map(|t| (0.2 * t).cos() * 2.0).collect();
        u[100] = f64::NAN;
        let panels = [
            Panel {
                y_label: "y",
                series: vec![
                    Series {
                        label: "y".into(),
                        t: &t,
                        v: y,
                        dashed: false,
                    },
                    Series {
                        label: "r".into(),
                        t: &t,
                        v: r,
                        dashed: true,
                    },
                ],
            },
            Panel {
                y_label: "u",
                series: vec![Series {
                    label: "u".into(),
                    t: &t,
                    v: u,
                    dashed: false,
                }],
            },
            Panel {
                y_label: "empty",
                series: vec![],
            },
        ];
        let shades = [
            Shade {
                t0: 0.0,
                t1: 10.0,
                label: "explore".into(),
            },
            Shade {
                t0: 10.0,
                t1: 30.0,
                label: "track".into(),
            },
            Shade {
                t0: 30.0,
                t1: 35.0,
                label: "explore".into(),
            },
            Shade {
                t0: 35.0,
                t1: 1e9,
                label: "track".into(),
            },
        ];
        let p = dir.path().join("panels.png");
        panels_figure(
            &p,
            "daemon run",
            &panels,
            &shades,
            &[10.0, 35.0, -5.0, f64::NAN],
        )
        .unwrap();
        check_png(&p);

        assert!(panels_figure(&dir.path().join("none.png"), "none", &[], &[], &[]).is_err());
    }

    #[test]
    fn ranges() {
        assert_eq!(axis_range(None, 0.05), (-1.0, 1.0));
        assert_eq!(axis_range(Some((2.0, 2.0)), 0.05), (1.0, 3.0));
        let (lo, hi) = axis_range(finite_bounds([0.0, f64::NAN, 10.0, f64::INFINITY]), 0.05);
        assert!((lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12);
        let (lo, hi) = axis_range(finite_bounds([-f64::MAX, f64::MAX]), 0.05);
        assert!(lo.is_finite() && hi.is_finite() && lo < hi);
        assert_eq!(
            finite_runs([(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (3.0, 3.0)]),
            vec![vec![(0.0, 1.0)], vec![(2.0, 2.0), (3.0, 3.0)]]
        );
        assert_eq!(tick_label(0.25, 1.0), "0.25");
        assert_eq!(tick_label(2.0, 1.0), "2");
        assert_eq!(tick_label(-2.22e-16, 2.0), "0");
        assert_eq!(tick_label(1e7, 1e8), "1.00e7");
    }
}
