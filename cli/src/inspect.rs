//! `rtexpo inspect`: what a run's MCAP logs hold, from the command line.
//!
//! Every subcommand reads its files with [`rtexpo_log::scan`], so the `.part` file of a process
//! that died is read up to its last whole chunk (and marked incomplete); `recover` rebuilds a
//! finished file from one.

use rtexpo_log::stats::quantile_sorted;
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};
use plotters::prelude::*;
use prost::Message;
use rtexpo_log::{EpisodeEnd, RunInfo, Scalar};
use serde::Serialize;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Channels, message counts, duration, episodes, success rate, policy versions seen.
    Summary(Files),
    /// p50/p90/p99/max of inference, selection, chunk round trip and loop jitter; deadline
    /// misses.
    Latency(Files),
    /// One line per episode: file, topic, id, actor, length, return, success.
    Episodes(Files),
    /// The warnings and errors each process logged (`foxglove.Log`: restarts, silences,
    /// resends, timeouts, refused weights and observations), in time order.
    Events(Files),
    /// One CSV file per topic (and input file) into DIR.
    Export {
        #[arg(long, value_name = "DIR")]
        csv: PathBuf,
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// A PNG with the learning curve (evaluation success vs env steps, else episode success)
    /// and the latency histogram.
    Plot {
        #[arg(long)]
        out: PathBuf,
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Rebuild a finished MCAP file from one whose writer died (e.g. a `*.mcap.part`).
    Recover { input: PathBuf, output: PathBuf },
}

#[derive(clap::Args)]
pub struct Files {
    #[arg(required = true)]
    files: Vec<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// A Scalar message.
#[derive(Debug, Clone)]
struct Point {
    step: u64,
    value: f64,
}

#[derive(Debug, Clone, Serialize)]
struct EpisodeRow {
    file: String,
    topic: String,
    episode: u64,
    actor: u32,
    seed: u64,
    length: u32,
    #[serde(rename = "return")]
    ret: f32,
    success: bool,
}

#[derive(Debug, Clone, Serialize)]
struct ChannelRow {
    topic: String,
    schema: String,
    messages: u64,
}

/// Everything `inspect` needs from one file, in one pass.
struct LogFile {
    path: PathBuf,
    report: rtexpo_log::ScanReport,
    channels: BTreeMap<String, ChannelRow>,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
    scalars: BTreeMap<String, Vec<Point>>,
    episodes: Vec<EpisodeRow>,
    info: Option<RunInfo>,
}

/// The 8 bytes every MCAP file starts with.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// Fails with "<path>: not an MCAP file" unless `path` starts with [`MCAP_MAGIC`]. A file shorter
/// than the magic that begins like it (an empty one too) passes: that is the `.part` file of a
/// writer that died before its first flush, which [`rtexpo_log::scan`] reports as incomplete.
fn ensure_mcap(path: &Path) -> Result<()> {
    let mut head = Vec::with_capacity(MCAP_MAGIC.len());
    std::fs::File::open(path)
        .and_then(|f| f.take(MCAP_MAGIC.len() as u64).read_to_end(&mut head))
        .with_context(|| format!("{}: cannot read", path.display()))?;
    ensure!(
        MCAP_MAGIC.starts_with(&head),
        "{}: not an MCAP file",
        path.display()
    );
    Ok(())
}

fn read(path: &Path) -> Result<LogFile> {
    ensure_mcap(path)?;
    let mut f = LogFile {
        path: path.to_path_buf(),
        report: rtexpo_log::ScanReport {
            messages: 0,
            complete: false,
            stopped: None,
        },
        channels: BTreeMap::new(),
        first_ns: None,
        last_ns: None,
        scalars: BTreeMap::new(),
        episodes: Vec::new(),
        info: None,
    };
    let file = path.display().to_string();
    let report = rtexpo_log::scan(path, |m| {
        let topic = m.channel.topic.clone();
        let schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        f.channels
            .entry(topic.clone())
            .or_insert_with(|| ChannelRow {
                topic: topic.clone(),
                schema: schema.clone(),
                messages: 0,
            })
            .messages += 1;
        f.first_ns = Some(f.first_ns.map_or(m.log_time, |t| t.min(m.log_time)));
        f.last_ns = Some(f.last_ns.map_or(m.log_time, |t| t.max(m.log_time)));
        let bad = || {
            format!(
                "{file}: message {} on {topic} is not a valid {schema}",
                m.sequence
            )
        };
        match schema.as_str() {
            "rtexpo.Scalar" => {
                let s = Scalar::decode(&m.data[..]).with_context(bad)?;
                f.scalars.entry(topic).or_default().push(Point {
                    step: s.step,
                    value: s.value,
                });
            }
            "rtexpo.EpisodeEnd" => {
                let e = EpisodeEnd::decode(&m.data[..]).with_context(bad)?;
                f.episodes.push(EpisodeRow {
                    file: file.clone(),
                    topic,
                    episode: e.episode,
                    actor: e.actor_id,
                    seed: e.seed,
                    length: e.length,
                    ret: e.episode_return,
                    success: e.success,
                });
            }
            "rtexpo.RunInfo" => f.info = Some(RunInfo::decode(&m.data[..]).with_context(bad)?),
            _ => {}
        }
        Ok(())
    })?;
    f.report = report;
    Ok(f)
}

fn read_all(files: &[PathBuf]) -> Result<Vec<LogFile>> {
    files.iter().map(|p| read(p)).collect()
}

/// The scalar series whose name (last topic segment) is `name`, over all files.
fn series<'a>(logs: &'a [LogFile], name: &str) -> Vec<(&'a str, &'a [Point])> {
    logs.iter()
        .flat_map(|l| l.scalars.iter())
        .filter(|(topic, _)| topic.rsplit('/').next() == Some(name))
        .map(|(topic, pts)| (topic.as_str(), pts.as_slice()))
        .collect()
}

#[derive(Serialize)]
struct Summary {
    file: String,
    complete: bool,
    stopped: Option<String>,
    task: Option<String>,
    git_commit: Option<String>,
    messages: u64,
    duration_s: f64,
    channels: Vec<ChannelRow>,
    episodes: usize,
    successes: usize,
    success_rate: Option<f64>,
    policy_versions: Vec<u64>,
}

fn summarize(l: &LogFile) -> Summary {
    let successes = l.episodes.iter().filter(|e| e.success).count();
    let mut versions: Vec<u64> = l
        .scalars
        .iter()
        .filter(|(t, _)| t.ends_with("/weights_version"))
        .flat_map(|(_, pts)| pts.iter().map(|p| p.value as u64))
        .collect();
    versions.sort_unstable();
    versions.dedup();
    Summary {
        file: l.path.display().to_string(),
        complete: l.report.complete,
        stopped: l.report.stopped.clone(),
        task: l.info.as_ref().map(|i| i.task.clone()),
        git_commit: l.info.as_ref().map(|i| i.git_commit.clone()),
        messages: l.report.messages,
        duration_s: match (l.first_ns, l.last_ns) {
            (Some(a), Some(b)) => (b - a) as f64 * 1e-9,
            _ => 0.0,
        },
        channels: l.channels.values().cloned().collect(),
        episodes: l.episodes.len(),
        successes,
        success_rate: (!l.episodes.is_empty()).then(|| successes as f64 / l.episodes.len() as f64),
        policy_versions: versions,
    }
}

fn versions_text(v: &[u64]) -> String {
    match (v.first(), v.last()) {
        (Some(a), Some(b)) if a == b => format!("{a}"),
        (Some(a), Some(b)) => format!("{a}..{b} ({} distinct)", v.len()),
        _ => "none logged".to_string(),
    }
}

fn print_summary(s: &Summary) {
    let state = if s.complete {
        "finished".to_string()
    } else {
        format!(
            "INCOMPLETE (writer died?{}; `rtexpo inspect recover` rebuilds it)",
            s.stopped
                .as_ref()
                .map(|e| format!(" read up to: {e}"))
                .unwrap_or_default()
        )
    };
    println!("{}: {state}", s.file);
    if let Some(task) = &s.task {
        println!(
            "  task {task}, commit {}",
            s.git_commit.as_deref().unwrap_or("?")
        );
    }
    println!(
        "  {} messages over {:.1} s; {} episodes{}; policy versions {}",
        s.messages,
        s.duration_s,
        s.episodes,
        s.success_rate
            .map(|r| format!(", {} successes ({:.1}%)", s.successes, 100.0 * r))
            .unwrap_or_default(),
        versions_text(&s.policy_versions)
    );
    let w = s
        .channels
        .iter()
        .map(|c| c.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!("  {:<w$}  {:<22}  {:>9}", "topic", "schema", "messages");
    for c in &s.channels {
        println!("  {:<w$}  {:<22}  {:>9}", c.topic, c.schema, c.messages);
    }
}

#[derive(Serialize)]
struct LatencyRow {
    what: &'static str,
    topic: String,
    count: usize,
    p50_ms: f64,
    p90_ms: f64,
    p99_ms: f64,
    max_ms: f64,
}

/// What each latency scalar measures.
const LATENCIES: &[(&str, &str)] = &[
    ("server_infer_ms", "inference (model time, per request)"),
    ("infer_ms", "inference (server, per batch)"),
    ("server_queue_ms", "server queue"),
    ("selection_ms", "selection (edit + Q)"),
    ("chunk_rtt_ms", "chunk round trip"),
    (
        "chunk_latency_ms",
        "chunk latency (wall-clock: request to use)",
    ),
    ("loop_jitter_ms", "loop jitter"),
];

/// The wall-clock loop's deadline counters: (scalar, what a non-zero value counts, per what).
const DEADLINE_COUNTERS: &[(&str, &str, &str)] = &[
    (
        "deadline_missed",
        "missed control deadlines",
        "control ticks",
    ),
    (
        "tail_step",
        "tail steps (the chunk after ran late)",
        "control ticks",
    ),
    (
        "hold_step",
        "hold steps (no chunk left: zero velocity)",
        "control ticks",
    ),
    ("chunk_late_steps", "late chunks", "chunks used"),
];

fn latency(args: Files) -> Result<()> {
    let logs = read_all(&args.files)?;
    let mut rows = Vec::new();
    for (name, what) in LATENCIES {
        for (topic, pts) in series(&logs, name) {
            let mut v: Vec<f64> = pts.iter().map(|p| p.value).collect();
            v.sort_by(f64::total_cmp);
            rows.push(LatencyRow {
                what,
                topic: topic.to_string(),
                count: v.len(),
                p50_ms: quantile_sorted(&v, 0.5),
                p90_ms: quantile_sorted(&v, 0.9),
                p99_ms: quantile_sorted(&v, 0.99),
                max_ms: *v.last().unwrap_or(&f64::NAN),
            });
        }
    }
    let mut counters = Vec::new();
    for &(name, what, per) in DEADLINE_COUNTERS {
        for (topic, pts) in series(&logs, name) {
            let hits = pts.iter().filter(|p| p.value > 0.0).count();
            counters.push((name, what, per, topic, hits, pts.len()));
        }
    }
    if args.json {
        let counters: Vec<_> = counters
            .iter()
            .map(|(name, _, _, t, m, n)| {
                serde_json::json!({"counter": name, "topic": t, "count": m, "of": n})
            })
            .collect();
        println!(
            "{}",
            serde_json::json!({"latency": rows, "deadline_counters": counters})
        );
        return Ok(());
    }
    if rows.is_empty() {
        println!("no latency series in these files (they come from actor and server logs)");
    } else {
        println!("| what | topic | n | p50 ms | p90 ms | p99 ms | max ms |");
        println!("|---|---|---|---|---|---|---|");
        for r in &rows {
            println!(
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |",
                r.what, r.topic, r.count, r.p50_ms, r.p90_ms, r.p99_ms, r.max_ms
            );
        }
    }
    for (_, what, per, t, m, n) in counters {
        let pct = 100.0 * m as f64 / n.max(1) as f64;
        println!("{what} ({t}): {m} of {n} {per} ({pct:.2}%)");
    }
    Ok(())
}

fn episodes(args: Files) -> Result<()> {
    let logs = read_all(&args.files)?;
    let rows: Vec<&EpisodeRow> = logs.iter().flat_map(|l| l.episodes.iter()).collect();
    if args.json {
        for r in rows {
            println!("{}", serde_json::to_string(r)?);
        }
        return Ok(());
    }
    println!(
        "{:<28} {:<18} {:>7} {:>5} {:>7} {:>8} success",
        "file", "topic", "episode", "actor", "length", "return"
    );
    for r in &rows {
        let file = Path::new(&r.file)
            .file_name()
            .map(|f| f.to_string_lossy().to_string())
            .unwrap_or_default();
        println!(
            "{:<28} {:<18} {:>7} {:>5} {:>7} {:>8.3} {}",
            file,
            r.topic,
            r.episode,
            r.actor,
            r.length,
            r.ret,
            if r.success { "yes" } else { "no" }
        );
    }
    let ok = rows.iter().filter(|r| r.success).count();
    println!("{} episodes, {ok} successes", rows.len());
    Ok(())
}

fn export(dir: &Path, files: &[PathBuf]) -> Result<()> {
    for path in files {
        let stem = path
            .file_name()
            .map(|f| {
                f.to_string_lossy()
                    .replace(".mcap.part", "")
                    .replace(".mcap", "")
            })
            .unwrap_or_else(|| "log".into());
        let out = dir.join(&stem);
        std::fs::create_dir_all(&out)
            .with_context(|| format!("{}: cannot create", out.display()))?;
        let mut writers: BTreeMap<String, std::io::BufWriter<std::fs::File>> = BTreeMap::new();
        let mut written = 0u64;
        rtexpo_log::scan(path, |m| {
            use std::io::Write;
            let topic = &m.channel.topic;
            let schema = m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.as_str())
                .unwrap_or("");
            if !writers.contains_key(topic) {
                let name = topic.trim_matches('/').replace('/', "_");
                let p = out.join(format!(
                    "{}.csv",
                    if name.is_empty() { "root" } else { &name }
                ));
                let mut w = std::io::BufWriter::new(
                    std::fs::File::create(&p)
                        .with_context(|| format!("{}: cannot create", p.display()))?,
                );
                let header = match schema {
                    "rtexpo.Scalar" => "log_time_ns,step,value",
                    "rtexpo.EpisodeEnd" => "log_time_ns,episode,seed,actor,length,return,success",
                    _ => "log_time_ns,sequence,bytes",
                };
                writeln!(w, "{header}")?;
                writers.insert(topic.clone(), w);
            }
            let w = writers.get_mut(topic).expect("inserted");
            match schema {
                "rtexpo.Scalar" => {
                    let s = Scalar::decode(&m.data[..])?;
                    writeln!(w, "{},{},{}", m.log_time, s.step, s.value)?;
                }
                "rtexpo.EpisodeEnd" => {
                    let e = EpisodeEnd::decode(&m.data[..])?;
                    writeln!(
                        w,
                        "{},{},{},{},{},{},{}",
                        m.log_time,
                        e.episode,
                        e.seed,
                        e.actor_id,
                        e.length,
                        e.episode_return,
                        e.success as u8
                    )?;
                }
                _ => writeln!(w, "{},{},{}", m.log_time, m.sequence, m.data.len())?,
            }
            written += 1;
            Ok(())
        })?;
        for (_, mut w) in writers {
            use std::io::Write;
            w.flush()?;
        }
        println!("{}: {written} rows into {}", path.display(), out.display());
    }
    Ok(())
}

/// A named line of (x, y) points.
type Curve = (String, Vec<(f64, f64)>);

fn plot(out: &Path, files: &[PathBuf]) -> Result<()> {
    let logs = read_all(files)?;
    crate::report::register_font();
    // Learning curve: evaluation success vs env steps; without evaluations, the running
    // success rate of the episodes in file order.
    let evals = series(&logs, "eval_success_rate");
    let (curve, x_label): (Vec<Curve>, &str) = if !evals.is_empty() {
        (
            evals
                .iter()
                .map(|(t, pts)| {
                    (
                        t.to_string(),
                        pts.iter().map(|p| (p.step as f64, p.value)).collect(),
                    )
                })
                .collect(),
            "env steps",
        )
    } else {
        let eps: Vec<&EpisodeRow> = logs.iter().flat_map(|l| l.episodes.iter()).collect();
        let mut ok = 0.0;
        let pts = eps
            .iter()
            .enumerate()
            .map(|(i, e)| {
                ok += e.success as u8 as f64;
                ((i + 1) as f64, ok / (i + 1) as f64)
            })
            .collect();
        (vec![("running success rate".to_string(), pts)], "episodes")
    };
    let lat_name = ["chunk_rtt_ms", "selection_ms", "infer_ms", "loop_jitter_ms"]
        .into_iter()
        .find(|n| !series(&logs, n).is_empty());
    ensure!(
        curve.iter().any(|(_, p)| !p.is_empty()) || lat_name.is_some(),
        "nothing to plot: no episodes, evaluations or latencies in these files"
    );
    {
        let root = BitMapBackend::new(out, (1100, 420)).into_drawing_area();
        root.fill(&WHITE)?;
        let (left, right) = root.split_horizontally(560);
        let x_max = curve
            .iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.0))
            .fold(1.0, f64::max);
        let mut chart = ChartBuilder::on(&left)
            .caption("learning curve", ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..x_max * 1.02, 0.0..1.02)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("success rate")
            .draw()?;
        for (i, (name, pts)) in curve.iter().enumerate() {
            let c = Palette99::pick(i).to_rgba();
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 3, c.filled())))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        if let Some(name) = lat_name {
            let mut v: Vec<f64> = series(&logs, name)
                .iter()
                .flat_map(|(_, p)| p.iter().map(|q| q.value))
                .collect();
            v.sort_by(f64::total_cmp);
            let hi = quantile_sorted(&v, 0.995).max(1e-6) * 1.05;
            let bins = 40usize;
            let width = hi / bins as f64;
            let mut counts = vec![0u32; bins];
            for x in &v {
                counts[((x / width) as usize).min(bins - 1)] += 1;
            }
            let top = *counts.iter().max().unwrap_or(&1) as f64 * 1.1;
            let mut chart = ChartBuilder::on(&right)
                .caption(format!("{name} ({} samples)", v.len()), ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(48)
                .build_cartesian_2d(0.0..hi, 0.0..top)?;
            chart.configure_mesh().x_desc("ms").y_desc("count").draw()?;
            chart.draw_series(counts.iter().enumerate().map(|(i, &n)| {
                Rectangle::new(
                    [(i as f64 * width, 0.0), ((i + 1) as f64 * width, n as f64)],
                    RGBColor(40, 110, 220).filled(),
                )
            }))?;
        }
        root.present()
            .map_err(|e| anyhow::anyhow!("{}: {e}", out.display()))?;
    }
    println!(
        "{}: learning curve ({x_label}){}",
        out.display(),
        lat_name
            .map(|n| format!(", {n} histogram"))
            .unwrap_or_default()
    );
    Ok(())
}

/// `inspect events`: every `foxglove.Log` line of the files, merged in time order.
fn events(args: Files) -> Result<()> {
    #[derive(Serialize)]
    struct Line {
        file: String,
        topic: String,
        time_ns: u64,
        level: String,
        message: String,
    }
    let mut lines = Vec::new();
    for f in &args.files {
        for (t, topic, l) in rtexpo_log::read_log_lines(f)? {
            lines.push(Line {
                file: f.display().to_string(),
                topic,
                time_ns: t,
                level: rtexpo_log::foxglove::log::Level::try_from(l.level)
                    .map(|v| v.as_str_name().to_lowercase())
                    .unwrap_or_else(|_| l.level.to_string()),
                message: l.message,
            });
        }
    }
    lines.sort_by_key(|l| l.time_ns);
    if args.json {
        println!("{}", serde_json::to_string(&lines)?);
        return Ok(());
    }
    let start = lines.first().map_or(0, |l| l.time_ns);
    for l in &lines {
        println!(
            "{:>9.3} s  {:<7} {:<16} {}",
            (l.time_ns - start) as f64 * 1e-9,
            l.level,
            l.topic,
            l.message
        );
    }
    println!("{} lines", lines.len());
    Ok(())
}

pub fn run(cmd: Command) -> Result<()> {
    match cmd {
        Command::Summary(args) => {
            let logs = read_all(&args.files)?;
            let sums: Vec<Summary> = logs.iter().map(summarize).collect();
            if args.json {
                println!("{}", serde_json::to_string(&sums)?);
            } else {
                for s in &sums {
                    print_summary(s);
                }
            }
            Ok(())
        }
        Command::Latency(args) => latency(args),
        Command::Episodes(args) => episodes(args),
        Command::Events(args) => events(args),
        Command::Export { csv, files } => export(&csv, &files),
        Command::Plot { out, files } => plot(&out, &files),
        Command::Recover { input, output } => {
            if input == output {
                bail!("recover: write to another file than {}", input.display());
            }
            ensure_mcap(&input)?;
            let r = rtexpo_log::recover(&input, &output)?;
            println!(
                "{}: {} messages on {} channels from {} ({})",
                r.output.display(),
                r.messages,
                r.channels,
                input.display(),
                match (&r.input.complete, &r.input.stopped) {
                    (true, _) => "it was complete".to_string(),
                    (false, Some(e)) => format!("read up to: {e}"),
                    (false, None) => "it had no summary".to_string(),
                }
            );
            Ok(())
        }
    }
}
