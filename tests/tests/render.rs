//! `rtexpo render` on the rapier3d robot tasks: a filmstrip of a top and a side view per
//! frame, drawn from the task's scene primitives (the Kinetix strips are in kinetix.rs).

use rtexpo_tests::{Scratch, ok, rtexpo};

/// The strip's layout (cli/src/render.rs, render/scene_view.rs): frames 320 px wide, 4 to a
/// row, a 22 px caption line under every row of frames and a title line above them.
const CELL_WIDTH: u32 = 320;
const CAPTION: u32 = 22;

/// Width and height of a PNG file, read from its IHDR chunk (the first, right after the
/// 8-byte signature: length, "IHDR", width, height, all big-endian).
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR", "IHDR first");
    let be = |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap());
    (be(16), be(20))
}

/// Renders `frames` frames of `task`'s demonstrator episode into `dir`; the PNG's size.
fn render(dir: &Scratch, task: &str, frames: usize) -> (u32, u32) {
    let png = dir.path(&format!("{task}-{frames}.png"));
    let frames_arg = frames.to_string();
    let out = ok(rtexpo(&[
        "render",
        "--task",
        task,
        "--frames",
        &frames_arg,
        "--out",
        png.to_str().unwrap(),
    ]));
    assert!(out.contains(&format!("{frames} frames of {task}")), "{out}");
    let bytes = std::fs::read(&png).expect("the strip is written");
    assert!(
        bytes.len() > 5000,
        "{task}: a drawing, not a blank ({} bytes)",
        bytes.len()
    );
    let (w, h) = png_size(&bytes);
    assert!(out.contains(&format!("{w}x{h} px")), "{out}");
    (w, h)
}

#[test]
fn render_draws_robot_task_filmstrips() {
    let dir = Scratch::new("render-robot");
    for task in ["soccer_kick", "object_passing"] {
        let (w3, h3) = render(&dir, task, 3);
        let (w8, h8) = render(&dir, task, 8);
        assert_eq!(w3, 3 * CELL_WIDTH, "{task}: one row of 3 frames");
        assert_eq!(w8, 4 * CELL_WIDTH, "{task}: rows of 4 frames");
        // One row: title, frame, caption; two rows: one more frame and caption.
        let frame = h3 - 2 * CAPTION;
        assert!(
            (100..=540).contains(&frame),
            "{task}: a frame of two views, {frame} px high"
        );
        assert_eq!(h8, CAPTION + 2 * (frame + CAPTION), "{task}");
    }
}
