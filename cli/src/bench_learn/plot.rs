//! The plots, drawn with plotters: `curves.png`, success vs env steps (or learner seconds) per
//! table row, and `final.png`, final success per table row (the swept value of a sweep grid:
//! the delays, the passing speeds) with a line per method.

use std::path::Path;

use std::ops::Range;

use anyhow::Result;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use rtexpo_config::Variant;

use super::grid::{CurveX, Grid, Spec, rows};
use super::results::RunResult;

/// The colour of the grid's `i`-th method, the same in every figure.
fn method_color(i: usize) -> RGBAColor {
    Palette99::pick(i).to_rgba()
}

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
            let color = method_color(i);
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

/// The x axis of `final.png`: the table rows at 0, 1, ..., n - 1, a tick at each.
struct RowAxis {
    rows: usize,
    inner: RangedCoordf64,
}

impl RowAxis {
    fn new(rows: usize) -> Self {
        RowAxis {
            rows,
            inner: (-0.5..rows as f64 - 0.5).into(),
        }
    }
}

impl Ranged for RowAxis {
    type ValueType = f64;
    type FormatOption = DefaultFormatting;

    fn map(&self, v: &f64, limit: (i32, i32)) -> i32 {
        self.inner.map(v, limit)
    }

    /// A bold tick (and grid line) per row, no light ones.
    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            vec![]
        } else {
            (0..self.rows).map(|k| k as f64).collect()
        }
    }

    fn range(&self) -> Range<f64> {
        self.inner.range()
    }
}

/// The chart of `final.png`: rows on x (labelled by name), success % on y.
type FinalChart<'a> = ChartContext<'a, BitMapBackend<'a>, Cartesian2d<RowAxis, RangedCoordf64>>;

/// Final success (%) of one (row, method) cell over the seeds that finished.
#[derive(Debug, Clone, Copy, PartialEq)]
struct FinalCell {
    mean: f64,
    min: f64,
    max: f64,
    seeds: usize,
}

/// The cell of `variant` in `row`; `None` when no run of it finished.
fn final_cell(results: &[(Spec, RunResult)], row: &str, variant: &Variant) -> Option<FinalCell> {
    let rates: Vec<f64> = results
        .iter()
        .filter(|(s, _)| s.row() == row && s.variant == *variant)
        .map(|(_, r)| 100.0 * r.final_success_rate)
        .collect();
    if rates.is_empty() {
        return None;
    }
    Some(FinalCell {
        mean: rates.iter().sum::<f64>() / rates.len() as f64,
        min: rates.iter().copied().fold(f64::INFINITY, f64::min),
        max: rates.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        seeds: rates.len(),
    })
}

/// The row names without what they all share: the common prefix up to its last `/`, ` ` or `(`
/// and an unmatched `)` left at the end (`kinetix/h17_unicycle (d=1)` -> `d=1`,
/// `object_passing/speed-0.10` -> `speed-0.10`); a single row, or rows that would come out
/// empty, keep their full names.
fn short_names(rows: &[String]) -> Vec<String> {
    if rows.len() < 2 {
        return rows.to_vec();
    }
    let common = rows[1..].iter().fold(rows[0].as_str(), |acc, r| {
        let n: usize = acc
            .char_indices()
            .zip(r.chars())
            .take_while(|((_, a), b)| a == b)
            .map(|((_, a), _)| a.len_utf8())
            .sum();
        &acc[..n]
    });
    let cut = common.rfind(['/', ' ', '(']).map_or(0, |i| i + 1);
    let short: Vec<String> = rows
        .iter()
        .map(|r| {
            let s = &r[cut..];
            match s.strip_suffix(')') {
                Some(t) if !t.contains('(') => t.to_string(),
                _ => s.to_string(),
            }
        })
        .collect();
    if short.iter().any(String::is_empty) {
        rows.to_vec()
    } else {
        short
    }
}

/// The runs of consecutive present points (a missing cell is a gap in the line).
fn segments(points: &[Option<(f64, f64)>]) -> Vec<Vec<(f64, f64)>> {
    points
        .split(Option::is_none)
        .filter(|s| !s.is_empty())
        .map(|s| s.iter().flatten().copied().collect())
        .collect()
}

/// A vertical bar from `min` to `max` at `x` with caps (the min-max over seeds).
fn error_bar(x: f64, min: f64, max: f64, color: RGBAColor) -> [PathElement<(f64, f64)>; 3] {
    let (w, style) = (0.03, color.stroke_width(1));
    [
        PathElement::new(vec![(x, min), (x, max)], style),
        PathElement::new(vec![(x - w, min), (x + w, min)], style),
        PathElement::new(vec![(x - w, max), (x + w, max)], style),
    ]
}

/// Draws one method: its line (broken at missing rows), a marker per row with a result, the
/// min-max over seeds as an error bar where more than one seed finished, and its legend entry.
fn draw_final_method<'a>(
    chart: &mut FinalChart<'a>,
    cells: &[Option<FinalCell>],
    dx: f64,
    color: RGBAColor,
    label: String,
) -> Result<()> {
    let points: Vec<Option<(f64, f64)>> = cells
        .iter()
        .enumerate()
        .map(|(k, c)| c.map(|c| (k as f64 + dx, c.mean)))
        .collect();
    for line in segments(&points) {
        chart.draw_series(LineSeries::new(line, color.stroke_width(2)))?;
    }
    for (k, c) in cells.iter().enumerate() {
        if let Some(c) = c.filter(|c| c.seeds > 1) {
            chart.draw_series(error_bar(k as f64 + dx, c.min, c.max, color))?;
        }
    }
    chart
        .draw_series(
            points
                .iter()
                .flatten()
                .map(|&p| Circle::new(p, 4, color.filled())),
        )?
        .label(label)
        .legend(move |(x, y)| {
            EmptyElement::at((x, y))
                + PathElement::new(vec![(0, 0), (16, 0)], color.stroke_width(2))
                + Circle::new((8, 0), 3, color.filled())
        });
    Ok(())
}

/// `final.png`: final success % (mean over the seeds that finished, min-max bars with more than
/// one seed) against the table rows in grid order, a line per method in the colours of
/// `curves.png`; missing runs are gaps. `name` is the grid's, for the title.
pub(super) fn plot_final(
    name: &str,
    grid: &Grid,
    variants: &[Variant],
    results: &[(Spec, RunResult)],
    path: &Path,
) -> Result<()> {
    crate::report::register_font();
    let rows = rows(grid);
    let labels = short_names(&rows);
    let n = rows.len();
    let root = BitMapBackend::new(path, (480 + 110 * n as u32, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{name}: final success, {}", grid.budget_text()),
            ("sans-serif", 16),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(RowAxis::new(n), -2.0..102.0)?;
    chart
        .configure_mesh()
        .x_label_formatter(&|v| labels.get(v.round() as usize).cloned().unwrap_or_default())
        .y_label_formatter(&|v| format!("{v:.0}"))
        .y_desc("final success %")
        .label_style(("sans-serif", 12))
        .draw()?;
    // Methods side by side around each row, so that their bars do not overlap.
    let step = (0.5 / variants.len().max(1) as f64).min(0.08);
    for (i, v) in variants.iter().enumerate() {
        let cells: Vec<Option<FinalCell>> =
            rows.iter().map(|r| final_cell(results, r, v)).collect();
        if cells.iter().all(Option::is_none) {
            continue;
        }
        let dx = (i as f64 - (variants.len() - 1) as f64 / 2.0) * step;
        draw_final_method(&mut chart, &cells, dx, method_color(i), v.label())?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 11))
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::str::FromStr;

    /// A finished run of `method` on `task` at `delay` with final success `rate`.
    fn run(task: &str, method: &str, seed: u64, delay: usize, rate: f64) -> (Spec, RunResult) {
        super::super::grid::test_run(task, method, seed, Some(delay), rate)
    }

    #[test]
    fn the_final_figure_is_a_png_with_a_gap_for_a_missing_run() {
        let (grid, variants) = super::super::grid::test_grid(
            "tasks = [\"kinetix/h17_unicycle\"]\ndelays = [1, 2, 3]\nmethods = [\"bc\", \"expo-ft-rtc\", \"rt-expo-ft\"]\nseeds = [0, 1]\nenv_steps = 10",
        );
        let t = "kinetix/h17_unicycle";
        let mut results = vec![
            run(t, "bc", 0, 1, 0.9),
            run(t, "bc", 0, 2, 0.7),
            run(t, "bc", 0, 3, 0.4),
            // expo-ft-rtc: nothing finished at d = 2 (a gap), one seed at d = 3.
            run(t, "expo-ft-rtc", 0, 1, 0.8),
            run(t, "expo-ft-rtc", 1, 1, 0.6),
            run(t, "expo-ft-rtc", 0, 3, 0.3),
        ];
        for (d, seed, rate) in [(1, 0, 1.0), (1, 1, 0.9), (2, 0, 0.9), (3, 1, 0.7)] {
            results.push(run(t, "rt-expo-ft", seed, d, rate));
        }
        let ft = Variant::from_str("expo-ft-rtc").unwrap();
        let cell = final_cell(&results, "kinetix/h17_unicycle (d=1)", &ft).unwrap();
        assert_eq!((cell.min, cell.max, cell.seeds), (60.0, 80.0, 2));
        assert!((cell.mean - 70.0).abs() < 1e-9);
        assert_eq!(
            final_cell(&results, "kinetix/h17_unicycle (d=2)", &ft),
            None
        );

        let dir = std::env::temp_dir().join(format!("rtexpo-final-png-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("final.png");
        plot_final("varying-delay", &grid, &variants, &results, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "not a PNG");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn row_names_are_shortened_to_what_differs() {
        let names =
            |rows: &[&str]| short_names(&rows.iter().map(|r| r.to_string()).collect::<Vec<_>>());
        assert_eq!(
            names(&["kinetix/h17_unicycle (d=1)", "kinetix/h17_unicycle (d=2)"]),
            ["d=1", "d=2"]
        );
        assert_eq!(
            names(&[
                "object_passing/speed-0.10",
                "object_passing/speed-0.20",
                "object_passing/speed-0.30"
            ]),
            ["speed-0.10", "speed-0.20", "speed-0.30"]
        );
        assert_eq!(
            names(&["kinetix/a (d=1)", "kinetix/b (d=2)"]),
            ["a (d=1)", "b (d=2)"]
        );
        assert_eq!(
            names(&["ball_balance", "soccer"]),
            ["ball_balance", "soccer"]
        );
        assert_eq!(names(&["ball_balance"]), ["ball_balance"]);
    }
}
