//! Shared output helpers: success intervals and progress bars.

use indicatif::{ProgressBar, ProgressStyle};

/// Wilson score interval (95%) of `k` successes in `n` trials.
pub fn wilson95(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let (n, p, z) = (n as f64, k as f64 / n as f64, 1.959_964);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Progress of long work on stderr: a bar on a terminal (human format), otherwise an event
/// every 10%.
pub struct Progress {
    bar: ProgressBar,
    plain: bool,
    what: String,
    len: u64,
    pos: u64,
    message: String,
    started: std::time::Instant,
    last_print: std::time::Instant,
}

impl Progress {
    pub fn inc(&mut self, n: u64) {
        self.pos += n;
        self.bar.inc(n);
        let tenth = (self.len / 10).max(1);
        let quiet = self.last_print.elapsed().as_secs_f64() < 2.0 && self.pos != self.len;
        let short = self.pos == self.len && self.started.elapsed().as_secs_f64() < 2.0;
        if self.plain
            && (self.pos.is_multiple_of(tenth) || self.pos == self.len)
            && !quiet
            && !short
        {
            self.last_print = std::time::Instant::now();
            tracing::info!(
                what = %self.what,
                done = self.pos,
                of = self.len,
                seconds = format!("{:.0}", self.started.elapsed().as_secs_f64()),
                "{}",
                self.message
            );
        }
    }

    /// Starts the count at `pos` (work resumed part-way).
    pub fn set_position(&mut self, pos: u64) {
        self.pos = pos;
        self.bar.set_position(pos);
    }

    /// Prints a line above the bar (or just the line without a terminal).
    pub fn println(&self, line: &str) {
        if self.plain {
            tracing::info!("{line}");
        } else {
            self.bar.println(line);
        }
    }

    pub fn set_message(&mut self, message: String) {
        if self.plain {
            self.message = message;
        } else {
            self.bar.set_message(message);
        }
    }

    /// Runs `f` with the bar hidden (to print a line).
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.bar.suspend(f)
    }

    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// Progress of `len` units of work called `what`.
pub fn progress(len: u64, what: &str) -> Progress {
    use std::io::IsTerminal;
    let plain = !std::io::stderr().is_terminal()
        || rtexpo_process::log_format() == rtexpo_process::LogFormat::Json;
    let bar = if plain {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(len)
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{prefix:>10} [{elapsed_precise}] {wide_bar} {pos}/{len} (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_prefix(what.to_string());
    Progress {
        bar,
        plain,
        what: what.to_string(),
        len,
        pos: 0,
        message: String::new(),
        started: std::time::Instant::now(),
        last_print: std::time::Instant::now(),
    }
}

/// Makes the embedded font (DejaVu Sans Mono, `cli/assets/fonts/`, its licence beside it) the
/// "sans-serif" family of every plot and picture.
pub fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let font: &'static [u8] = include_bytes!("../assets/fonts/DejaVuSansMono.ttf");
        if plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, font)
            .is_err()
        {
            tracing::warn!("the embedded font did not load; pictures have no text");
        }
    });
}

#[cfg(test)]
mod tests {
    #[test]
    fn wilson_interval_brackets_the_rate() {
        let (lo, hi) = super::wilson95(8, 30);
        assert!(lo < 8.0 / 30.0 && 8.0 / 30.0 < hi);
        assert!(
            (lo - 0.142).abs() < 0.01 && (hi - 0.444).abs() < 0.01,
            "{lo} {hi}"
        );
    }
}
