//! What a task looks like, for viewers: a list of primitives per state, which the logs turn into
//! Foxglove `SceneUpdate` messages (Foxglove's 3D panel draws them) and pictures draw.

/// The geometry of one primitive, in its own frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box of the given edge lengths, centred on the origin.
    Cube {
        size: [f32; 3],
    },
    Sphere {
        diameter: f32,
    },
    /// A cylinder along the frame's z axis, centred on the origin.
    Cylinder {
        diameter: f32,
        height: f32,
    },
    /// A flat convex polygon in the frame's xy plane (a 2D shape).
    Polygon {
        points: Vec<[f32; 2]>,
    },
}

/// One body of the scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Primitive {
    /// Stable across the states of an episode (a viewer replaces the primitive of the same id).
    pub id: String,
    pub position: [f32; 3],
    /// Unit quaternion x, y, z, w.
    pub orientation: [f32; 4],
    pub shape: Shape,
    /// RGBA in [0, 1].
    pub color: [f32; 4],
}

impl Primitive {
    /// A box of half extents `half` [m] at `pose` (position, unit quaternion x, y, z, w).
    pub fn cube(
        id: &str,
        (position, orientation): ([f32; 3], [f32; 4]),
        half: [f32; 3],
        color: [f32; 4],
    ) -> Self {
        Primitive {
            id: id.into(),
            position,
            orientation,
            shape: Shape::Cube {
                size: half.map(|h| 2.0 * h),
            },
            color,
        }
    }
}

/// The quaternion of a rotation by `angle` about z (2D shapes).
pub fn about_z(angle: f32) -> [f32; 4] {
    [0.0, 0.0, (angle / 2.0).sin(), (angle / 2.0).cos()]
}
