//! The plots: `curves.png`, success vs env steps (or learner seconds) per table row, drawn
//! with plotters.

use std::path::Path;

use anyhow::Result;
use plotters::prelude::*;
use rtexpo_config::Variant;

use super::grid::{CurveX, Grid, Spec, rows};
use super::results::RunResult;

/// One panel per table row: mean success over seeds vs env steps (or learner seconds) per
/// method; methods without a learner are a flat line at their success.
pub(super) fn plot_curves(
    grid: &Grid,
    variants: &[Variant],
    results: &[(Spec, RunResult)],
    path: &Path,
) -> Result<()> {
    crate::report::register_font();
    let rows = rows(grid);
    let cols = rows.len().min(3);
    let nrows = rows.len().div_ceil(cols);
    let root =
        BitMapBackend::new(path, (480 * cols as u32, 320 * nrows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((nrows, cols));
    let x_max = |r: &RunResult| match grid.curve_x {
        CurveX::EnvSteps => r.env_steps as f64,
        CurveX::LearnerSeconds => r.curve.iter().map(|c| c.1).fold(0.0, f64::max),
    };
    for (row, panel) in rows.iter().zip(panels.iter()) {
        let mine: Vec<&(Spec, RunResult)> =
            results.iter().filter(|(s, _)| &s.row() == row).collect();
        let budget = match grid.curve_x {
            CurveX::EnvSteps => mine
                .first()
                .and_then(|(s, _)| grid.budget(&s.task).ok())
                .unwrap_or(0) as f64,
            CurveX::LearnerSeconds => 0.0,
        };
        let xmax = mine
            .iter()
            .map(|(_, r)| x_max(r))
            .fold(budget, f64::max)
            .max(1.0);
        let xlabel = match grid.curve_x {
            CurveX::EnvSteps => "env steps",
            CurveX::LearnerSeconds => "learner compute (s)",
        };
        let mut chart = ChartBuilder::on(panel)
            .caption(row, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(40)
            .build_cartesian_2d(0.0..xmax, 0.0..100.0)?;
        chart
            .configure_mesh()
            .x_desc(xlabel)
            .y_desc("success %")
            .label_style(("sans-serif", 12))
            .draw()?;
        for (i, v) in variants.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let runs: Vec<&RunResult> = mine
                .iter()
                .filter(|(s, _)| s.variant == *v)
                .map(|(_, r)| r)
                .collect();
            if runs.is_empty() {
                continue;
            }
            let points: Vec<(f64, f64)> = if v.method.learns() {
                // Mean over seeds at each evaluation index (the seeds share the schedule).
                let len = runs.iter().map(|r| r.curve.len()).min().unwrap_or(0);
                (0..len)
                    .map(|k| {
                        let n = runs.len() as f64;
                        let x = runs
                            .iter()
                            .map(|r| match grid.curve_x {
                                CurveX::EnvSteps => r.curve[k].0 as f64,
                                CurveX::LearnerSeconds => r.curve[k].1,
                            })
                            .sum::<f64>()
                            / n;
                        (
                            x,
                            100.0 * runs.iter().map(|r| r.curve[k].2).sum::<f64>() / n,
                        )
                    })
                    .collect()
            } else {
                let y = 100.0 * runs.iter().map(|r| r.final_success_rate).sum::<f64>()
                    / runs.len() as f64;
                vec![(0.0, y), (xmax, y)]
            };
            chart
                .draw_series(LineSeries::new(points.clone(), color.stroke_width(2)))?
                .label(v.label())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()?;
    }
    root.present()?;
    Ok(())
}
