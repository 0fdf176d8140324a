//! One frame of a Kinetix level: its arena seen from the front, every shape in its role colour
//! (the level's scene: polygons, and circles as short cylinders), circles with a white radius
//! that shows their rotation.

use super::scene_view::{convex_hull, outline, rotate};
use super::{Area, draw_border, rgba};
use anyhow::Result;
use plotters::prelude::*;
use rtexpo_tasks::scene::{Primitive, Shape};

/// The pixel size of one frame.
pub const CELL: (u32, u32) = (240, 240);
/// The arena Kinetix shows: x in [0, 5], y in [0, 5] (floor top at 0.4): left, bottom, size.
const VIEW: (f32, f32, f32) = (0.0, 0.0, 5.0);

/// Draws the shapes of `scene` in the arena on `panel` (a [`CELL`]-sized area), framed.
pub fn draw(panel: &Area, scene: &[Primitive]) -> Result<()> {
    let scale = CELL.0 as f32 / VIEW.2;
    let to_px = |p: [f32; 3]| -> (i32, i32) {
        (
            ((p[0] - VIEW.0) * scale) as i32,
            CELL.1 as i32 - ((p[1] - VIEW.1) * scale) as i32,
        )
    };
    for p in scene {
        let colour = rgba(p.color);
        match p.shape {
            Shape::Sphere { diameter } | Shape::Cylinder { diameter, .. } => {
                let radius = 0.5 * diameter;
                let r = (radius * scale).max(1.0) as i32;
                panel.draw(&Circle::new(to_px(p.position), r, colour.filled()))?;
                let rim = rotate(p.orientation, [radius, 0.0, 0.0]);
                let rim = std::array::from_fn(|i| p.position[i] + rim[i]);
                panel.draw(&PathElement::new(
                    vec![to_px(p.position), to_px(rim)],
                    WHITE.stroke_width(1),
                ))?;
            }
            _ => {
                let hull = convex_hull(outline(p).into_iter().map(to_px).collect());
                panel.draw(&Polygon::new(hull, colour.filled()))?;
            }
        }
    }
    draw_border(panel, CELL)
}
