//! One frame of a rapier3d robot task, drawn from its scene primitives as two orthographic
//! views stacked at one scale: from the top (x right, y up) and from the side (x right, z up,
//! seen from -y). The views are fitted once to the bounding box of every primitive over the
//! whole episode, so every frame has the same scale and the bodies move across it.
//!
//! A cube or a cylinder is the filled convex hull of its projected outline points (a box's
//! corners, points around a cylinder's two rims), a sphere a disc, a polygon its points;
//! nearer primitives are painted over farther ones (by their centres' depth along the view),
//! and every edge is drawn again faintly on top, so that what is hidden (a block in a gripper)
//! shows through.

use super::{Area, draw_border, rgba};
use anyhow::Result;
use plotters::prelude::*;
use rtexpo_tasks::scene::{Primitive, Shape};

/// Width of one frame [px]; the views are as wide unless the scene is much taller than wide.
const CELL_WIDTH: u32 = 320;
/// Most height the two views of a frame take together [px].
const MAX_VIEWS_HEIGHT: u32 = 480;
/// Least height of one view [px] (a flat scene seen from the side is widened to this).
const MIN_VIEW_HEIGHT: u32 = 48;
/// Space between the top and the side view [px].
const GAP: u32 = 4;
/// Margin around the bounding box, as a fraction of its largest extent.
const MARGIN: f32 = 0.04;
/// Opacity of the edges drawn again over everything, so that hidden primitives show through.
const HIDDEN_EDGE_ALPHA: f32 = 0.6;
/// Points around each rim of a cylinder for its silhouette.
const RIM_POINTS: usize = 64;

/// A direction the scene is seen from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum View {
    /// From above, looking down -z: x right, y up.
    Top,
    /// From -y, looking along +y: x right, z up.
    Side,
}

impl View {
    /// The world axes drawn to the right and upwards.
    fn axes(self) -> (usize, usize) {
        match self {
            View::Top => (0, 1),
            View::Side => (0, 2),
        }
    }

    /// How near a world point is to the viewer (painter's order: the farthest first).
    fn nearness(self, p: [f32; 3]) -> f32 {
        match self {
            View::Top => p[2],
            View::Side => -p[1],
        }
    }

    fn label(self) -> &'static str {
        match self {
            View::Top => "top",
            View::Side => "side",
        }
    }
}

/// The two views of a whole episode: the box they show and its scale.
pub struct Views {
    /// The world box shown (the primitives' bounding box with a margin): lowest corner and
    /// extent [m] per axis.
    lo: [f32; 3],
    extent: [f32; 3],
    /// Pixels per metre, in both views.
    scale: f32,
}

impl Views {
    /// Fits the views to the bounding box of every primitive of `scenes` (at least one).
    pub fn fit(scenes: &[Vec<Primitive>]) -> Self {
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for q in scenes.iter().flatten().flat_map(outline) {
            for i in 0..3 {
                lo[i] = lo[i].min(q[i]);
                hi[i] = hi[i].max(q[i]);
            }
        }
        let largest = (0..3).map(|i| hi[i] - lo[i]).fold(1e-3, f32::max);
        let margin = MARGIN * largest;
        let mut extent: [f32; 3] = std::array::from_fn(|i| hi[i] - lo[i] + 2.0 * margin);
        lo = std::array::from_fn(|i| lo[i] - margin);
        let scale =
            (CELL_WIDTH as f32 / extent[0]).min(MAX_VIEWS_HEIGHT as f32 / (extent[1] + extent[2]));
        // A thin view is widened about its middle to the least height.
        for i in 1..3 {
            let least = MIN_VIEW_HEIGHT as f32 / scale;
            if extent[i] < least {
                lo[i] -= 0.5 * (least - extent[i]);
                extent[i] = least;
            }
        }
        Views { lo, extent, scale }
    }

    /// The pixel size of a view.
    fn size(&self, view: View) -> (u32, u32) {
        let (right, up) = view.axes();
        let px = |i: usize| (self.extent[i] * self.scale).round() as u32;
        (px(right), px(up))
    }

    /// The pixel size of one frame: the top view above the side view.
    pub fn cell(&self) -> (u32, u32) {
        let (top, side) = (self.size(View::Top), self.size(View::Side));
        (CELL_WIDTH, top.1 + GAP + side.1)
    }

    /// Draws both views of `scene` on `cell` (a [`Self::cell`]-sized area), centred.
    pub fn draw(&self, cell: &Area, scene: &[Primitive]) -> Result<()> {
        let mut y = 0;
        for view in [View::Top, View::Side] {
            let size = self.size(view);
            let x = CELL_WIDTH.saturating_sub(size.0) / 2;
            let area = cell.clone().shrink((x, y), size);
            self.draw_view(&area, view, size, scene)?;
            y += size.1 + GAP;
        }
        Ok(())
    }

    /// Draws `scene` from `view` on `area` of `size` pixels, farthest primitive first, then
    /// every edge again faintly (hidden ones show through); labelled and framed.
    fn draw_view(
        &self,
        area: &Area,
        view: View,
        size: (u32, u32),
        scene: &[Primitive],
    ) -> Result<()> {
        let (right, up) = view.axes();
        let to_px = |q: [f32; 3]| -> (i32, i32) {
            (
                ((q[right] - self.lo[right]) * self.scale).round() as i32,
                size.1 as i32 - ((q[up] - self.lo[up]) * self.scale).round() as i32,
            )
        };
        let mut order: Vec<&Primitive> = scene.iter().collect();
        order.sort_by(|a, b| {
            view.nearness(a.position)
                .total_cmp(&view.nearness(b.position))
        });
        let shapes: Vec<(Silhouette, [f32; 4])> = order
            .iter()
            .map(|p| (Silhouette::of(p, &to_px, self.scale), darker(p.color)))
            .collect();
        for ((shape, edge), p) in shapes.iter().zip(&order) {
            shape.fill(area, rgba(p.color))?;
            shape.edge(area, rgba(*edge))?;
        }
        // The edges again, faint, over everything: what is hidden shows through.
        for (shape, [r, g, b, a]) in &shapes {
            shape.edge(area, rgba([*r, *g, *b, HIDDEN_EDGE_ALPHA * a]))?;
        }
        let grey = RGBColor(110, 110, 110);
        area.draw_text(
            view.label(),
            &("sans-serif", 11).into_font().color(&grey),
            (3, 2),
        )?;
        draw_border(area, size)
    }
}

/// A primitive's outline on a view: a convex polygon [px].
struct Silhouette(Vec<(i32, i32)>);

impl Silhouette {
    /// The silhouette of `p`, projected by `to_px` at `scale` px/m: a sphere's circle (as
    /// [`RIM_POINTS`] points), the convex hull of any other shape's projected outline points.
    fn of(p: &Primitive, to_px: &impl Fn([f32; 3]) -> (i32, i32), scale: f32) -> Self {
        let points = match p.shape {
            Shape::Sphere { diameter } => {
                let (r, (cx, cy)) = (0.5 * diameter * scale, to_px(p.position));
                (0..RIM_POINTS)
                    .map(|k| {
                        let a = std::f32::consts::TAU * k as f32 / RIM_POINTS as f32;
                        let at = |c: i32, d: f32| c + (r * d).round() as i32;
                        (at(cx, a.cos()), at(cy, a.sin()))
                    })
                    .collect()
            }
            _ => outline(p).into_iter().map(to_px).collect(),
        };
        Silhouette(convex_hull(points))
    }

    fn fill(&self, area: &Area, colour: RGBAColor) -> Result<()> {
        area.draw(&Polygon::new(self.0.clone(), colour.filled()))?;
        Ok(())
    }

    /// The outline, one pixel wide (of a degenerate hull: its line or point).
    fn edge(&self, area: &Area, colour: RGBAColor) -> Result<()> {
        let closed: Vec<(i32, i32)> = self.0.iter().chain(self.0.first()).copied().collect();
        area.draw(&PathElement::new(closed, colour.stroke_width(1)))?;
        Ok(())
    }
}

/// The colour a primitive's edge is drawn in: its own, darker.
fn darker([r, g, b, a]: [f32; 4]) -> [f32; 4] {
    [0.6 * r, 0.6 * g, 0.6 * b, a]
}

/// `v` rotated by the unit quaternion `q` (x, y, z, w).
pub fn rotate(q: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    let (u, w) = ([q[0], q[1], q[2]], q[3]);
    let cross = |a: [f32; 3], b: [f32; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    // v + 2w (u x v) + 2 u x (u x v)
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    std::array::from_fn(|i| v[i] + w * t[i] + ut[i])
}

/// Points of `shape` in its own frame whose convex hull is its silhouette from any direction: a
/// box's 8 corners, [`RIM_POINTS`] around each rim of a cylinder, a sphere's 6 extreme points
/// along the axes (its extent), a polygon's points.
fn local_outline(shape: &Shape) -> Vec<[f32; 3]> {
    match shape {
        Shape::Cube { size } => (0..8)
            .map(|k| std::array::from_fn(|i| if k >> i & 1 == 1 { 0.5 } else { -0.5 } * size[i]))
            .collect(),
        Shape::Cylinder { diameter, height } => {
            let r = 0.5 * diameter;
            (0..RIM_POINTS)
                .flat_map(|k| {
                    let a = std::f32::consts::TAU * k as f32 / RIM_POINTS as f32;
                    let (x, y) = (r * a.cos(), r * a.sin());
                    [[x, y, -0.5 * height], [x, y, 0.5 * height]]
                })
                .collect()
        }
        Shape::Sphere { diameter } => (0..6)
            .map(|k| {
                let mut p = [0.0; 3];
                p[k / 2] = if k % 2 == 0 { 0.5 } else { -0.5 } * diameter;
                p
            })
            .collect(),
        Shape::Polygon { points } => points.iter().map(|&[x, y]| [x, y, 0.0]).collect(),
    }
}

/// The primitive's outline points ([`local_outline`]) in the world frame: transformed by its
/// pose. (A sphere's stay along the world axes: it looks the same turned.)
pub fn outline(p: &Primitive) -> Vec<[f32; 3]> {
    let turned = !matches!(p.shape, Shape::Sphere { .. });
    local_outline(&p.shape)
        .into_iter()
        .map(|v| {
            let v = if turned { rotate(p.orientation, v) } else { v };
            std::array::from_fn(|i| p.position[i] + v[i])
        })
        .collect()
}

/// The convex hull of pixel points, counter-clockwise in (x, y) (Andrew's monotone
/// chain; collinear points dropped). Fewer than 3 distinct points are returned as they are.
pub fn convex_hull(mut pts: Vec<(i32, i32)>) -> Vec<(i32, i32)> {
    pts.sort_unstable();
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let turn = |o: (i32, i32), a: (i32, i32), b: (i32, i32)| {
        (a.0 - o.0) as i64 * (b.1 - o.1) as i64 - (a.1 - o.1) as i64 * (b.0 - o.0) as i64
    };
    let mut hull: Vec<(i32, i32)> = Vec::with_capacity(2 * pts.len());
    for pass in [pts.clone(), pts.into_iter().rev().collect()] {
        let start = hull.len();
        for p in pass {
            while hull.len() >= start + 2
                && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop(); // the first point of the other pass
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use rtexpo_tasks::scene::about_z;

    fn close(a: [f32; 3], b: [f32; 3]) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < 1e-6)
    }

    #[test]
    fn quaternion_rotation_turns_x_to_y_about_z() {
        let q = about_z(std::f32::consts::FRAC_PI_2);
        assert!(close(rotate(q, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
        assert!(close(rotate(q, [0.0, 0.0, 2.0]), [0.0, 0.0, 2.0]));
        // 90 degrees about x: y to z.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!(close(
            rotate([h, 0.0, 0.0, h], [0.0, 1.0, 0.0]),
            [0.0, 0.0, 1.0]
        ));
    }

    #[test]
    fn hull_keeps_the_corners_only() {
        let pts = vec![(0, 0), (4, 0), (2, 2), (4, 4), (0, 4), (2, 0), (0, 4)];
        let hull = convex_hull(pts);
        assert_eq!(hull, vec![(0, 0), (4, 0), (4, 4), (0, 4)]);
        assert_eq!(
            convex_hull(vec![(1, 1), (1, 1), (3, 2)]),
            vec![(1, 1), (3, 2)]
        );
    }

    #[test]
    fn views_fit_the_episode_at_one_scale() {
        let cube = |x: f32| Primitive::cube("c", ([x, 0.0, 0.5], about_z(0.0)), [0.5; 3], [1.0; 4]);
        // The cube moves from x = 0 to x = 3: the box is 4 m x 1 m x 1 m plus margins.
        let views = Views::fit(&[vec![cube(0.0)], vec![cube(3.0)]]);
        let margin = MARGIN * 4.0;
        assert!((views.lo[0] - (-0.5 - margin)).abs() < 1e-5);
        assert!((views.extent[0] - (4.0 + 2.0 * margin)).abs() < 1e-5);
        assert_eq!(views.size(View::Top).0, CELL_WIDTH);
        let (w, h) = views.cell();
        assert_eq!(w, CELL_WIDTH);
        assert_eq!(h, views.size(View::Top).1 + GAP + views.size(View::Side).1);
        assert!(views.size(View::Side).1 >= MIN_VIEW_HEIGHT);
        // A sphere's extent counts, turned or not.
        let ball = Primitive {
            id: "b".into(),
            position: [0.0; 3],
            orientation: about_z(0.3),
            shape: Shape::Sphere { diameter: 2.0 },
            color: [1.0; 4],
        };
        let views = Views::fit(&[vec![ball]]);
        assert!((views.extent[0] - 2.0 * (1.0 + 2.0 * MARGIN)).abs() < 1e-5);
    }

    #[test]
    fn nearer_primitives_are_painted_later() {
        assert!(View::Top.nearness([0.0, 0.0, 1.0]) > View::Top.nearness([0.0, 0.0, 0.0]));
        assert!(View::Side.nearness([0.0, -1.0, 0.0]) > View::Side.nearness([0.0, 1.0, 0.0]));
    }
}
