//! The benchmark's figure: latency distributions of the system and the baselines, and the
//! publisher's period error over time.

use std::path::Path;

use plotters::prelude::*;

use super::analysis::Stats;

/// Percentile curves: latency at p50, p90, p99, p99.9 and max, evenly spaced (the tail in
/// "nines").
pub fn render(path: &Path, curves: &[(&str, Stats)], period_error: &[(f64, f64)]) -> anyhow::Result<()> {
    plant_sim::plot::register_font()?;
    plant_sim::plot::png(path, (900, 900), |root| {
        let (top, bottom) = root.split_vertically(480);

        let points = |s: &Stats| vec![(0.0, s.p50), (1.0, s.p90), (2.0, s.p99), (3.0, s.p999), (4.0, s.max)];
        let y_max = curves.iter().map(|(_, s)| s.max).fold(1.0, f64::max) * 1.5;
        let y_min = curves.iter().map(|(_, s)| s.p50).fold(f64::INFINITY, f64::min).max(0.1) / 1.5;
        let mut chart = ChartBuilder::on(&top)
            .caption("End-to-end latency: capture to applied (system) vs relay baselines", ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.2..4.3, (y_min..y_max).log_scale())?;
        chart
            .configure_mesh()
            .x_desc("percentile (p50, p90, p99, p99.9, max)")
            .y_desc("latency [us]")
            .x_labels(5)
            .x_label_formatter(&|x: &f64| match (*x * 10.0).round() as i64 {
                0 => "p50".into(),
                10 => "p90".into(),
                20 => "p99".into(),
                30 => "p99.9".into(),
                40 => "max".into(),
                _ => String::new(),
            })
            .draw()?;
        for (i, (name, s)) in curves.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(points(s), color.stroke_width(2)))?
                .label(*name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
            chart.draw_series(points(s).into_iter().map(|p| Circle::new(p, 3, color.filled())))?;
        }
        chart.configure_series_labels().background_style(WHITE.mix(0.9)).border_style(BLACK).draw()?;

        let t_max = period_error.last().map_or(1.0, |p| p.0);
        let e_max = period_error.iter().map(|p| p.1.abs()).fold(10.0, f64::max) * 1.1;
        let mut chart = ChartBuilder::on(&bottom)
            .caption("Mocap bridge period error (interval between frames minus 1/330 s)", ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..t_max, -e_max..e_max)?;
        chart.configure_mesh().x_desc("t [s]").y_desc("period error [us]").draw()?;
        chart.draw_series(period_error.iter().map(|&p| Circle::new(p, 1, BLUE.filled())))?;
        Ok(())
    })
}
