//! `rtexpo render`: a filmstrip PNG of one episode, run by the task's demonstrator or, with
//! `--checkpoint`, by the base policy under the chunk-delay condition. Every task is drawn from
//! its scene primitives ([`Task::scene`], what Foxglove's 3D panel shows): a Kinetix level in
//! its arena with shapes coloured by role ([`kinetix_view`]), a rapier3d robot task as a top
//! and a side orthographic view per frame ([`scene_view`]). The strip around the frames (title,
//! grid, captions) is this module's.

mod kinetix_view;
mod scene_view;

use rtexpo_process::TaskArgs;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, ensure};
use plotters::coord::Shift;
use plotters::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rtexpo_nets::{checkpoint, device};
use rtexpo_rollout::stepwise::run_stepwise;
use rtexpo_rollout::{ChunkDelay, ExecMode, PolicySource, run_episode};
use rtexpo_tasks::scene::Primitive;
use rtexpo_tasks::{Observation, Step, Task, TaskSpec};

#[derive(clap::Args)]
pub struct Args {
    /// The task: any (a robot task, or a kinetix/<level>).
    #[command(flatten)]
    task: TaskArgs,
    /// Run this base-policy checkpoint (default: the task's demonstrator).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// With --checkpoint: execution mode (naive | rtc-guided | rtc-prefix).
    #[arg(long, default_value = "rtc-prefix")]
    mode: ExecMode,
    /// With --checkpoint: inference delay d (default: the task config's).
    #[arg(long)]
    delay: Option<usize>,
    /// Episode seed.
    #[arg(long, default_value_t = 1_000_000)]
    seed: u64,
    /// Frames in the strip (spread evenly over the episode, the first and the last included).
    #[arg(long, default_value_t = 8)]
    frames: usize,
    #[arg(long)]
    out: PathBuf,
}

/// The task, recording its scene after the reset and after every step.
struct Recorder {
    task: Box<dyn Task>,
    /// `scenes[t]`: the primitives after `t` steps.
    scenes: Vec<Vec<Primitive>>,
    last: Option<Step>,
}

impl Task for Recorder {
    fn spec(&self) -> &TaskSpec {
        self.task.spec()
    }
    fn reset(&mut self, seed: u64) -> Observation {
        let obs = self.task.reset(seed);
        self.scenes = vec![self.task.scene()];
        obs
    }
    fn step(&mut self, action: &[f32]) -> Step {
        let step = self.task.step(action);
        self.scenes.push(self.task.scene());
        self.last = Some(step.clone());
        step
    }
}

/// A drawing area of the strip's bitmap.
type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Frames per row of the strip.
const COLUMNS: usize = 4;
/// Height of the title line and of every frame's caption line [px].
const CAPTION: u32 = 22;

pub fn run(args: Args) -> Result<()> {
    ensure!(args.frames >= 1, "--frames must be >= 1");
    let kinetix = args.task.name.starts_with(rtexpo_tasks::kinetix::PREFIX);
    let mut rec = Recorder {
        task: args.task.make_task()?,
        scenes: Vec::new(),
        last: None,
    };
    let who = record_episode(&args, &mut rec, kinetix)?;
    ensure_drawable(&args.task.name, &rec.scenes)?;
    let outcome = match &rec.last {
        Some(s) if s.success => "success",
        Some(s) if s.terminated => "failure",
        _ => "timeout",
    };
    let steps = rec.scenes.len() - 1;
    let title = format!(
        "{}: {who}, seed {}, {outcome} after {steps} steps",
        args.task.name, args.seed
    );
    let hz = rec.spec().control_hz;
    let caption = |t: usize| format!("step {t}, {:.2} s", t as f64 / hz);
    let frames = frame_steps(args.frames, steps);
    crate::report::register_font();
    let (w, h) = if kinetix {
        let draw = |area: &Area, t: usize| kinetix_view::draw(area, &rec.scenes[t]);
        draw_strip(
            &args.out,
            &title,
            kinetix_view::CELL,
            &frames,
            caption,
            draw,
        )?
    } else {
        let views = scene_view::Views::fit(&rec.scenes);
        let draw = |area: &Area, t: usize| views.draw(area, &rec.scenes[t]);
        draw_strip(&args.out, &title, views.cell(), &frames, caption, draw)?
    };
    println!(
        "{}: {} frames of {} ({who}, seed {}): {outcome} after {steps} steps, {w}x{h} px",
        args.out.display(),
        frames.len(),
        args.task.name,
        args.seed
    );
    Ok(())
}

/// Runs one episode on `rec` (the checkpoint's policy, or the task's demonstrator) and says who
/// acted.
fn record_episode(args: &Args, rec: &mut Recorder, kinetix: bool) -> Result<String> {
    let Some(path) = &args.checkpoint else {
        let mut demo = rtexpo_tasks::make_demonstrator(&args.task.name)?;
        demo.reset();
        run_stepwise(rec, &mut |o| demo.act(o), 0, args.seed, None, None);
        let kind = if kinetix { "planner" } else { "scripted" };
        return Ok(format!("{kind} demonstrator"));
    };
    let config = args.task.load_config()?;
    let (header, policy) = checkpoint::load(path, &device::inference())?;
    args.task.ensure_checkpoint_fits(path, &header.task)?;
    let timing = ChunkDelay {
        delay: args.delay.unwrap_or(config.chunk.delay),
        exec_horizon: config.chunk.exec_horizon,
    };
    let mut source = PolicySource::new(&policy, args.mode, ChaCha8Rng::seed_from_u64(args.seed));
    run_episode(rec, &mut source, timing, policy.horizon(), args.seed)?;
    Ok(format!(
        "base policy, {} d={} C={}",
        args.mode.name(),
        timing.delay,
        timing.exec_horizon
    ))
}

/// Fails in one line unless the recorded episode has something to draw.
fn ensure_drawable(task: &str, scenes: &[Vec<Primitive>]) -> Result<()> {
    ensure!(
        scenes.iter().any(|s| !s.is_empty()),
        "task '{task}' has no scene primitives (its Task::scene is empty): nothing to render"
    );
    Ok(())
}

/// The steps `n` frames show of an episode of `steps` steps: evenly spread from the reset to
/// the last step (no step twice).
fn frame_steps(n: usize, steps: usize) -> Vec<usize> {
    let n = n.min(steps + 1);
    if n == 1 {
        return vec![steps];
    }
    (0..n).map(|k| k * steps / (n - 1)).collect()
}

/// The pixel size of a strip of `frames` cells of `cell` pixels: a title line, then rows of
/// [`COLUMNS`] cells, each with its caption line under it.
fn strip_size(cell: (u32, u32), frames: usize) -> (u32, u32) {
    let cols = frames.min(COLUMNS) as u32;
    let rows = frames.div_ceil(COLUMNS) as u32;
    (cols * cell.0, CAPTION + rows * (cell.1 + CAPTION))
}

/// The top left corner of the `k`-th cell.
fn cell_origin(cell: (u32, u32), k: usize) -> (u32, u32) {
    let (col, row) = ((k % COLUMNS) as u32, (k / COLUMNS) as u32);
    (col * cell.0, CAPTION + row * (cell.1 + CAPTION))
}

/// Writes the strip to `out`: the title, then for every step `t` of `frames` its cell, drawn by
/// `draw` on the cell's own area (which clips), with `caption(t)` under it. Returns the size.
fn draw_strip(
    out: &Path,
    title: &str,
    cell: (u32, u32),
    frames: &[usize],
    caption: impl Fn(usize) -> String,
    draw: impl Fn(&Area, usize) -> Result<()>,
) -> Result<(u32, u32)> {
    let size = strip_size(cell, frames.len());
    let root = BitMapBackend::new(out, size).into_drawing_area();
    root.fill(&WHITE)?;
    let font = |px| ("sans-serif", px).into_font().color(&BLACK);
    root.draw_text(title, &font(15), (6, 4))?;
    for (k, &t) in frames.iter().enumerate() {
        let (x, y) = cell_origin(cell, k);
        draw(&root.clone().shrink((x, y), cell), t)?;
        let below = (x as i32 + 4, (y + cell.1) as i32 + 3);
        root.draw_text(&caption(t), &font(13), below)?;
    }
    root.present()
        .map_err(|e| anyhow!("{}: {e}", out.display()))?;
    Ok(size)
}

/// A one-pixel black frame around an area of `size` pixels.
fn draw_border(area: &Area, size: (u32, u32)) -> Result<()> {
    let corner = (size.0 as i32 - 1, size.1 as i32 - 1);
    area.draw(&Rectangle::new([(0, 0), corner], BLACK.stroke_width(1)))?;
    Ok(())
}

/// A scene colour (RGBA in [0, 1]) as a plotters colour; the bitmap blends it on what is below.
fn rgba([r, g, b, a]: [f32; 4]) -> RGBAColor {
    let byte = |x: f32| (x.clamp(0.0, 1.0) * 255.0).round() as u8;
    RGBAColor(byte(r), byte(g), byte(b), a.clamp(0.0, 1.0) as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_spread_from_reset_to_last_step() {
        assert_eq!(frame_steps(4, 90), vec![0, 30, 60, 90]);
        assert_eq!(frame_steps(1, 90), vec![90]);
        assert_eq!(frame_steps(8, 3), vec![0, 1, 2, 3], "no step twice");
    }

    #[test]
    fn strip_grid_is_four_cells_wide() {
        assert_eq!(strip_size((100, 50), 3), (300, CAPTION + 50 + CAPTION));
        assert_eq!(
            strip_size((100, 50), 8),
            (400, CAPTION + 2 * (50 + CAPTION))
        );
        assert_eq!(cell_origin((100, 50), 5), (100, CAPTION + 50 + CAPTION));
    }

    #[test]
    fn a_scene_without_primitives_is_a_one_line_error() {
        let err = ensure_drawable("blank", &[vec![], vec![]]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "task 'blank' has no scene primitives (its Task::scene is empty): nothing to render"
        );
    }
}
