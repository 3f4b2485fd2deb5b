//! The paper's figures as PNGs: the path in the plane, the polar coordinates against time, and per
//! run the controller's diagnostics.
//!
//! Every figure takes the scenario (obstacles, start, goal, description) and labelled runs, writes
//! into a directory and returns the files it wrote, so that offline simulations, CSV files and
//! recorded real-time runs all get the same figures.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, bail};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{AsRangedCoord, Ranged, ValueFormatter};
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use scenario::Scenario;

use controller::{ActiveRegion, ControllerKind};

use crate::offline::Record;

/// A run to plot and the label that names it in legends and file names.
pub type Run = (String, Vec<Record>);

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// The family plotters asks for when no other is named (axis labels, legends).
const FONT: &str = "sans-serif";

/// The `Record::region` names, bottom to top on the region panel.
const REGIONS: [&str; ActiveRegion::ALL.len()] = {
    let mut names = [""; ActiveRegion::ALL.len()];
    let mut i = 0;
    while i < names.len() {
        names[i] = ActiveRegion::ALL[i].name();
        i += 1;
    }
    names
};

// matplotlib's "tab10" colours: distinct from each other and on white.
const TAB_BLUE: RGBColor = RGBColor(31, 119, 180);
const TAB_ORANGE: RGBColor = RGBColor(255, 127, 14);
const TAB_GREEN: RGBColor = RGBColor(44, 160, 44);
const TAB_RED: RGBColor = RGBColor(214, 39, 40);
const TAB_PURPLE: RGBColor = RGBColor(148, 103, 189);
/// Colours for runs that are not named after a controller (tab10's brown, pink, grey, olive).
const PALETTE: [RGBColor; 4] =
    [RGBColor(140, 86, 75), RGBColor(227, 119, 194), RGBColor(127, 127, 127), RGBColor(188, 189, 34)];

const TITLE_PX: u32 = 24;
const SUBTITLE_PX: u32 = 17;
const LABEL_PX: u32 = 17;
const TICK_PX: u32 = 15;
const MARGIN_PX: u32 = 12;
const X_LABEL_AREA_PX: u32 = 48;
const Y_LABEL_AREA_PX: u32 = 88;

pub mod recorded;

/// All figures: `path.png`, `polar.png` and one `diagnostics-<label>.png` per run.
pub fn render_all(scenario: &Scenario, runs: &[Run], out_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut files = path_figure(scenario, runs, out_dir)?;
    files.extend(polar_figure(scenario, runs, out_dir)?);
    files.extend(diagnostics_figures(scenario, runs, out_dir)?);
    Ok(files)
}

/// `path.png`: each run's path in the plane over the obstacles to scale, the start with its
/// heading and the goal.
pub fn path_figure(scenario: &Scenario, runs: &[Run], out_dir: &Path) -> Result<Vec<PathBuf>> {
    let file = out_dir.join("path.png");
    figure(&file, (800, 820), "Path in the plane", scenario, |body| {
        let (width, height) = body.dim_in_pixel();
        let plot_px = (
            width.saturating_sub(2 * MARGIN_PX + Y_LABEL_AREA_PX).max(1),
            height.saturating_sub(2 * MARGIN_PX + X_LABEL_AREA_PX).max(1),
        );
        let start = (scenario.initial.x_m, scenario.initial.y_m);
        let goal = (scenario.goal.x_m, scenario.goal.y_m);
        let discs = scenario.obstacles.iter().flat_map(|o| {
            [(o.x_m - o.radius_m, o.y_m - o.radius_m), (o.x_m + o.radius_m, o.y_m + o.radius_m)]
        });
        let points = runs.iter().flat_map(|(_, records)| records.iter().map(|r| (r.x, r.y)));
        let (x, y) = equal_aspect(points.chain(discs).chain([start, goal]), plot_px);
        // The heading arrow scales with the view so that it reads the same on every scenario.
        let arrow = 0.08 * (x.end - x.start).max(y.end - y.start);

        let mut chart = ChartBuilder::on(body)
            .margin(MARGIN_PX)
            .x_label_area_size(X_LABEL_AREA_PX)
            .y_label_area_size(Y_LABEL_AREA_PX)
            .build_cartesian_2d(x, y)?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .x_label_formatter(&format_linear)
            .y_label_formatter(&format_linear)
            .label_style((FONT, TICK_PX))
            .axis_desc_style((FONT, LABEL_PX))
            .light_line_style(WHITE.mix(0.0))
            .draw()?;

        for (i, o) in scenario.obstacles.iter().enumerate() {
            let boundary: Vec<(f64, f64)> = (0..=120)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / 120.0;
                    (o.x_m + o.radius_m * a.cos(), o.y_m + o.radius_m * a.sin())
                })
                .collect();
            let fill = chart.draw_series([Polygon::new(boundary.clone(), TAB_RED.mix(0.2).filled())])?;
            if i == 0 {
                fill.label("obstacle").legend(|(x, y)| {
                    Rectangle::new([(x, y - 6), (x + 20, y + 6)], TAB_RED.mix(0.35).filled())
                });
            }
            chart.draw_series([PathElement::new(boundary, TAB_RED.stroke_width(2))])?;
        }
        for (i, (label, records)) in runs.iter().enumerate() {
            let color = run_color(label, i);
            let points = records.iter().map(|r| (r.x, r.y)).collect();
            draw_line(&mut chart, &Line { label: label.clone(), color, points }, 2, |_| true)?;
        }

        let heading = |theta: f64| (theta.cos(), theta.sin());
        let (dx, dy) = heading(scenario.initial.theta_rad);
        let tip = (start.0 + arrow * dx, start.1 + arrow * dy);
        let (head, half) = (0.35 * arrow, 0.15 * arrow);
        let base = (tip.0 - head * dx, tip.1 - head * dy);
        chart.draw_series([PathElement::new(vec![start, base], BLACK.stroke_width(2))])?;
        chart.draw_series([Polygon::new(
            vec![tip, (base.0 - half * dy, base.1 + half * dx), (base.0 + half * dy, base.1 - half * dx)],
            BLACK.filled(),
        )])?;
        // The path leaves the start along the heading and arrives at the goal along its heading, so
        // the labels go behind the start and ahead of the goal, away from the lines.
        let goal_heading = heading(scenario.goal.theta_rad);
        let marks = [("start", start, (-dx, -dy)), ("goal", goal, goal_heading)];
        for (name, at, (ax, ay)) in marks {
            let offset = ((12.0 * ax) as i32, (-12.0 * ay) as i32);
            let style = TextStyle::from((FONT, LABEL_PX).into_font()).pos(facing(ax, ay));
            chart.draw_series([EmptyElement::at(at)
                + Circle::new((0, 0), 6, BLACK.filled())
                + Circle::new((0, 0), 3, WHITE.filled())
                + Text::new(name, offset, style)])?;
        }

        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, LABEL_PX))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
        Ok(())
    })?;
    Ok(vec![file])
}

/// `polar.png`: rho, alpha and psi against time, one line per run.
pub fn polar_figure(scenario: &Scenario, runs: &[Run], out_dir: &Path) -> Result<Vec<PathBuf>> {
    let file = out_dir.join("polar.png");
    let t = time_range(runs.iter().map(|(_, records)| records.as_slice()))?;
    // One line per run; the first panel carries the legend for all three.
    let panel = |y_desc, value: fn(&Record) -> f64, legend| Panel {
        y_desc,
        lines: runs
            .iter()
            .enumerate()
            .map(|(k, (label, records))| Line::of(label, run_color(label, k), records, value))
            .collect(),
        scale: Scale::Linear,
        reference: None,
        legend,
    };
    let panels = [
        panel("rho [m]", |r| r.rho, true),
        panel("alpha [rad]", |r| r.alpha, false),
        panel("psi [rad]", |r| r.psi, false),
    ];
    figure(&file, (800, 900), "Polar coordinates", scenario, |body| stack(body, t, &panels))?;
    Ok(vec![file])
}

/// `diagnostics-<label>.png` per run: the barrier values, the CLF, the torques and the active
/// region against time.
pub fn diagnostics_figures(scenario: &Scenario, runs: &[Run], out_dir: &Path) -> Result<Vec<PathBuf>> {
    runs.iter().map(|(label, records)| diagnostics_figure(scenario, label, records, out_dir)).collect()
}

fn diagnostics_figure(
    scenario: &Scenario,
    label: &str,
    records: &[Record],
    out_dir: &Path,
) -> Result<PathBuf> {
    let file = out_dir.join(format!("diagnostics-{}.png", file_safe(label)));
    let t = time_range([records])?;
    let panels = [
        Panel {
            y_desc: "h0, h",
            lines: vec![
                Line::of("h0", TAB_BLUE, records, |r| r.h0),
                Line::of("h", TAB_ORANGE, records, |r| r.h),
            ],
            scale: Scale::Linear,
            reference: Some(0.0),
            legend: true,
        },
        Panel {
            y_desc: "V",
            lines: vec![Line::of("V", TAB_GREEN, records, |r| r.v_lyap)],
            scale: Scale::Log,
            reference: None,
            legend: false,
        },
        Panel {
            y_desc: "torque [N m]",
            lines: vec![
                Line::of("tau_l", TAB_BLUE, records, |r| r.tau_l),
                Line::of("tau_r", TAB_RED, records, |r| r.tau_r),
            ],
            scale: Scale::Linear,
            reference: Some(0.0),
            legend: true,
        },
        Panel {
            y_desc: "active region",
            lines: vec![Line { label: "region".into(), color: BLACK, points: region_steps(records) }],
            scale: Scale::Levels(&REGIONS),
            reference: None,
            legend: false,
        },
    ];
    figure(&file, (800, 1050), &format!("Diagnostics: {label}"), scenario, |body| stack(body, t, &panels))?;
    Ok(file)
}

/// One line of a panel. A non-finite point is a gap.
struct Line {
    label: String,
    color: RGBColor,
    points: Vec<(f64, f64)>,
}

impl Line {
    /// `value` of every record against its time.
    fn of(label: &str, color: RGBColor, records: &[Record], value: impl Fn(&Record) -> f64) -> Self {
        Self { label: label.to_string(), color, points: records.iter().map(|r| (r.t, value(r))).collect() }
    }
}

/// One panel of a stack that shares the time axis.
struct Panel<'a> {
    y_desc: &'a str,
    lines: Vec<Line>,
    scale: Scale<'a>,
    /// A horizontal line drawn across the panel, e.g. `h = 0`.
    reference: Option<f64>,
    legend: bool,
}

/// A panel's y axis.
enum Scale<'a> {
    /// Spans the lines and the reference line.
    Linear,
    /// Spans the lines' positive values; the others are gaps, a log axis has no place for them.
    Log,
    /// Named levels 0, 1, ... (the active regions, the daemon's modes), labelled with their names.
    Levels(&'a [&'a str]),
}

impl Scale<'_> {
    /// Whether the axis has a place for the finite value `v`.
    fn shows(&self, v: f64) -> bool {
        !matches!(self, Self::Log) || v > 0.0
    }
}

/// Draws `panels` one above the other on `body`, sharing the time axis `t`.
fn stack(body: &Area, t: Range<f64>, panels: &[Panel]) -> Result<()> {
    let areas = body.split_evenly((panels.len(), 1));
    // One label width for the stack, so the time axes line up: wide enough for level names.
    let widest = panels.iter().filter_map(|p| match p.scale {
        Scale::Levels(names) => names.iter().map(|n| n.len()).max(),
        _ => None,
    });
    let label_px = widest.map(|chars| chars as u32 * TICK_PX * 3 / 5 + 40).fold(Y_LABEL_AREA_PX, u32::max);
    for (i, (area, panel)) in areas.iter().zip(panels).enumerate() {
        time_panel(area, t.clone(), panel, Axes { bottom: i + 1 == panels.len(), label_px })?;
    }
    Ok(())
}

/// How a panel of a stack draws its axes: only the bottom one labels time; all share the width
/// of the y labels.
#[derive(Clone, Copy)]
struct Axes {
    bottom: bool,
    label_px: u32,
}

/// Draws `panel` on `area`. Only the bottom panel of a stack labels the time axis; the others keep
/// its ticks so that their grids line up.
fn time_panel(area: &Area, t: Range<f64>, panel: &Panel, axes: Axes) -> Result<()> {
    let values = || panel.lines.iter().flat_map(|l| l.points.iter().map(|p| p.1));
    match panel.scale {
        Scale::Linear => {
            let y = padded(values().chain(panel.reference));
            draw_panel(area, t, y, (10, &format_linear), panel, axes)
        }
        Scale::Log => {
            let (lo, hi) = extent(values().filter(|v| panel.scale.shows(*v)));
            let y = if lo.is_finite() { lo / 2.0..hi * 2.0 } else { 1e-3..1.0 };
            draw_panel(area, t, y.log_scale(), (10, &format_log), panel, axes)
        }
        Scale::Levels(names) => {
            let y = -0.5..names.len() as f64 - 0.5;
            draw_panel(area, t, y, (names.len(), &|v| level_name(names, v)), panel, axes)
        }
    }
}

/// [`time_panel`] on the y axis `y`, with at most `y_ticks.0` ticks labelled by `y_ticks.1`.
fn draw_panel<Y>(
    area: &Area,
    t: Range<f64>,
    y: Y,
    y_ticks: (usize, &dyn Fn(&f64) -> String),
    panel: &Panel,
    axes: Axes,
) -> Result<()>
where
    Y: AsRangedCoord<Value = f64>,
    Y::CoordDescType: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let bottom = axes.bottom;
    let mut chart = ChartBuilder::on(area)
        .margin(MARGIN_PX)
        .x_label_area_size(if bottom { X_LABEL_AREA_PX } else { 8 })
        .y_label_area_size(axes.label_px)
        .build_cartesian_2d(t.clone(), y)?;
    let blank = |_: &f64| String::new();
    let mut mesh = chart.configure_mesh();
    mesh.y_desc(panel.y_desc)
        .y_labels(y_ticks.0)
        .y_label_formatter(y_ticks.1)
        .x_label_formatter(if bottom { &format_linear } else { &blank })
        .label_style((FONT, TICK_PX))
        .axis_desc_style((FONT, LABEL_PX))
        .light_line_style(WHITE.mix(0.0));
    if bottom {
        mesh.x_desc("t [s]");
    }
    mesh.draw()?;

    if let Some(v) = panel.reference {
        chart.draw_series([PathElement::new(vec![(t.start, v), (t.end, v)], BLACK.mix(0.6))])?;
    }
    for line in &panel.lines {
        draw_line(&mut chart, line, 1, |v| panel.scale.shows(v))?;
    }
    if panel.legend {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, TICK_PX))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()?;
    }
    Ok(())
}

/// Draws `line` as one polyline per run of finite points whose y the axis `shows`, so that a gap
/// breaks it instead of joining its ends; it has one legend entry however many pieces it has.
fn draw_line<'a, 'b, CT>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, CT>,
    line: &Line,
    width: u32,
    shows: impl Fn(f64) -> bool,
) -> Result<()>
where
    CT: CoordTranslate<From = (f64, f64)>,
{
    let style = line.color.stroke_width(width);
    let pieces = line.points.split(|(x, y)| !(x.is_finite() && y.is_finite() && shows(*y)));
    chart.draw_series(pieces.filter(|p| !p.is_empty()).map(|p| PathElement::new(p.to_vec(), style)))?;
    // A line with nothing to show (a value a recording does not hold) gets no legend entry.
    if !line.points.iter().any(|(x, y)| x.is_finite() && y.is_finite() && shows(*y)) {
        return Ok(());
    }
    let legend = line.color.stroke_width(2);
    chart
        .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())?
        .label(line.label.as_str())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], legend));
    Ok(())
}

/// The region index of each record as a step. Unknown regions are gaps.
fn region_steps(records: &[Record]) -> Vec<(f64, f64)> {
    let level = |r: &Record| REGIONS.iter().position(|n| *n == r.region).map_or(f64::NAN, |k| k as f64);
    steps(records.iter().map(|r| (r.t, level(r))))
}

/// Levels against time as a step: a switch is a vertical jump at the time it happens.
fn steps(levels: impl Iterator<Item = (f64, f64)>) -> Vec<(f64, f64)> {
    let mut points = Vec::new();
    let mut previous = f64::NAN;
    for (t, current) in levels {
        if previous.is_finite() && current != previous {
            points.push((t, previous));
        }
        points.push((t, current));
        previous = current;
    }
    points
}

/// Writes `file`: a white canvas titled with `heading` and the scenario's description, with the
/// area below the title drawn by `draw`.
/// A `size` figure drawn by `draw` on a white canvas and written to `file` as PNG. Drawn in
/// memory and encoded by the `png` crate: plotters' own encoder would bring the whole `image`
/// crate (every format it decodes) into each build.
pub fn png(file: &Path, size: (u32, u32), draw: impl FnOnce(&Area) -> Result<()>) -> Result<()> {
    let mut pixels = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, size).into_drawing_area();
        root.fill(&WHITE)?;
        draw(&root)?;
        root.present()?;
    }
    let write = || -> Result<()> {
        let out = std::io::BufWriter::new(std::fs::File::create(file)?);
        let mut encoder = ::png::Encoder::new(out, size.0, size.1);
        encoder.set_color(::png::ColorType::Rgb);
        encoder.set_depth(::png::BitDepth::Eight);
        encoder.write_header()?.write_image_data(&pixels)?;
        Ok(())
    };
    write().with_context(|| format!("writing {}", file.display()))
}

fn figure(
    file: &Path,
    size: (u32, u32),
    heading: &str,
    scenario: &Scenario,
    draw: impl FnOnce(&Area) -> Result<()>,
) -> Result<()> {
    register_font()?;
    if let Some(dir) = file.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    png(file, size, |root| {
        let centre = size.0 as i32 / 2;
        let top = TextStyle::from((FONT, TITLE_PX).into_font()).pos(Pos::new(HPos::Center, VPos::Top));
        root.draw_text(heading, &top, (centre, 10))?;
        let mut title_px = 10 + TITLE_PX + 8;
        if !scenario.description.is_empty() {
            let sub = TextStyle::from((FONT, SUBTITLE_PX).into_font())
                .color(&RGBColor(70, 70, 70))
                .pos(Pos::new(HPos::Center, VPos::Top));
            root.draw_text(&scenario.description, &sub, (centre, title_px as i32))?;
            title_px += SUBTITLE_PX + 8;
        }
        draw(&root.split_vertically(title_px).1)
    })
}

/// plotters' ab_glyph backend does not look up system fonts: it renders only fonts registered by
/// name. DejaVu Sans is compiled in (the `dejavu` crate), so the plots need no font on the
/// machine. Register it before drawing text with the "sans-serif" family.
pub fn register_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let registered = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if registered { Ok(()) } else { bail!("the embedded DejaVu Sans is not a usable TrueType font") }
}

/// Ranges that contain `points` with a margin, one of them widened so that a metre spans as many
/// pixels along x as along y on a plot of `pixels`: discs stay round.
fn equal_aspect(points: impl Iterator<Item = (f64, f64)>, pixels: (u32, u32)) -> (Range<f64>, Range<f64>) {
    let finite = points.filter(|(x, y)| x.is_finite() && y.is_finite());
    let (x0, x1, y0, y1) = finite.fold(
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY),
        |(x0, x1, y0, y1), (x, y)| (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
    );
    let span = (x1 - x0).max(y1 - y0).max(1e-3);
    let margin = 0.1 * span;
    let (w, h) = (x1 - x0 + 2.0 * margin, y1 - y0 + 2.0 * margin);
    let metres_per_px = (w / pixels.0 as f64).max(h / pixels.1 as f64);
    let around = |centre: f64, px: u32| {
        let half = 0.5 * metres_per_px * px as f64;
        centre - half..centre + half
    };
    (around(0.5 * (x0 + x1), pixels.0), around(0.5 * (y0 + y1), pixels.1))
}

/// From 0 to the last record of any run.
fn time_range<'a>(runs: impl IntoIterator<Item = &'a [Record]>) -> Result<Range<f64>> {
    let end = runs.into_iter().filter_map(|r| r.last()).map(|r| r.t).fold(f64::NAN, f64::max);
    if end.is_nan() {
        bail!("no records to plot");
    }
    Ok(0.0..if end > 0.0 { end } else { 1.0 })
}

/// The least and greatest finite value; infinities for none.
fn extent(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// The finite `values`' extent plus 5 % each side; a constant or empty set gets a unit range.
fn padded(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = extent(values);
    if lo >= hi {
        let centre = if lo.is_finite() { lo } else { 0.0 };
        return centre - 1.0..centre + 1.0;
    }
    let pad = 0.05 * (hi - lo);
    lo - pad..hi + pad
}

/// Rounded to a millionth so that rounding noise in the tick values (`-3e-17`, `-0.0`) reads 0.
fn format_linear(v: &f64) -> String {
    format!("{}", (v * 1e6).round() / 1e6 + 0.0)
}

/// Decades of a log axis: `1e-3`.
fn format_log(v: &f64) -> String {
    format!("{v:.0e}")
}

/// The name of a level of [`Scale::Levels`]; ticks between levels stay blank.
fn level_name(names: &[&str], v: &f64) -> String {
    let k = v.round();
    let name = names.get(k as usize).filter(|_| k >= 0.0 && (v - k).abs() < 1e-9);
    name.map_or_else(String::new, |n| n.to_string())
}

/// The anchor of a label placed in the direction `(ax, ay)` (y up) from its mark: the side of the
/// text that faces the mark, so that the text never covers it.
fn facing(ax: f64, ay: f64) -> Pos {
    let h = match ax {
        a if a > 0.4 => HPos::Left,
        a if a < -0.4 => HPos::Right,
        _ => HPos::Center,
    };
    let v = match ay {
        a if a > 0.4 => VPos::Bottom,
        a if a < -0.4 => VPos::Top,
        _ => VPos::Center,
    };
    Pos::new(h, v)
}

/// A run's colour: fixed per controller so that every figure agrees.
fn run_color(label: &str, index: usize) -> RGBColor {
    match label.parse() {
        Ok(ControllerKind::Nominal) => TAB_BLUE,
        Ok(ControllerKind::ClfQp) => TAB_ORANGE,
        Ok(ControllerKind::ClfCbfQp) => TAB_GREEN,
        Ok(ControllerKind::Safe) => TAB_PURPLE,
        Err(_) => PALETTE[index % PALETTE.len()],
    }
}

/// `label` with everything but letters, digits, `-`, `_` and `.` replaced, for a file name.
fn file_safe(label: &str) -> String {
    label.chars().map(|c| if c.is_ascii_alphanumeric() || "-_.".contains(c) { c } else { '_' }).collect()
}
