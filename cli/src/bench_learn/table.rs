//! The table: `table.md`, success % averaged over seeds in the paper's layout.

use std::collections::BTreeMap;

use rtexpo_config::Variant;

use super::grid::{Grid, Spec, rows};
use super::results::RunResult;

/// Mean final success (%) and the number of seeds of every (row, method) cell.
fn cells(results: &[(Spec, RunResult)]) -> BTreeMap<(String, String), (f64, usize)> {
    let mut acc: BTreeMap<(String, String), Vec<f64>> = BTreeMap::new();
    for (s, r) in results {
        acc.entry((s.row(), s.variant.label()))
            .or_default()
            .push(100.0 * r.final_success_rate);
    }
    acc.into_iter()
        .map(|(k, v)| (k, (v.iter().sum::<f64>() / v.len() as f64, v.len())))
        .collect()
}

/// The paper's layout: a row per task, a column per method, the average last; bold marks the
/// RL methods within 0.95x of the row's best RL method (`bc`, `bc-rtc-prefix` and `rtc` are not
/// compared).
pub(super) fn render_table(
    grid: &Grid,
    variants: &[Variant],
    results: &[(Spec, RunResult)],
    commit: &str,
) -> String {
    let cells = cells(results);
    let labels: Vec<String> = variants.iter().map(Variant::label).collect();
    let commits: std::collections::BTreeSet<&str> =
        results.iter().map(|(_, r)| r.commit.as_str()).collect();
    let commits: Vec<String> = commits.iter().map(|c| format!("`{c}`")).collect();
    let mut t = String::new();
    t.push_str(&format!(
        "Success rate (%), mean over seeds {:?} of {} final evaluation episodes each, {}; runs made at commit {} (this table at `{commit}`). Bold: within 0.95x of the best RL method of the row.\n\n",
        grid.seeds,
        grid.eval_episodes,
        grid.budget_text(),
        commits.join(", ")
    ));
    t.push_str(&format!("| task | {} |\n", labels.join(" | ")));
    t.push_str(&format!("|---|{}\n", "---:|".repeat(labels.len())));
    let mut sums = vec![(0.0, 0usize); labels.len()];
    for row in rows(grid) {
        let best = variants
            .iter()
            .filter(|v| v.method.learns())
            .filter_map(|v| cells.get(&(row.clone(), v.label())).map(|c| c.0))
            .fold(f64::NAN, f64::max);
        let mut line = format!("| {row} |");
        for (i, v) in variants.iter().enumerate() {
            match cells.get(&(row.clone(), v.label())) {
                Some(&(mean, n)) => {
                    sums[i].0 += mean;
                    sums[i].1 += 1;
                    let seeds = if n < grid.seeds.len() {
                        format!(" ({n} seeds)")
                    } else {
                        String::new()
                    };
                    if v.method.learns() && best.is_finite() && mean >= 0.95 * best {
                        line.push_str(&format!(" **{mean:.1}**{seeds} |"));
                    } else {
                        line.push_str(&format!(" {mean:.1}{seeds} |"));
                    }
                }
                None => line.push_str(" – |"),
            }
        }
        t.push_str(&line);
        t.push('\n');
    }
    let mut line = "| average |".to_string();
    for (sum, n) in sums {
        if n > 0 {
            line.push_str(&format!(" {:.1} |", sum / n as f64));
        } else {
            line.push_str(" – |");
        }
    }
    t.push_str(&line);
    t.push('\n');
    let secs: f64 = results.iter().map(|(_, r)| r.seconds).sum();
    let longest = results.iter().map(|(_, r)| r.seconds).fold(0.0, f64::max);
    t.push_str(&format!(
        "\n{} runs; their wall times add up to {:.0} min (longest {:.0} min; with --jobs J the grid takes about 1/J of the sum).\n",
        results.len(),
        secs / 60.0,
        longest / 60.0
    ));
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_averages_seeds_and_bolds_the_rl_methods_near_the_best() {
        let (grid, variants) = super::super::grid::test_grid(
            "tasks = [\"t\"]\nmethods = [\"bc\", \"expo-ft\", \"rt-expo-ft\"]\nseeds = [0, 1]\nenv_steps = 10",
        );
        let mut results = Vec::new();
        for (m, seed, rate) in [
            ("bc", 0, 0.9),
            ("bc", 1, 0.9),
            ("expo-ft", 0, 0.5),
            ("expo-ft", 1, 0.3),
            ("rt-expo-ft", 0, 0.8),
            ("rt-expo-ft", 1, 0.6),
        ] {
            results.push(super::super::grid::test_run("t", m, seed, None, rate));
        }
        let t = render_table(&grid, &variants, &results, "x");
        assert!(t.contains("| t | 90.0 | 40.0 | **70.0** |"), "{t}");
        assert!(t.contains("| average | 90.0 | 40.0 | 70.0 |"), "{t}");
    }
}
