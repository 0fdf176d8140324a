//! A task's scene ([`rtexpo_tasks::scene`]) as a Foxglove `SceneUpdate`: one entity per
//! primitive, in frame `world`, so Foxglove's 3D panel draws the robot at every logged step.

use rtexpo_log::foxglove::{
    Color, CubePrimitive, CylinderPrimitive, Point3, Pose, Quaternion, SceneEntity, SceneUpdate,
    SpherePrimitive, TriangleListPrimitive, Vector3,
};
use rtexpo_tasks::scene::{Primitive, Shape};

/// The topic scenes are logged on.
pub const SCENE_TOPIC: &str = "/scene";
/// The frame every entity is drawn in.
pub const FRAME: &str = "world";

fn vec3(v: [f32; 3]) -> Vector3 {
    Vector3 {
        x: v[0].into(),
        y: v[1].into(),
        z: v[2].into(),
    }
}

/// The Foxglove message for `primitives` at log time `t_ns`.
pub fn scene_update(primitives: &[Primitive], t_ns: u64) -> SceneUpdate {
    let timestamp = prost_types::Timestamp {
        seconds: (t_ns / 1_000_000_000) as i64,
        nanos: (t_ns % 1_000_000_000) as i32,
    };
    let entities = primitives
        .iter()
        .map(|p| {
            let [x, y, z, w] = p.orientation;
            let pose = Some(Pose {
                position: Some(vec3(p.position)),
                orientation: Some(Quaternion {
                    x: x.into(),
                    y: y.into(),
                    z: z.into(),
                    w: w.into(),
                }),
            });
            let color = Some(Color {
                r: p.color[0].into(),
                g: p.color[1].into(),
                b: p.color[2].into(),
                a: p.color[3].into(),
            });
            let mut e = SceneEntity {
                timestamp: Some(timestamp),
                frame_id: FRAME.to_string(),
                id: p.id.clone(),
                ..Default::default()
            };
            match &p.shape {
                Shape::Cube { size } => e.cubes.push(CubePrimitive {
                    pose,
                    size: Some(vec3(*size)),
                    color,
                }),
                Shape::Sphere { diameter } => e.spheres.push(SpherePrimitive {
                    pose,
                    size: Some(vec3([*diameter; 3])),
                    color,
                }),
                Shape::Cylinder { diameter, height } => e.cylinders.push(CylinderPrimitive {
                    pose,
                    size: Some(vec3([*diameter, *diameter, *height])),
                    bottom_scale: 1.0,
                    top_scale: 1.0,
                    color,
                }),
                Shape::Polygon { points } => {
                    // A fan of triangles from the first vertex.
                    let pt = |v: [f32; 2]| Point3 {
                        x: v[0].into(),
                        y: v[1].into(),
                        z: 0.0,
                    };
                    let points = (1..points.len().saturating_sub(1))
                        .flat_map(|i| [pt(points[0]), pt(points[i]), pt(points[i + 1])])
                        .collect();
                    e.triangles.push(TriangleListPrimitive {
                        pose,
                        points,
                        color,
                    });
                }
            }
            e
        })
        .collect();
    SceneUpdate { entities }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kinetix_shape_becomes_one_entity_and_polygons_become_triangle_fans() {
        let task = rtexpo_tasks::make_task("kinetix/car_launch").unwrap();
        let prims = task.scene();
        let update = scene_update(&prims, 1_500_000_000);
        assert_eq!(update.entities.len(), prims.len());
        let mut ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        ids.dedup();
        assert_eq!(ids.len(), prims.len(), "ids are unique");
        for (e, p) in update.entities.iter().zip(&prims) {
            assert_eq!(e.frame_id, FRAME);
            assert_eq!(e.timestamp.unwrap().seconds, 1);
            match &p.shape {
                Shape::Polygon { points } => {
                    assert_eq!(e.triangles[0].points.len(), 3 * (points.len() - 2))
                }
                Shape::Cylinder { diameter, .. } => {
                    assert_eq!(e.cylinders[0].size.unwrap().x, f64::from(*diameter))
                }
                _ => {}
            }
        }
    }

    #[test]
    fn the_ball_balancing_scene_is_a_plate_and_a_ball() {
        let mut task = rtexpo_tasks::make_task("ball_balance").unwrap();
        task.reset(3);
        let update = scene_update(&task.scene(), 0);
        let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["plate", "ball"]);
        assert_eq!(update.entities[0].cylinders.len(), 1);
        assert_eq!(update.entities[1].spheres.len(), 1);
        let q = update.entities[0].cylinders[0]
            .pose
            .unwrap()
            .orientation
            .unwrap();
        let norm = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
        assert!((norm - 1.0).abs() < 1e-5);
    }
}
