//! The Monte Carlo figures: where each controller's runs started and how they ended, the
//! distribution of the least clearance, and the share parked over time.

use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

use super::{DURATION_S, Outcome, controllers};
use crate::plot::register_font;

const FONT: &str = "sans-serif";
/// Outcome colours: parked, penetrated, stuck, neither (tab10 green, red, orange, grey).
const OUTCOMES: [(&str, RGBColor); 4] = [
    ("parked", RGBColor(44, 160, 44)),
    ("penetrated (parked or not)", RGBColor(214, 39, 40)),
    ("stuck", RGBColor(255, 127, 14)),
    ("not parked", RGBColor(127, 127, 127)),
];
const SERIES: [RGBColor; 4] =
    [RGBColor(44, 160, 44), RGBColor(148, 103, 189), RGBColor(31, 119, 180), RGBColor(255, 127, 14)];

fn class(o: &Outcome) -> usize {
    if o.penetration_m > 0.0 {
        1
    } else if o.stuck {
        2
    } else if o.parked {
        0
    } else {
        3
    }
}

/// `outcomes.png`, `clearance.png` and `time-to-park.png` in `dir`.
pub fn render(outcomes: &[Outcome], dir: &Path) -> Result<Vec<PathBuf>> {
    register_font()?;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let figures: [(&str, fn(&[Outcome], &Path) -> Result<()>); 3] = [
        ("outcomes.png", outcome_map),
        ("clearance.png", clearance_histogram),
        ("time-to-park.png", time_to_park),
    ];
    figures
        .into_iter()
        .map(|(name, draw)| {
            let file = dir.join(name);
            draw(outcomes, &file).map(|()| file)
        })
        .collect()
}

/// Each run as a dot at its start position (goal at the origin), coloured by its outcome.
fn outcome_map(outcomes: &[Outcome], file: &Path) -> Result<()> {
    let names = controllers(outcomes);
    crate::plot::png(file, (560 * names.len() as u32, 600), |root| {
        for (area, name) in root.split_evenly((1, names.len())).iter().zip(&names) {
            let runs: Vec<&Outcome> = outcomes.iter().filter(|o| o.controller == *name).collect();
            let mut chart = ChartBuilder::on(area)
                .caption(format!("{name}: outcome by start position"), (FONT, 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(50)
                .build_cartesian_2d(-4.2..4.2, -4.2..4.2)?;
            chart
                .configure_mesh()
                .x_desc("start x [m]")
                .y_desc("start y [m]")
                .label_style((FONT, 14))
                .draw()?;
            for (k, (label, color)) in OUTCOMES.iter().enumerate() {
                let points: Vec<(f64, f64)> =
                    runs.iter().filter(|o| class(o) == k).map(|o| (o.start_x, o.start_y)).collect();
                let n = points.len();
                chart
                    .draw_series(points.into_iter().map(|p| Circle::new(p, 3, color.filled())))?
                    .label(format!("{label} ({n})"))
                    .legend(move |(x, y)| Circle::new((x + 8, y), 4, color.filled()));
            }
            chart.draw_series([Cross::new((0.0, 0.0), 8, BLACK.stroke_width(2))])?;
            legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    })
}

/// Histogram of each run's least clearance to an obstacle boundary (negative: inside).
fn clearance_histogram(outcomes: &[Outcome], file: &Path) -> Result<()> {
    let (lo, hi, bins) = (-0.25, 0.5, 75);
    let width = (hi - lo) / bins as f64;
    let series: Vec<(&str, Vec<(f64, f64)>)> = controllers(outcomes)
        .into_iter()
        .map(|name| {
            let mut c = vec![0; bins];
            for o in outcomes.iter().filter(|o| o.controller == name) {
                c[((o.min_clearance_m.clamp(lo, hi - 1e-9) - lo) / width) as usize] += 1;
            }
            let step = c
                .iter()
                .enumerate()
                .flat_map(|(k, &n)| {
                    [(lo + k as f64 * width, n as f64), (lo + (k + 1) as f64 * width, n as f64)]
                })
                .collect();
            (name, step)
        })
        .collect();
    let top = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.1)).fold(1.0, f64::max) * 1.1;
    lines(
        file,
        "Least clearance per run (negative: inside an obstacle)",
        (lo..hi, 0.0..top),
        ("least clearance [m], clamped to the axis", "runs"),
        &series,
        SeriesLabelPosition::UpperRight,
    )
}

/// Share of runs within 5 cm of the goal by time `t` (first arrival).
fn time_to_park(outcomes: &[Outcome], file: &Path) -> Result<()> {
    let series: Vec<(&str, Vec<(f64, f64)>)> = controllers(outcomes)
        .into_iter()
        .map(|name| {
            let runs: Vec<&Outcome> = outcomes.iter().filter(|o| o.controller == name).collect();
            let mut times: Vec<f64> = runs.iter().filter_map(|o| o.t_5cm_s).collect();
            times.sort_by(f64::total_cmp);
            let n = runs.len().max(1) as f64;
            let mut points = vec![(0.0, 0.0)];
            for (k, t) in times.iter().enumerate() {
                points.push((*t, 100.0 * k as f64 / n));
                points.push((*t, 100.0 * (k + 1) as f64 / n));
            }
            points.push((DURATION_S, 100.0 * times.len() as f64 / n));
            (name, points)
        })
        .collect();
    lines(
        file,
        "Time to reach 5 cm of the goal (CDF over runs)",
        (0.0..DURATION_S, 0.0..100.0),
        ("t [s]", "runs within 5 cm [%]"),
        &series,
        SeriesLabelPosition::LowerRight,
    )
}

/// One line per controller on a 900 x 520 figure; negative x is shaded (inside an obstacle).
fn lines(
    file: &Path,
    caption: &str,
    (x, y): (Range<f64>, Range<f64>),
    (x_desc, y_desc): (&str, &str),
    series: &[(&str, Vec<(f64, f64)>)],
    legend_at: SeriesLabelPosition,
) -> Result<()> {
    crate::plot::png(file, (900, 520), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(caption, (FONT, 20))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(x.clone(), y.clone())?;
        chart.configure_mesh().x_desc(x_desc).y_desc(y_desc).label_style((FONT, 14)).draw()?;
        if x.start < 0.0 {
            chart.draw_series([Rectangle::new(
                [(x.start, y.start), (0.0, y.end)],
                RGBColor(214, 39, 40).mix(0.08).filled(),
            )])?;
        }
        for (i, (name, points)) in series.iter().enumerate() {
            let color = SERIES[i % SERIES.len()];
            chart
                .draw_series([PathElement::new(points.clone(), color.stroke_width(2))])?
                .label(*name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        }
        legend(&mut chart, legend_at)?;
        Ok(())
    })
}

fn legend<'a, 'b: 'a>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    at: SeriesLabelPosition,
) -> Result<()> {
    chart
        .configure_series_labels()
        .position(at)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 14))
        .draw()?;
    Ok(())
}
